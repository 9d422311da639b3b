//! Typed presets: the paper's variants (sec:ablations) at the paper's sizes and at a CPU size.

use std::path::PathBuf;

use girl_grounding::{
    ConstantConfig, Dinov2GrounderConfig, DistillingConfig, GrounderConfig, MsaeConfig,
    StudentConfig, VaeConfig,
};
use girl_rssm::{ObsConfig, RssmConfig};
use girl_traits::Error as TraitsError;
use girl_trust::{AdaptiveConfig, ControllerConfig, Rule, TrustRegionConfig, WarmStart};
use serde::{Deserialize, Serialize};

use crate::actor_critic::ActorCriticConfig;
use crate::agent::UpdateConfig;
use crate::replay::ReplayConfig;
use crate::Result;

/// The agent variants of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
#[value(rename_all = "kebab-case")]
pub enum Preset {
    /// GIRL: grounded prior (DINOv2 for pixels, the MSAE for states), adaptive trust region,
    /// K = 5 priors, intrinsic EIG bonus.
    Girl,
    /// GIRL with the paper's dual update as written (eq:delta_update, eq:beta_update: the
    /// `literal` rule) in place of the controller; everything else as GIRL.
    GirlLiteral,
    /// GIRL-NoGround: a learned constant in place of c_t.
    NoGround,
    /// GIRL-FixedBeta: β fixed at 1.
    FixedBeta,
    /// GIRL-VAE: a task-trained conv VAE in place of DINOv2 (pixels).
    Vae,
    /// GIRL-NoIntrinsic: α = 0.
    NoIntrinsic,
    /// GIRL-Distill: the distilled CNN student that retires the DINOv2 teacher (pixels).
    Distill,
    /// A Dreamer-style baseline: no grounding, fixed β = 1, one prior, no intrinsic bonus.
    Dreamer,
}

impl Preset {
    /// Every preset, in the paper's table order.
    pub const ALL: [Preset; 8] = [
        Self::Girl,
        Self::GirlLiteral,
        Self::NoGround,
        Self::FixedBeta,
        Self::Vae,
        Self::NoIntrinsic,
        Self::Distill,
        Self::Dreamer,
    ];

    /// The name used in score files and tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Girl => "GIRL",
            Self::GirlLiteral => "GIRL-Literal",
            Self::NoGround => "GIRL-NoGround",
            Self::FixedBeta => "GIRL-FixedBeta",
            Self::Vae => "GIRL-VAE",
            Self::NoIntrinsic => "GIRL-NoIntrinsic",
            Self::Distill => "GIRL-Distill",
            Self::Dreamer => "Dreamer",
        }
    }
}

/// Model sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Size {
    /// tab:hyperparams: GRU 512, z 32, d_g 128, batch 50 × 50.
    Paper,
    /// A CPU size for tests and short runs.
    Small,
}

/// What the env gives, as the presets need it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EnvSpec {
    /// State-vector length, if any.
    pub state_dim: Option<usize>,
    /// Square frame size, if pixels.
    pub pixels: Option<usize>,
    /// Action length.
    pub action_dim: usize,
    /// Tasks (1 for single-task).
    pub tasks: usize,
}

/// Everything an agent is built from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// The world model.
    pub rssm: RssmConfig,
    /// The grounder.
    pub grounder: GrounderConfig,
    /// The trust region (one per task in multi-task runs).
    pub trust: TrustRegionConfig,
    /// The actor–critic.
    pub actor_critic: ActorCriticConfig,
    /// The update's own settings.
    pub update: UpdateConfig,
    /// The replay.
    pub replay: ReplayConfig,
}

impl AgentConfig {
    /// Checks every part and their agreement.
    pub fn validate(&self) -> Result<()> {
        self.rssm.validate()?;
        self.grounder.validate()?;
        self.trust.build()?;
        self.actor_critic.validate()?;
        self.update.validate()?;
        if let TrustRegionConfig::Adaptive(AdaptiveConfig {
            rule: Rule::Controller(k),
            ..
        }) = &self.trust
        {
            if k.drift_floor != self.rssm.loss.free_nats {
                return Err(TraitsError::invalid(
                    "trust.rule.drift_floor",
                    format!(
                        "{} differs from rssm.loss.free_nats = {}: the controller bounds the drift \
                         above the loss's free-nats floor, so set both",
                        k.drift_floor, self.rssm.loss.free_nats
                    ),
                )
                .into());
            }
        }
        if self.grounder.d_g() != self.rssm.d_g {
            return Err(TraitsError::shape(
                "grounder d_g vs rssm d_g",
                self.rssm.d_g,
                self.grounder.d_g(),
            )
            .into());
        }
        Ok(())
    }
}

/// `loss.semantic_prior` of the presets with a real grounder (docs/benchmarks.md, "Learning
/// curves against peers"): imagination conditions the prior on `Ψ(h_t)`, and a prior trained on
/// the real `c_t` drifts there far more than on `c_t` (at 0.5, where half the loss's positions
/// read `sg Ψ(h)`, still 3–21× the baseline's drift on the cells where GIRL trailed). At 1 the
/// prior is trained on what imagination gives it, the two rolls agree, and the trust region
/// bounds imagination's own prior; on the same seeds GIRL then ended above its 0.5 runs on every
/// cheetah-run and cartpole-swingup cell. The paper's eq:full is
/// `--set agent.rssm.loss.semantic_prior=0`.
pub const SEMANTIC_PRIOR: f64 = 1.0;

impl Preset {
    /// The agent configuration of this preset for an env, at a size. Pixel-grounded presets
    /// (GIRL on pixels, GIRL-Distill) need DINOv2 weights in the Hugging Face layout.
    pub fn config(
        self,
        size: Size,
        env: &EnvSpec,
        dinov2_weights: Option<PathBuf>,
    ) -> Result<AgentConfig> {
        let obs = match (env.state_dim, env.pixels) {
            (Some(d), Some(p)) => ObsConfig::mixed(d, p),
            (Some(d), None) => ObsConfig::state(d),
            (None, Some(p)) => ObsConfig::pixels(p),
            (None, None) => return Err(TraitsError::invalid("env", "observes nothing").into()),
        };
        let paper = size == Size::Paper;
        let mut rssm = if paper {
            RssmConfig::paper(obs, env.action_dim)
        } else {
            RssmConfig::small(obs, env.action_dim)
        };
        if env.tasks > 1 {
            rssm = rssm.with_tasks(env.tasks);
        }
        let dinov2 = |what: &str| -> Result<Dinov2GrounderConfig> {
            let weights = dinov2_weights.clone().ok_or_else(|| {
                TraitsError::invalid(format!("preset {what}"), "grounds pixels with DINOv2 and needs --dinov2-weights DIR/model.safetensors (Hugging Face facebook/dinov2-* layout, config.json beside it)")
            })?;
            let base = if paper {
                Dinov2GrounderConfig::paper()
            } else {
                Dinov2GrounderConfig::small()
            };
            Ok(Dinov2GrounderConfig { weights, ..base })
        };
        let msae = |d: usize| {
            if paper {
                MsaeConfig::paper(d)
            } else {
                MsaeConfig::small(d)
            }
        };
        let grounded = || -> Result<GrounderConfig> {
            match (env.pixels, env.state_dim) {
                (Some(_), _) if dinov2_weights.is_some() || env.state_dim.is_none() => {
                    Ok(GrounderConfig::Dinov2(dinov2(self.name())?))
                }
                (_, Some(d)) => Ok(GrounderConfig::Msae(msae(d))),
                _ => Ok(GrounderConfig::Dinov2(dinov2(self.name())?)),
            }
        };
        let constant = GrounderConfig::Constant(ConstantConfig::paper());
        let grounder = match self {
            Self::Girl | Self::GirlLiteral | Self::FixedBeta | Self::NoIntrinsic => grounded()?,
            Self::NoGround | Self::Dreamer => constant,
            Self::Vae => {
                if env.pixels.is_none() {
                    return Err(TraitsError::invalid(
                        "preset GIRL-VAE",
                        "needs pixel observations",
                    )
                    .into());
                }
                GrounderConfig::Vae(if paper {
                    VaeConfig::paper()
                } else {
                    VaeConfig::small()
                })
            }
            Self::Distill => {
                if env.pixels.is_none() {
                    return Err(TraitsError::invalid(
                        "preset GIRL-Distill",
                        "needs pixel observations",
                    )
                    .into());
                }
                GrounderConfig::DistilledCnn(DistillingConfig {
                    teacher: dinov2(self.name())?,
                    student: if paper {
                        StudentConfig::paper()
                    } else {
                        StudentConfig::small()
                    },
                    ..DistillingConfig::default()
                })
            }
        };
        let mut grounder = grounder;
        set_d_g(&mut grounder, rssm.d_g);
        let warm = if paper {
            WarmStart::default()
        } else {
            WarmStart {
                env_steps: 1000,
                min_updates: 1,
            }
        };
        let trust = match self {
            Self::FixedBeta | Self::Dreamer => TrustRegionConfig::Fixed { beta: 1.0 },
            Self::GirlLiteral => TrustRegionConfig::Adaptive(AdaptiveConfig {
                warm_start: Some(warm),
                ..AdaptiveConfig::paper()
            }),
            _ => TrustRegionConfig::Adaptive(AdaptiveConfig {
                warm_start: Some(warm),
                rule: Rule::Controller(ControllerConfig {
                    drift_floor: rssm.loss.free_nats,
                    ..ControllerConfig::default()
                }),
                ..AdaptiveConfig::controlled()
            }),
        };
        if self == Self::Dreamer {
            rssm.ensemble = 1;
        }
        if !matches!(self, Self::NoGround | Self::Dreamer) {
            // a real grounder: the loss's prior reads sg Ψ(h), as imagination does
            rssm.loss.semantic_prior = SEMANTIC_PRIOR;
        }
        let mut actor_critic = if paper {
            ActorCriticConfig::paper()
        } else {
            ActorCriticConfig::small()
        };
        actor_critic.tasks = if env.tasks > 1 { env.tasks } else { 0 };
        let update = UpdateConfig {
            intrinsic: if matches!(self, Self::NoIntrinsic | Self::Dreamer) {
                0.0
            } else {
                0.01
            },
            wm_lr: if paper { 6e-4 } else { 1e-3 },
            ..UpdateConfig::default()
        };
        let replay = if paper {
            ReplayConfig::default()
        } else {
            ReplayConfig {
                capacity: 200_000,
                ..ReplayConfig::default()
            }
        };
        let cfg = AgentConfig {
            rssm,
            grounder,
            trust,
            actor_critic,
            update,
            replay,
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

fn set_d_g(g: &mut GrounderConfig, d: usize) {
    match g {
        GrounderConfig::Dinov2(c) => c.d_g = d,
        GrounderConfig::Msae(c) => c.d_g = d,
        GrounderConfig::Vae(c) => c.d_g = d,
        GrounderConfig::DistilledCnn(c) => {
            c.teacher.d_g = d;
            c.student.d_g = d;
        }
        GrounderConfig::Constant(c) => c.d_g = d,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state_env() -> EnvSpec {
        EnvSpec {
            state_dim: Some(4),
            pixels: None,
            action_dim: 2,
            tasks: 1,
        }
    }

    /// The presets with a real grounder train the loss's prior on Ψ(h) at every position; the
    /// constant ones (whose Ψ only regresses the constant) do not.
    #[test]
    fn grounded_presets_train_the_prior_on_psi() {
        for size in [Size::Small, Size::Paper] {
            for p in [
                Preset::Girl,
                Preset::GirlLiteral,
                Preset::FixedBeta,
                Preset::NoIntrinsic,
            ] {
                let c = p.config(size, &state_env(), None).unwrap();
                assert_eq!(c.rssm.loss.semantic_prior, SEMANTIC_PRIOR, "{p:?}");
            }
            for p in [Preset::NoGround, Preset::Dreamer] {
                let c = p.config(size, &state_env(), None).unwrap();
                assert_eq!(c.rssm.loss.semantic_prior, 0.0, "{p:?}");
            }
        }
    }

    /// GIRL and its ablations use the controller with the world model's free nats as floor;
    /// GIRL-Literal the paper's rule and δ range; a floor that differs from the free nats is
    /// rejected with a typed error that names both.
    #[test]
    fn trust_rules_of_the_presets() {
        for size in [Size::Small, Size::Paper] {
            let girl = Preset::Girl.config(size, &state_env(), None).unwrap();
            let TrustRegionConfig::Adaptive(a) = &girl.trust else {
                panic!("GIRL's region is adaptive")
            };
            assert_eq!(
                a.rule,
                Rule::Controller(ControllerConfig {
                    drift_floor: girl.rssm.loss.free_nats,
                    ..ControllerConfig::default()
                })
            );
            let lit = Preset::GirlLiteral
                .config(size, &state_env(), None)
                .unwrap();
            let TrustRegionConfig::Adaptive(l) = &lit.trust else {
                panic!("GIRL-Literal's region is adaptive")
            };
            assert_eq!(l.rule, Rule::Literal);
            assert_eq!(l.delta_max, AdaptiveConfig::paper().delta_max);
            assert_eq!(l.warm_start, a.warm_start);
            let mut bad = girl.clone();
            bad.rssm.loss.free_nats = 0.5;
            let err = bad.validate().unwrap_err().to_string();
            assert!(
                err.contains("drift_floor") && err.contains("free_nats"),
                "{err}"
            );
        }
    }
}
