//! Trust regions: the source of β_t in the I-ELBO (eq:lagrangian).

use crate::{DriftStats, Result};

/// Gives β_t for the KL term and adapts it from the batch's drift statistics.
///
/// Single-task regions ignore `task` (one region shared by every task); multi-task ones
/// (`PerTask` in girl-trust) keep one per task and reject unknown tasks with
/// [`crate::Error::TaskOutOfRange`]. `update` must reject non-finite statistics with an error and
/// leave the state unchanged.
pub trait TrustRegion {
    /// The current β for `task`.
    fn beta(&self, task: usize) -> Result<f64>;
    /// The current trust-region radius δ for `task`, when the region has one.
    fn delta(&self, task: usize) -> Result<Option<f64>>;
    /// Reads one batch's statistics for `task`.
    fn update(&mut self, task: usize, stats: &DriftStats) -> Result<()>;
}

/// The trivial region: β = 1 always (the plain ELBO), no δ.
impl TrustRegion for () {
    fn beta(&self, _task: usize) -> Result<f64> {
        Ok(1.0)
    }

    fn delta(&self, _task: usize) -> Result<Option<f64>> {
        Ok(None)
    }

    fn update(&mut self, _task: usize, stats: &DriftStats) -> Result<()> {
        stats.validate()
    }
}
