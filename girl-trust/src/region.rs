//! `FixedBeta`, `AdaptiveTrustRegion` (eq:delta_update, eq:beta_update) and the closed set
//! [`Region`] of the two.

use girl_traits::{DriftStats, Error, Result, TrustRegion};
use serde::{Deserialize, Serialize};

use crate::{AdaptiveConfig, Rule};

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
        /// Sum of ln EIG seen (read by [`Rule::Controller`]).
        #[serde(default)]
        log_eig_sum: f64,
        /// Sum of ln RPL seen (read by [`Rule::Controller`]).
        #[serde(default)]
        log_rpl_sum: f64,
    },
    /// Running the dual updates.
    Active,
}

/// What [`Rule::Controller`] keeps: the values at the end of the warm start and the running
/// means of ln EIG and ln RPL.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Anchor {
    /// δ₀.
    pub delta0: f64,
    /// ℓE₀: mean ln EIG over the warm start.
    pub log_eig0: f64,
    /// ℓR₀: mean ln RPL over the warm start.
    pub log_rpl0: f64,
    /// ℓE: the running mean of ln EIG.
    pub log_eig: f64,
    /// ℓR: the running mean of ln RPL.
    pub log_rpl: f64,
}

/// ln of a signal, floored so that an EIG of exactly 0 (identical members) stays finite.
fn ln_signal(x: f64) -> f64 {
    x.max(1e-8).ln()
}

/// The dual-signal trust region of sec:trbottleneck.
///
/// With [`Rule::Literal`] each update with batch statistics (`E[Δ]`, EIG, RPL) applies, with
/// the *old* δ_t in both:
/// ```text
/// δ_{t+1} = clip(δ_t + η_δ (τ_EIG·EIG_t − τ_RPL·RPL_t), δ_min, δ_max)   (eq:delta_update)
/// β_{t+1} = clip(β_t + η_β (E[Δ_t] − δ_t),             β_min, β_max)   (eq:beta_update)
/// ```
/// With a warm start, the first updates only average `E[Δ]` and then set δ0 to that mean
/// (clipped into its range). [`Rule::Controller`] replaces both lines (see
/// [`ControllerConfig`](crate::ControllerConfig)); its δ0 is the mean drift above the free-nats floor.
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
    /// [`Rule::Controller`]'s state once the warm start is over.
    #[serde(default)]
    anchor: Option<Anchor>,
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
                log_eig_sum: 0.0,
                log_rpl_sum: 0.0,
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
            anchor: None,
        })
    }

    /// [`Rule::Controller`]'s anchor and running means (`None` before its first active update
    /// and under [`Rule::Literal`]).
    pub fn anchor(&self) -> Option<Anchor> {
        self.anchor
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
        if let Some(a) = &self.anchor {
            for (name, v) in [
                ("anchor.delta0", a.delta0),
                ("anchor.log_eig0", a.log_eig0),
                ("anchor.log_rpl0", a.log_rpl0),
                ("anchor.log_eig", a.log_eig),
                ("anchor.log_rpl", a.log_rpl),
            ] {
                girl_traits::ensure_finite(name, v)?;
            }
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
        // the drift δ bounds: E[Δ] itself, or its part above the free-nats floor
        let drift = match &c.rule {
            Rule::Literal => stats.drift,
            Rule::Controller(k) => (stats.drift - k.drift_floor).max(0.0),
        };
        let (log_eig, log_rpl) = (ln_signal(stats.eig), ln_signal(stats.rpl));
        self.updates += 1;
        match &mut self.phase {
            Phase::WarmingUp {
                started_at,
                drift_sum,
                updates,
                log_eig_sum,
                log_rpl_sum,
            } => {
                let ws = c.warm_start.unwrap_or_default();
                let start = *started_at.get_or_insert(stats.env_step);
                *drift_sum += drift;
                *log_eig_sum += log_eig;
                *log_rpl_sum += log_rpl;
                *updates += 1;
                if stats.env_step.saturating_sub(start) >= ws.env_steps
                    && *updates >= ws.min_updates
                {
                    let n = *updates as f64;
                    self.delta = (*drift_sum / n).clamp(c.delta_min, c.delta_max);
                    if matches!(c.rule, Rule::Controller(_)) {
                        self.anchor = Some(Anchor {
                            delta0: self.delta,
                            log_eig0: *log_eig_sum / n,
                            log_rpl0: *log_rpl_sum / n,
                            log_eig: *log_eig_sum / n,
                            log_rpl: *log_rpl_sum / n,
                        });
                    }
                    self.phase = Phase::Active;
                }
            }
            Phase::Active => match &c.rule {
                Rule::Literal => {
                    let delta = (self.delta
                        + c.eta_delta * (c.tau_eig * stats.eig - c.tau_rpl * stats.rpl))
                        .clamp(c.delta_min, c.delta_max);
                    let beta = (self.beta + c.eta_beta * (drift - self.delta))
                        .clamp(c.beta_min, c.beta_max);
                    self.delta = delta;
                    self.beta = beta;
                }
                Rule::Controller(k) => {
                    let a = self.anchor.get_or_insert(Anchor {
                        // no warm start: anchored at δ_init and the first batch's signals
                        delta0: self.delta,
                        log_eig0: log_eig,
                        log_rpl0: log_rpl,
                        log_eig,
                        log_rpl,
                    });
                    // β on the relative error, with the old δ_t (as eq:beta_update)
                    let error = ((drift - self.delta) / self.delta).clamp(-1.0, 1.0);
                    self.beta =
                        (self.beta * (k.eta_log_beta * error).exp()).clamp(c.beta_min, c.beta_max);
                    a.log_eig += k.ema * (log_eig - a.log_eig);
                    a.log_rpl += k.ema * (log_rpl - a.log_rpl);
                    let moved =
                        c.tau_eig * (a.log_eig - a.log_eig0) - c.tau_rpl * (a.log_rpl - a.log_rpl0);
                    self.delta =
                        (a.delta0 * (k.gain * moved).exp()).clamp(c.delta_min, c.delta_max);
                }
            },
        }
        Ok(())
    }
}

/// One of the regions GIRL ships, as a single serialisable type.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
// one per task, kept in a Vec: the size difference costs nothing, a Box would cost an indirection
#[allow(clippy::large_enum_variant)]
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
