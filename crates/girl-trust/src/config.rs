//! Configuration of the trust regions, with the paper's values (tab:hyperparams) as defaults.

use girl_traits::{ensure_finite, Error, Result};
use serde::{Deserialize, Serialize};

use crate::{AdaptiveTrustRegion, FixedBeta, Region};

/// The δ0 warm start of sec:limitations: δ0 is the mean drift of the updates made during the
/// first `env_steps` environment steps of training (counted from the first update, and over
/// at least `min_updates` updates). β stays at its initial value until then.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WarmStart {
    /// Environment steps the warm start spans (the paper: 10⁴).
    pub env_steps: u64,
    /// Updates averaged at least, however few env steps they span.
    pub min_updates: u64,
}

impl Default for WarmStart {
    fn default() -> Self {
        Self {
            env_steps: 10_000,
            min_updates: 1,
        }
    }
}

/// Parameters of [`AdaptiveTrustRegion`] (eq:delta_update, eq:beta_update).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptiveConfig {
    /// β_0. The paper does not give it; 1.0 is the plain ELBO's weight.
    pub beta_init: f64,
    /// β_min (0.01).
    pub beta_min: f64,
    /// β_max (10.0).
    pub beta_max: f64,
    /// δ_0 when there is no warm start (0.5, inside [δ_min, δ_max]; the paper does not give it).
    pub delta_init: f64,
    /// δ_min (0.01).
    pub delta_min: f64,
    /// δ_max (2.0).
    pub delta_max: f64,
    /// η_δ, the trust-region step (3·10⁻⁴).
    pub eta_delta: f64,
    /// η_β, the dual step (10⁻³).
    pub eta_beta: f64,
    /// τ_EIG (0.5).
    pub tau_eig: f64,
    /// τ_RPL (1.5).
    pub tau_rpl: f64,
    /// The δ0 warm start; `None` starts from `delta_init`.
    pub warm_start: Option<WarmStart>,
}

impl Default for AdaptiveConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl AdaptiveConfig {
    /// The values of tab:hyperparams, with the warm start of sec:limitations.
    pub fn paper() -> Self {
        Self {
            beta_init: 1.0,
            beta_min: 0.01,
            beta_max: 10.0,
            delta_init: 0.5,
            delta_min: 0.01,
            delta_max: 2.0,
            eta_delta: 3e-4,
            eta_beta: 1e-3,
            tau_eig: 0.5,
            tau_rpl: 1.5,
            warm_start: Some(WarmStart::default()),
        }
    }

    /// Rejects non-finite values, empty or inverted ranges, initial values outside their range
    /// and negative steps or weights.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("beta_init", self.beta_init),
            ("beta_min", self.beta_min),
            ("beta_max", self.beta_max),
            ("delta_init", self.delta_init),
            ("delta_min", self.delta_min),
            ("delta_max", self.delta_max),
            ("eta_delta", self.eta_delta),
            ("eta_beta", self.eta_beta),
            ("tau_eig", self.tau_eig),
            ("tau_rpl", self.tau_rpl),
        ] {
            ensure_finite(name, v)?;
            if v < 0.0 {
                return Err(Error::invalid(name, format!("{v} is negative")));
            }
        }
        if !(self.beta_min > 0.0 && self.beta_min <= self.beta_max) {
            return Err(Error::invalid(
                "beta range",
                format!(
                    "need 0 < beta_min ≤ beta_max, got [{}, {}]",
                    self.beta_min, self.beta_max
                ),
            ));
        }
        if !(self.delta_min > 0.0 && self.delta_min <= self.delta_max) {
            return Err(Error::invalid(
                "delta range",
                format!(
                    "need 0 < delta_min ≤ delta_max, got [{}, {}]",
                    self.delta_min, self.delta_max
                ),
            ));
        }
        if !(self.beta_min..=self.beta_max).contains(&self.beta_init) {
            return Err(Error::invalid(
                "beta_init",
                format!(
                    "{} is outside [{}, {}]",
                    self.beta_init, self.beta_min, self.beta_max
                ),
            ));
        }
        if !(self.delta_min..=self.delta_max).contains(&self.delta_init) {
            return Err(Error::invalid(
                "delta_init",
                format!(
                    "{} is outside [{}, {}]",
                    self.delta_init, self.delta_min, self.delta_max
                ),
            ));
        }
        if let Some(w) = self.warm_start {
            if w.min_updates == 0 {
                return Err(Error::invalid(
                    "warm_start.min_updates",
                    "must be at least 1",
                ));
            }
        }
        Ok(())
    }
}

/// Which trust region a run uses: the closed set GIRL ships, as a serde-tagged config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TrustRegionConfig {
    /// A constant β (GIRL-FixedBeta, the Dreamer-style baseline).
    Fixed {
        /// The constant β.
        beta: f64,
    },
    /// The adaptive dual-signal region of sec:trbottleneck.
    Adaptive(AdaptiveConfig),
}

impl Default for TrustRegionConfig {
    fn default() -> Self {
        Self::Adaptive(AdaptiveConfig::paper())
    }
}

impl TrustRegionConfig {
    /// Validates and builds the region.
    pub fn build(&self) -> Result<Region> {
        Ok(match self {
            Self::Fixed { beta } => Region::Fixed(FixedBeta::new(*beta)?),
            Self::Adaptive(cfg) => Region::Adaptive(AdaptiveTrustRegion::new(cfg.clone())?),
        })
    }
}
