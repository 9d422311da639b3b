//! `FixedBeta`, `AdaptiveTrustRegion` (eq:delta_update, eq:beta_update) and the closed set
//! [`Region`] of the two.

use girl_traits::{DriftStats, Error, Result, TrustRegion};
use serde::{Deserialize, Serialize};

use crate::AdaptiveConfig;

/// A constant β: the I-ELBO without adaptation (GIRL-FixedBeta).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FixedBeta {
    beta: f64,
}

impl FixedBeta {
    /// A fixed β, finite and positive.
    pub fn new(beta: f64) -> Result<Self> {
        if !(beta.is_finite() && beta > 0.0) {
            return Err(Error::invalid(
                "beta",
                format!("{beta} must be finite and positive"),
            ));
        }
        Ok(Self { beta })
    }
}

impl TrustRegion for FixedBeta {
    fn beta(&self, _task: usize) -> Result<f64> {
        Ok(self.beta)
    }

    fn delta(&self, _task: usize) -> Result<Option<f64>> {
        Ok(None)
    }

    fn update(&mut self, _task: usize, stats: &DriftStats) -> Result<()> {
        stats.validate()
    }
}

/// Where an [`AdaptiveTrustRegion`] is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "phase", rename_all = "snake_case")]
pub enum Phase {
    /// Averaging drift to set δ0 (β is held at its initial value).
    WarmingUp {
        /// The env step of the first update.
        started_at: Option<u64>,
        /// Sum of the drifts seen.
        drift_sum: f64,
        /// Updates seen.
        updates: u64,
    },
    /// Running the dual updates.
    Active,
}

/// The dual-signal trust region of sec:trbottleneck.
///
/// Each update with batch statistics (`E[Δ]`, EIG, RPL) applies, with the *old* δ_t in both:
/// ```text
/// δ_{t+1} = clip(δ_t + η_δ (τ_EIG·EIG_t − τ_RPL·RPL_t), δ_min, δ_max)   (eq:delta_update)
/// β_{t+1} = clip(β_t + η_β (E[Δ_t] − δ_t),             β_min, β_max)   (eq:beta_update)
/// ```
/// With a warm start, the first updates only average `E[Δ]` and then set δ0 to that mean
/// (clipped into its range).
///
/// ```
/// use girl_traits::{DriftStats, TrustRegion};
/// use girl_trust::{AdaptiveConfig, AdaptiveTrustRegion};
/// let mut tr = AdaptiveTrustRegion::new(AdaptiveConfig { warm_start: None, ..AdaptiveConfig::paper() })?;
/// let before = tr.beta(0)?;
/// tr.update(0, &DriftStats { drift: 3.0, eig: 0.1, rpl: 0.2, env_step: 0 })?;
/// assert!(tr.beta(0)? > before); // drift above δ: β rises
/// # Ok::<(), girl_traits::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdaptiveTrustRegion {
    config: AdaptiveConfig,
    delta: f64,
    beta: f64,
    phase: Phase,
    updates: u64,
}

impl AdaptiveTrustRegion {
    /// A region in its initial state (warming up when the config has a warm start).
    pub fn new(config: AdaptiveConfig) -> Result<Self> {
        config.validate()?;
        let phase = if config.warm_start.is_some() {
            Phase::WarmingUp {
                started_at: None,
                drift_sum: 0.0,
                updates: 0,
            }
        } else {
            Phase::Active
        };
        Ok(Self {
            delta: config.delta_init,
            beta: config.beta_init,
            config,
            phase,
            updates: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &AdaptiveConfig {
        &self.config
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Updates applied so far (warm-up included).
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Checks a restored state: δ and β inside their ranges, a valid config.
    pub fn validate(&self) -> Result<()> {
        self.config.validate()?;
        let c = &self.config;
        if !(c.delta_min..=c.delta_max).contains(&self.delta)
            || !(c.beta_min..=c.beta_max).contains(&self.beta)
        {
            return Err(Error::invalid(
                "trust-region state",
                format!("δ = {}, β = {} outside their ranges", self.delta, self.beta),
            ));
        }
        Ok(())
    }
}

impl TrustRegion for AdaptiveTrustRegion {
    fn beta(&self, _task: usize) -> Result<f64> {
        Ok(self.beta)
    }

    fn delta(&self, _task: usize) -> Result<Option<f64>> {
        Ok(Some(self.delta))
    }

    fn update(&mut self, _task: usize, stats: &DriftStats) -> Result<()> {
        stats.validate()?;
        let c = &self.config;
        self.updates += 1;
        match &mut self.phase {
            Phase::WarmingUp {
                started_at,
                drift_sum,
                updates,
            } => {
                let ws = c.warm_start.unwrap_or_default();
                let start = *started_at.get_or_insert(stats.env_step);
                *drift_sum += stats.drift;
                *updates += 1;
                if stats.env_step.saturating_sub(start) >= ws.env_steps
                    && *updates >= ws.min_updates
                {
                    self.delta = (*drift_sum / *updates as f64).clamp(c.delta_min, c.delta_max);
                    self.phase = Phase::Active;
                }
            }
            Phase::Active => {
                let delta = (self.delta
                    + c.eta_delta * (c.tau_eig * stats.eig - c.tau_rpl * stats.rpl))
                    .clamp(c.delta_min, c.delta_max);
                let beta = (self.beta + c.eta_beta * (stats.drift - self.delta))
                    .clamp(c.beta_min, c.beta_max);
                self.delta = delta;
                self.beta = beta;
            }
        }
        Ok(())
    }
}

/// One of the regions GIRL ships, as a single serialisable type.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Region {
    /// [`FixedBeta`].
    Fixed(FixedBeta),
    /// [`AdaptiveTrustRegion`].
    Adaptive(AdaptiveTrustRegion),
}

impl TrustRegion for Region {
    fn beta(&self, task: usize) -> Result<f64> {
        match self {
            Self::Fixed(r) => r.beta(task),
            Self::Adaptive(r) => r.beta(task),
        }
    }

    fn delta(&self, task: usize) -> Result<Option<f64>> {
        match self {
            Self::Fixed(r) => r.delta(task),
            Self::Adaptive(r) => r.delta(task),
        }
    }

    fn update(&mut self, task: usize, stats: &DriftStats) -> Result<()> {
        match self {
            Self::Fixed(r) => r.update(task, stats),
            Self::Adaptive(r) => r.update(task, stats),
        }
    }
}
