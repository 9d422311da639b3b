//! # girl-trust
//!
//! The trust-region bottleneck of sec:trbottleneck: [`FixedBeta`], the dual-signal
//! [`AdaptiveTrustRegion`] (eq:delta_update, eq:beta_update) with the δ0 [`WarmStart`],
//! [`PerTask`] regions for multi-task runs, the batch [`Signals`] (Δ, EIG, RPL) they read, and
//! in [`theory`] the tabular-MDP tools that check the paper's bounds numerically.
//!
//! Every region implements [`girl_traits::TrustRegion`] and serialises with serde, so a
//! checkpoint stores it whole:
//!
//! ```
//! use girl_traits::{DriftStats, TrustRegion};
//! use girl_trust::{PerTask, TrustRegionConfig};
//! let mut tr = PerTask::replicate(TrustRegionConfig::default().build()?, 10)?;
//! tr.update(3, &DriftStats { drift: 0.4, eig: 0.1, rpl: 0.1, env_step: 100 })?;
//! let saved = serde_json::to_string(&tr).unwrap();
//! let back: PerTask<girl_trust::Region> = serde_json::from_str(&saved).unwrap();
//! assert_eq!(back, tr);
//! # Ok::<(), girl_traits::Error>(())
//! ```

mod config;
mod error;
mod per_task;
mod region;
pub mod theory;

pub use config::{AdaptiveConfig, ControllerConfig, Rule, TrustRegionConfig, WarmStart};
pub use error::Error;
/// The batch signals live in girl-traits beside Δ, EIG and RPL; re-exported for the regions' users.
pub use girl_traits::{SignalConfig, Signals};
pub use per_task::PerTask;
pub use region::{AdaptiveTrustRegion, Anchor, FixedBeta, Phase, Region};
