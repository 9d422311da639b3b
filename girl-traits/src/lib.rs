//! # girl-traits
//!
//! The vocabulary of GIRL: the traits every part implements ([`Grounder`], [`Prior`],
//! [`TrustRegion`], [`Evaluator`], [`Env`]), the Gaussian math they share ([`DiagGaussian`],
//! [`GaussianMixture`] with Monte Carlo and Kolchinsky–Tracey entropy estimates), the trust
//! region's signals ([`drift`], [`eig`], [`rpl`], and per batch [`Signals`]), seeded [`Noise`], and the crate's [`Error`].
//!
//! Each trait has a trivial implementation ([`ZeroGrounder`], [`StandardNormalPrior`], `()` as a
//! trust region, [`MeanReturn`], [`LineEnv`]) and a conformance check in [`testing`].

mod drift;
mod env;
mod error;
mod evaluator;
mod gaussian;
mod grounder;
mod mixture;
mod noise;
mod prior;
mod signals;
mod space;
pub mod testing;
mod trust;

pub use drift::{drift, eig, rpl, rpl_mc, DriftStats, EigEstimator, RplEstimator};
pub use env::{check_finite_step, Env, Image, Info, LineEnv, Observation, Step, VecEnv, VecStep};
pub use error::{ensure_finite, Error, Result};
pub use evaluator::{Episode, Evaluator, MeanReturn, Metrics};
pub use gaussian::{softplus, standard_normal_entropy, DiagGaussian};
pub use grounder::{
    FeatureCache, Grounder, GrounderInput, GrounderTraining, ObsBatch, ZeroGrounder,
};
pub use mixture::{mc_estimate, GaussianMixture, McEstimate, PairwiseDistance};
pub use noise::{Noise, NoiseState};
pub use prior::{Prior, StandardNormalPrior};
pub use signals::{SignalConfig, Signals};
pub use space::{BoxSpace, ObservationSpace, PixelSpace};
pub use trust::TrustRegion;

/// Re-exported so that users and downstream crates name one candle version.
pub use candle_core;
