//! A run's configuration: what `config.json` holds, its validation and `--set` overrides, and
//! the env (or suite) it names.

use std::path::PathBuf;

use girl_envs::EnvOptions;
use girl_traits::{Env, Error as TraitsError};
use serde::{Deserialize, Serialize};

use crate::presets::{AgentConfig, EnvSpec, Preset, Size};
use crate::{Error, Result};

/// Everything a run is: saved as `config.json` in its directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// An env id (`native/reacher`, `dmc/cheetah-run`, ...) or `suite:NAME` for a multi-task run.
    pub env: String,
    /// Env options (observations, frame size, action repeat, distractors).
    pub env_options: EnvOptions,
    /// The preset the agent came from (for tables).
    pub preset: Preset,
    /// The preset's size.
    pub size: Size,
    /// The run's seed.
    pub seed: u64,
    /// Env steps to train for (the run stops at the first episode end at or after it).
    pub steps: u64,
    /// Random-action steps before the first update (5·10⁴ in the paper).
    pub prefill: u64,
    /// Env steps per update: the paper's 1:4 collect/update ratio read as one update every
    /// four env steps (a replay ratio of B·T/4 ≈ 625, close to DreamerV3's 512).
    pub env_steps_per_update: u64,
    /// Sequences per batch B.
    pub batch: usize,
    /// Steps per sequence T.
    pub seq: usize,
    /// Env steps between evaluations (0: only at the end).
    pub eval_every: u64,
    /// Evaluation episodes per task.
    pub eval_episodes: usize,
    /// Env steps between checkpoints (taken at the next episode end).
    pub checkpoint_every: u64,
    /// Updates between train-metric lines in `metrics.jsonl`.
    pub log_every: u64,
    /// Longest DFM horizon L measured on held-out evaluation episodes.
    pub dfm_horizon: usize,
    /// Gradient steps of the grounder's own pretraining on the prefill's states, run once
    /// before the first update (the MSAE's 5·10⁴ in the paper; 0 skips it; grounders without a
    /// pretraining ignore it).
    #[serde(default)]
    pub grounder_pretrain_steps: usize,
    /// The agent.
    pub agent: AgentConfig,
}

impl RunConfig {
    /// A run of `preset` on `env` at `size`, with that size's loop defaults.
    pub fn new(
        env: &str,
        env_options: EnvOptions,
        preset: Preset,
        size: Size,
        seed: u64,
        dinov2: Option<PathBuf>,
    ) -> Result<Self> {
        let spec = env_spec(env, &env_options)?;
        let agent = preset.config(size, &spec, dinov2)?;
        let paper = size == Size::Paper;
        Ok(Self {
            env: env.to_string(),
            env_options,
            preset,
            size,
            seed,
            steps: if paper { 1_000_000 } else { 20_000 },
            prefill: if paper { 50_000 } else { 1_000 },
            env_steps_per_update: 4,
            batch: if paper { 50 } else { 16 },
            seq: if paper { 50 } else { 32 },
            eval_every: if paper { 50_000 } else { 5_000 },
            eval_episodes: 10,
            checkpoint_every: if paper { 50_000 } else { 5_000 },
            log_every: 25,
            dfm_horizon: if paper { 1000 } else { 50 },
            grounder_pretrain_steps: if paper { 50_000 } else { 500 },
            agent,
        })
    }

    /// Rejects nonsense before a run starts.
    pub fn validate(&self) -> Result<()> {
        self.agent.validate()?;
        self.env_options.validate()?;
        if self.batch == 0
            || self.seq < 2
            || self.env_steps_per_update == 0
            || self.eval_episodes == 0
        {
            return Err(TraitsError::invalid(
                "run",
                "batch ≥ 1, seq ≥ 2, env_steps_per_update ≥ 1 and eval_episodes ≥ 1 are required",
            )
            .into());
        }
        Ok(())
    }

    /// Applies `PATH=VALUE` overrides through the configuration's JSON form (`PATH` dotted,
    /// `VALUE` JSON or a bare string), then validates: `agent.actor_critic.entropy=0.01`,
    /// `batch=16`. An unknown path is an error.
    pub fn with_overrides(self, sets: &[String]) -> Result<Self> {
        if sets.is_empty() {
            return Ok(self);
        }
        let bad = |s: &str, why: String| -> Error {
            TraitsError::invalid(format!("--set {s}"), why).into()
        };
        let mut v = serde_json::to_value(&self).map_err(|e| TraitsError::external("config", e))?;
        for s in sets {
            let (path, value) = s
                .split_once('=')
                .ok_or_else(|| bad(s, "expected PATH=VALUE".into()))?;
            let value: serde_json::Value = serde_json::from_str(value)
                .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
            let mut at = &mut v;
            for key in path.split('.') {
                at = at
                    .get_mut(key)
                    .ok_or_else(|| bad(s, format!("no field `{key}` in the run configuration")))?;
            }
            *at = value;
        }
        let cfg: RunConfig = serde_json::from_value(v).map_err(|e| {
            TraitsError::invalid("--set", format!("the overridden configuration: {e}"))
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub(super) fn task_ids(&self) -> Result<Vec<String>> {
        task_ids(&self.env)
    }
}

fn task_ids(env: &str) -> Result<Vec<String>> {
    Ok(match env.strip_prefix("suite:") {
        Some(name) => girl_envs::suite(name)?.tasks,
        None => vec![env.to_string()],
    })
}

pub(super) fn make_env(id: &str, opts: &EnvOptions) -> Result<Box<dyn Env>> {
    Ok(girl_envs::make(id, opts)?)
}

/// What the presets need to know about an env (or suite), read from its spaces.
pub fn env_spec(env: &str, opts: &EnvOptions) -> Result<EnvSpec> {
    let ids = task_ids(env)?;
    let e = make_env(&ids[0], opts)?;
    let obs = e.observation_space();
    if let Some(p) = obs.pixels {
        if p.height != p.width {
            return Err(TraitsError::invalid(
                "pixels",
                format!(
                    "the world model needs square frames, got {}×{}",
                    p.height, p.width
                ),
            )
            .into());
        }
    }
    Ok(EnvSpec {
        state_dim: obs.state.as_ref().map(|s| s.dim()),
        pixels: obs.pixels.map(|p| p.height),
        action_dim: e.action_space().dim(),
        tasks: ids.len(),
    })
}
