//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in girl-rssm.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// From the trait layer: shapes, invalid configs, non-finite values, tensor failures.
    #[error(transparent)]
    Traits(#[from] girl_traits::Error),
    /// A weights file could not be read or written.
    #[error("weights file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A weights file does not match the model: a tensor is missing, unexpected, or has the
    /// wrong shape or dtype.
    #[error("weights file {path}: tensor `{tensor}`: {reason}")]
    Weights {
        /// The file.
        path: PathBuf,
        /// The tensor's name.
        tensor: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl From<candle_core::Error> for Error {
    fn from(e: candle_core::Error) -> Self {
        Self::Traits(girl_traits::Error::Candle(e))
    }
}

impl From<Error> for girl_traits::Error {
    fn from(e: Error) -> Self {
        match e {
            Error::Traits(e) => e,
            other => girl_traits::Error::external("girl-rssm", other),
        }
    }
}

/// The result type of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// A shape error in this crate's type.
pub(crate) fn shape(
    what: impl Into<String>,
    expected: impl std::fmt::Debug,
    got: impl std::fmt::Debug,
) -> Error {
    Error::Traits(girl_traits::Error::shape(what, expected, got))
}

/// An invalid-argument error in this crate's type.
pub(crate) fn invalid(what: impl Into<String>, reason: impl Into<String>) -> Error {
    Error::Traits(girl_traits::Error::invalid(what, reason))
}
