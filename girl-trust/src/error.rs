//! The crate's error type.

/// Errors of girl-trust.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// From the trait layer (bad statistics, bad configs, unknown tasks).
    #[error(transparent)]
    Traits(#[from] girl_traits::Error),
    /// From the tabular theory tools.
    #[error(transparent)]
    Theory(#[from] crate::theory::TheoryError),
}
