//! Configuration: the world model's sizes and loss weights, with the paper's values
//! (tab:hyperparams, sec:details) as [`RssmConfig::paper`] and a small CPU preset.

use girl_traits::SignalConfig;
use serde::{Deserialize, Serialize};

use crate::error::{invalid, Result};

/// Pixel observations: `channels × size × size` frames, `f32` in `[0, 1]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PixelConfig {
    /// Colour channels (3 for RGB).
    pub channels: usize,
    /// Frame height and width (64 in the paper); a multiple of 8 (three stride-2 layers).
    pub size: usize,
}

impl Default for PixelConfig {
    fn default() -> Self {
        Self {
            channels: 3,
            size: 64,
        }
    }
}

/// What the environment observes: a state vector, pixels, or both (then both encoders run and
/// their embeddings are concatenated; both decoders reconstruct).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObsConfig {
    /// State-vector dimension `d_s`, if the env gives states.
    pub state_dim: Option<usize>,
    /// Pixel frames, if the env gives them.
    pub pixels: Option<PixelConfig>,
}

impl ObsConfig {
    /// State vectors of dimension `dim` only.
    pub fn state(dim: usize) -> Self {
        Self {
            state_dim: Some(dim),
            pixels: None,
        }
    }

    /// RGB frames of `size × size` only.
    pub fn pixels(size: usize) -> Self {
        Self {
            state_dim: None,
            pixels: Some(PixelConfig { channels: 3, size }),
        }
    }

    /// Both a state vector and RGB frames.
    pub fn mixed(dim: usize, size: usize) -> Self {
        Self {
            state_dim: Some(dim),
            pixels: Some(PixelConfig { channels: 3, size }),
        }
    }
}

/// Which latent imagination (and the open-loop roll of DFM) samples `z` from, given the K prior
/// members at a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MemberChoice {
    /// A member drawn uniformly at random, independently per step and per trajectory, then a
    /// reparameterised draw from it: an exact sample of the uniform mixture (the predictive
    /// distribution of eq:eig/eq:rpl), so imagined trajectories see the ensemble's disagreement.
    /// The default.
    #[default]
    Mixture,
    /// Always member `k` (`k < K`).
    Member {
        /// The member index.
        k: usize,
    },
    /// The moment-matched Gaussian of the mixture (mean of the means, total variance): one
    /// Gaussian, no member draw; smoother rollouts that ignore multi-modality.
    MomentMatched,
}

/// Weights of the loss terms of eq:full beyond β (which comes from the trust region).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// μ, the weight of `L_cm` in eq:full (0.1).
    pub consistency: f64,
    /// Weight of the semantic head's regression `‖Ψ(sg h) − sg c‖²` (not in the paper; 1).
    pub semantic: f64,
    /// Weight of the reward NLL (1).
    pub reward: f64,
    /// Weight of the continue-flag BCE (1).
    pub continuation: f64,
    /// Free nats: the drift term of the loss is `max(free_nats, Δ)` per position, so that the
    /// posterior may carry this much information about the observation at no cost (1, as
    /// DreamerV3). Without it a low-dimensional state decoder loses to the KL and the posterior
    /// collapses onto the prior. The trust region still sees the unclipped Δ.
    pub free_nats: f64,
    /// KL balancing (DreamerV2): the share of the β-weighted drift whose gradient trains the
    /// prior (`KL(sg q ‖ p)`); the rest (`KL(q ‖ sg p)`) trains the posterior. The forward
    /// value stays `β·Δ` for any share. 0.8.
    pub kl_balance: f64,
    /// Estimators of EIG and RPL for the trust region's statistics.
    pub signals: SignalConfig,
    /// Share of positions, drawn per position and update, whose prior is conditioned in the
    /// loss on the semantic head's `sg Ψ(h_t)` instead of the real `c_t` (not in the paper: 0,
    /// eq:full as written). Imagination conditions on `Ψ(h)`; a prior trained on the real `c_t`
    /// only learns to lean on what `c_t` knows of the current observation, which `Ψ(h)` cannot
    /// know, and its imagined rolls drift far more than its open-loop rolls on real `c_t`
    /// (docs/benchmarks.md, "Learning curves against peers").
    pub semantic_prior: f64,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            consistency: 0.1,
            semantic: 1.0,
            reward: 1.0,
            continuation: 1.0,
            free_nats: 1.0,
            kl_balance: 0.8,
            signals: SignalConfig::default(),
            semantic_prior: 0.0,
        }
    }
}

/// The world model's configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RssmConfig {
    /// What is observed.
    pub obs: ObsConfig,
    /// Action dimension.
    pub action_dim: usize,
    /// Deterministic state (GRU) size (512).
    pub deter: usize,
    /// Stochastic latent size `d` (32).
    pub stoch: usize,
    /// Width of every MLP hidden layer (512).
    pub hidden: usize,
    /// Output width of each encoder (state MLP, and CNN + MLP for pixels).
    pub embed: usize,
    /// Channels of the first conv layer; the CNN has `depth, 2·depth, 4·depth` (32/64/128).
    pub cnn_depth: usize,
    /// Grounding dimension `d_g` (128); `grounding_dim` in files written before 0.2.
    #[serde(alias = "grounding_dim")]
    pub d_g: usize,
    /// Number of tasks for the one-hot task embedding concatenated to `c` (sec:metaworld);
    /// 0 for none.
    pub tasks: usize,
    /// Prior ensemble size K (5).
    pub ensemble: usize,
    /// Hidden width of the projector `f_ψ` (128).
    pub projector_hidden: usize,
    /// Lower bound of every latent σ: `σ = 2·sigmoid(raw/2) + min_std`.
    pub min_std: f64,
    /// Which latent imagination samples from.
    pub imagine_member: MemberChoice,
    /// Loss weights.
    pub loss: LossConfig,
}

impl Default for RssmConfig {
    /// The paper's sizes for a 39-dimensional state and 4-dimensional action (Meta-World).
    fn default() -> Self {
        Self::paper(ObsConfig::state(39), 4)
    }
}

impl RssmConfig {
    /// The paper's world model (tab:hyperparams, sec:details) for the given observations and
    /// action dimension.
    pub fn paper(obs: ObsConfig, action_dim: usize) -> Self {
        Self {
            obs,
            action_dim,
            deter: 512,
            stoch: 32,
            hidden: 512,
            embed: 512,
            cnn_depth: 32,
            d_g: 128,
            tasks: 0,
            ensemble: 5,
            projector_hidden: 128,
            min_std: 0.1,
            imagine_member: MemberChoice::default(),
            loss: LossConfig::default(),
        }
    }

    /// A small model that trains in seconds on a CPU (tests, smoke runs).
    pub fn small(obs: ObsConfig, action_dim: usize) -> Self {
        Self {
            deter: 64,
            stoch: 8,
            hidden: 64,
            embed: 64,
            cnn_depth: 8,
            d_g: 16,
            ensemble: 3,
            projector_hidden: 32,
            ..Self::paper(obs, action_dim)
        }
    }

    /// The paper's model with a one-hot embedding of `tasks` tasks (MT10: 10).
    pub fn with_tasks(mut self, tasks: usize) -> Self {
        self.tasks = tasks;
        self
    }

    /// The width of the conditioning vector `c' = [c, e_task]` that the prior's gate reads.
    pub fn cond_dim(&self) -> usize {
        self.d_g + self.tasks
    }

    /// The width of the feature `[h, z]` the heads read.
    pub fn feat_dim(&self) -> usize {
        self.deter + self.stoch
    }

    /// The encoders' total output width.
    pub fn embed_dim(&self) -> usize {
        self.embed
            * (usize::from(self.obs.state_dim.is_some()) + usize::from(self.obs.pixels.is_some()))
    }

    /// Rejects nonsense before any weight is made.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("action_dim", self.action_dim),
            ("deter", self.deter),
            ("stoch", self.stoch),
            ("hidden", self.hidden),
            ("embed", self.embed),
            ("d_g", self.d_g),
            ("ensemble (K)", self.ensemble),
            ("projector_hidden", self.projector_hidden),
        ];
        for (what, v) in positive {
            if v == 0 {
                return Err(invalid(what, "must be at least 1"));
            }
        }
        if self.obs.state_dim.is_none() && self.obs.pixels.is_none() {
            return Err(invalid(
                "obs",
                "observes nothing: give a state dimension, pixels, or both",
            ));
        }
        if self.obs.state_dim == Some(0) {
            return Err(invalid("obs.state_dim", "must be at least 1"));
        }
        if let Some(p) = self.obs.pixels {
            if p.channels == 0 {
                return Err(invalid("obs.pixels.channels", "must be at least 1"));
            }
            if p.size < 8 || p.size % 8 != 0 {
                return Err(invalid(
                    "obs.pixels.size",
                    format!("{} is not a positive multiple of 8", p.size),
                ));
            }
            if self.cnn_depth == 0 {
                return Err(invalid(
                    "cnn_depth",
                    "must be at least 1 with pixel observations",
                ));
            }
        }
        if !(self.min_std.is_finite() && self.min_std > 0.0) {
            return Err(invalid(
                "min_std",
                format!("{} is not a positive number", self.min_std),
            ));
        }
        if let MemberChoice::Member { k } = self.imagine_member {
            if k >= self.ensemble {
                return Err(invalid(
                    "imagine_member",
                    format!("member {k} of an ensemble of {}", self.ensemble),
                ));
            }
        }
        let l = &self.loss;
        for (what, v) in [
            ("loss.consistency (μ)", l.consistency),
            ("loss.semantic", l.semantic),
            ("loss.reward", l.reward),
            ("loss.continuation", l.continuation),
            ("loss.free_nats", l.free_nats),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(what, format!("{v} is not a non-negative number")));
            }
        }
        for (what, v) in [
            ("loss.kl_balance", l.kl_balance),
            ("loss.semantic_prior", l.semantic_prior),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(what, format!("{v} is outside [0, 1]")));
            }
        }
        Ok(())
    }
}

/// Optimiser settings of the world-model train step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Adam learning rate (6·10⁻⁴, tab:hyperparams).
    pub lr: f64,
    /// Adam β₁.
    pub beta1: f64,
    /// Adam β₂.
    pub beta2: f64,
    /// Adam ε.
    pub eps: f64,
    /// Global gradient-norm clip (100, as the actor–critic of sec:details); `None` for none.
    pub grad_clip: Option<f64>,
    /// Parameter groups the optimiser leaves untouched.
    pub frozen: Vec<crate::ParamGroup>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            lr: 6e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            grad_clip: Some(100.0),
            frozen: Vec::new(),
        }
    }
}

impl TrainConfig {
    /// Rejects nonsense.
    pub fn validate(&self) -> Result<()> {
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(invalid("lr", format!("{} is not positive", self.lr)));
        }
        for (what, b) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&b) {
                return Err(invalid(what, format!("{b} is outside [0, 1)")));
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(invalid("eps", format!("{} is not positive", self.eps)));
        }
        if let Some(c) = self.grad_clip {
            if !(c.is_finite() && c > 0.0) {
                return Err(invalid("grad_clip", format!("{c} is not positive")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_round_trip() {
        for c in [
            RssmConfig::default(),
            RssmConfig::paper(ObsConfig::mixed(24, 64), 6).with_tasks(10),
            RssmConfig::small(ObsConfig::pixels(16), 2),
        ] {
            c.validate().unwrap();
            let back: RssmConfig =
                serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
            assert_eq!(back, c);
        }
        TrainConfig::default().validate().unwrap();
    }

    #[test]
    fn nonsense_is_rejected() {
        let ok = RssmConfig::small(ObsConfig::state(3), 2);
        let mut c = ok.clone();
        c.ensemble = 0;
        assert!(c.validate().is_err());
        let mut c = ok.clone();
        c.obs = ObsConfig::default();
        assert!(c.validate().is_err());
        let mut c = ok.clone();
        c.obs = ObsConfig::pixels(20);
        assert!(c.validate().is_err());
        let mut c = ok.clone();
        c.imagine_member = MemberChoice::Member { k: 3 };
        assert!(c.validate().is_err());
        let mut c = ok;
        c.min_std = 0.0;
        assert!(c.validate().is_err());
        assert!(serde_json::from_str::<RssmConfig>(r#"{"nonsense": 1}"#).is_err());
    }

    #[test]
    fn reads_the_old_name_of_d_g() {
        let c: RssmConfig = serde_json::from_str(r#"{"grounding_dim": 7}"#).unwrap();
        assert_eq!(c.d_g, 7);
        assert!(serde_json::to_string(&c).unwrap().contains(r#""d_g":7"#));
    }
}
