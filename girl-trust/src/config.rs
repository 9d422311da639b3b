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
    /// How the signals move δ and β: the paper's equations as written ([`Rule::Literal`], what a
    /// config without this field means) or the [`Rule::Controller`] GIRL's presets use.
    pub rule: Rule,
}

/// How an [`AdaptiveTrustRegion`] turns the batch signals into δ and β.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Rule {
    /// eq:delta_update and eq:beta_update as written, one step per update on the batch means.
    /// With free nats and the paper's constants it can only tighten (docs/theory.md, "The dual
    /// update as written").
    #[default]
    Literal,
    /// The controller of docs/theory.md ("The controller"): δ and the drift it bounds are
    /// measured above the free-nats floor, δ follows the *relative* changes of EIG and RPL
    /// since the warm start, and β takes multiplicative steps on the relative error.
    Controller(ControllerConfig),
}

impl Rule {
    /// The controller with its default parameters.
    pub fn controller() -> Self {
        Self::Controller(ControllerConfig::default())
    }
}

/// Parameters of [`Rule::Controller`]. With `ℓE`, `ℓR` running means (rate `ema`) of ln EIG and
/// ln RPL, and `ℓE₀`, `ℓR₀`, δ₀ their values at the end of the warm start:
/// ```text
/// Δ⁺_t    = max(E[Δ_t] − drift_floor, 0)
/// δ_{t+1} = clip(δ₀ · exp(gain · (τ_EIG (ℓE_t − ℓE₀) − τ_RPL (ℓR_t − ℓR₀))), δ_min, δ_max)
/// β_{t+1} = clip(β_t · exp(eta_log_beta · clip((Δ⁺_t − δ_t) / δ_t, −1, 1)), β_min, β_max)
/// ```
/// The δ line is the running sum of eq:delta_update's step with each signal replaced by its log
/// relative to its running mean (`Σ (x_t − EMA_{t−1}(x)) = (EMA_t − EMA_0)/ema`), so
/// `gain = η_δ/ema` in those units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// The floor under which the loss's drift term has no gradient: the world model's
    /// `loss.free_nats` (1.0). δ bounds the drift above it.
    pub drift_floor: f64,
    /// Rate of the running means of ln EIG and ln RPL (0.01: about 100 updates).
    pub ema: f64,
    /// κ: how strongly δ follows the signals' log changes (1.0: EIG doubling widens δ by
    /// 2^τ_EIG, RPL doubling narrows it by 2^τ_RPL).
    pub gain: f64,
    /// Step of ln β per update at a relative error of ±1 or beyond (0.01).
    pub eta_log_beta: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            drift_floor: 1.0,
            ema: 0.01,
            gain: 1.0,
            eta_log_beta: 0.01,
        }
    }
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
            rule: Rule::Literal,
        }
    }

    /// The paper's constants driven by [`Rule::Controller`]: what GIRL's presets use. δ is
    /// then measured above the free-nats floor, and its clip is [0.01, 10]: the paper's
    /// δ_max = 2 lies under the drift above the floor that cheetah-run's posterior has at
    /// β = 1 (about 2 nats), where δ0 would start at the clip and could not move up.
    pub fn controlled() -> Self {
        Self {
            rule: Rule::controller(),
            delta_max: 10.0,
            ..Self::paper()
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
        if let Rule::Controller(c) = &self.rule {
            for (name, v) in [
                ("rule.drift_floor", c.drift_floor),
                ("rule.gain", c.gain),
                ("rule.eta_log_beta", c.eta_log_beta),
            ] {
                if ensure_finite(name, v)? < 0.0 {
                    return Err(Error::invalid(name, format!("{v} is negative")));
                }
            }
            if !(ensure_finite("rule.ema", c.ema)? > 0.0 && c.ema <= 1.0) {
                return Err(Error::invalid(
                    "rule.ema",
                    format!("{} is outside (0, 1]", c.ema),
                ));
            }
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
    /// The adaptive region with [`AdaptiveConfig::controlled`], as GIRL's presets use it.
    fn default() -> Self {
        Self::Adaptive(AdaptiveConfig::controlled())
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
