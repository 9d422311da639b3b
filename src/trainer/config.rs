//! A run's configuration: what `config.json` holds, its validation and `--set` overrides, and
//! the env (or suite) it names.

use std::path::PathBuf;

use girl_envs::EnvOptions;
use girl_traits::{Env, Error as TraitsError};
use serde::{Deserialize, Serialize};

use crate::device::DeviceSpec;
use crate::presets::{AgentConfig, EnvSpec, Preset, Size};
use crate::{Error, Result};

/// Paths that `--set` may not change, with the flag that does: the env, its observations and
/// the preset built the agent's configuration (its input and output sizes, its defaults), so
/// they change only through the CLI flags that rebuild it.
const FIXED_BY_FLAGS: [(&str, &str); 7] = [
    ("env", "--env"),
    ("env_options.obs", "--obs"),
    ("env_options.width", "--obs pixels with its frame size"),
    ("env_options.height", "--obs pixels with its frame size"),
    ("preset", "--preset"),
    ("size", "--size"),
    (
        "env_options",
        "--obs / --action-repeat, or one field of env_options",
    ),
];

/// The settings a resumed run may change (`girl train` on an existing run directory with other
/// flags or `--set`s): the length of the run, evaluation and checkpoint cadence, logging, and
/// the optimisers' learning rates, gradient clips and the entropy bonus (its weight, target and
/// the target's bounds and step), which act from the next
/// update on, the device, and the Python bridge's per-call deadline. Everything else (shapes, the env, seeds, the replay, the trust region, the loss)
/// would silently make another run out of the saved one, so it is refused with the list of
/// differences.
pub const RESUME_SAFE: [&str; 18] = [
    "steps",
    "device",
    "env_options.bridge_timeout_s",
    "eval_every",
    "eval_episodes",
    "checkpoint_every",
    "log_every",
    "dfm_horizon",
    "agent.update.wm_lr",
    "agent.update.wm_grad_clip",
    "agent.actor_critic.actor_lr",
    "agent.actor_critic.critic_lr",
    "agent.actor_critic.grad_clip",
    "agent.actor_critic.entropy",
    "agent.actor_critic.entropy_target",
    "agent.actor_critic.entropy_lr",
    "agent.actor_critic.entropy_min",
    "agent.actor_critic.entropy_max",
];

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
    /// Where the tensors live (`cpu`, `cuda:N`, `metal:N`; [`crate::device`]). A resume may
    /// change it: a checkpoint written on one device loads on another.
    #[serde(default)]
    pub device: DeviceSpec,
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
            device: DeviceSpec::Cpu,
            agent,
        })
    }

    /// Rejects nonsense before a run starts.
    pub fn validate(&self) -> Result<()> {
        if !self.device.built() {
            return Err(Error::DeviceUnavailable {
                device: self.device.to_string(),
                feature: self.device.feature().unwrap_or("none"),
            });
        }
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
        if self.dfm_horizon == 0 {
            return Err(TraitsError::invalid(
                "dfm_horizon",
                "must be at least 1 (the held-out DFM(L) needs L ≥ 1)",
            )
            .into());
        }
        // multi-task runs split the capacity into one ring per task
        let (capacity, tasks) = (self.agent.replay.capacity, self.task_ids()?.len());
        if capacity / tasks < self.seq {
            let split = if tasks > 1 {
                format!(" split over {tasks} tasks ({} each)", capacity / tasks)
            } else {
                String::new()
            };
            return Err(TraitsError::invalid(
                "agent.replay.capacity",
                format!(
                    "{capacity} steps{split} cannot hold one sequence of seq = {}",
                    self.seq
                ),
            )
            .into());
        }
        self.check_memory()
    }

    /// A rough bound on the memory one update needs (weights with their gradients and Adam
    /// moments, the batch's activations, the imagined rollout's): sizes that cannot be allocated
    /// are a typed [`Error::TooLarge`] here, before anything runs, not an allocation failure that
    /// aborts the process later.
    fn check_memory(&self) -> Result<()> {
        let r = &self.agent.rssm;
        let ac = &self.agent.actor_critic;
        let w = |v: usize| v as u128;
        let obs = w(r.obs.state_dim.unwrap_or(0))
            + r.obs
                .pixels
                .map_or(0, |p| w(p.channels) * w(p.size) * w(p.size));
        let (deter, stoch, hid, k) = (w(r.deter), w(r.stoch), w(r.hidden), w(r.ensemble));
        let feat = deter + stoch;
        let params = 4 * deter * (deter + stoch + w(r.action_dim) + w(r.embed))
            + k * deter * hid
            + 4 * hid * (feat + w(r.embed))
            + 8 * w(ac.hidden) * (feat + w(ac.hidden) + w(r.action_dim));
        let rows = w(self.batch) * w(self.seq);
        let wide = deter + stoch + w(r.embed) + k * hid + hid;
        let batch = rows * (obs + 8 * wide);
        let horizon = w(self.agent.update.horizon) + 1;
        let imagined = rows * horizon * (4 * wide + 8 * w(ac.hidden));
        let need = 4 * (4 * params + batch + imagined);
        let available = crate::replay::available_memory().map_or(u128::from(u64::MAX), u128::from);
        if need > available {
            return Err(Error::TooLarge {
                what: format!(
                    "an update at batch {} × seq {} with deter {}, hidden {}, K = {}, actor–critic hidden {}",
                    self.batch, self.seq, r.deter, r.hidden, r.ensemble, ac.hidden
                ),
                need,
                available,
            });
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
            if let Some((fixed, flag)) = FIXED_BY_FLAGS.iter().find(|(f, _)| path == *f) {
                return Err(bad(
                    s,
                    format!("`{fixed}` chose the agent's shapes and defaults: set it with its own flag ({flag}), not --set"),
                ));
            }
            let value: serde_json::Value = serde_json::from_str(value)
                .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
            let mut at = &mut v;
            let mut walked = String::new();
            for key in path.split('.') {
                if at.is_null() {
                    return Err(bad(
                        s,
                        format!("`{walked}` is null (an option that is off): set it as a whole JSON object, not a field inside it"),
                    ));
                }
                at = at
                    .get_mut(key)
                    .ok_or_else(|| bad(s, format!("no field `{key}` in the run configuration")))?;
                walked = if walked.is_empty() {
                    key.to_string()
                } else {
                    format!("{walked}.{key}")
                };
            }
            *at = value;
        }
        let cfg: RunConfig = serde_json::from_value(v).map_err(|e| {
            TraitsError::invalid("--set", format!("the overridden configuration: {e}"))
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The dotted paths (leaves of the JSON form) where `self` and `other` differ.
    pub fn differences(&self, other: &RunConfig) -> Vec<String> {
        fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
            use serde_json::Value::Object;
            match (a, b) {
                (Object(x), Object(y)) => {
                    let keys: std::collections::BTreeSet<&String> =
                        x.keys().chain(y.keys()).collect();
                    for k in keys {
                        let p = if path.is_empty() {
                            k.clone()
                        } else {
                            format!("{path}.{k}")
                        };
                        let null = serde_json::Value::Null;
                        walk(
                            &p,
                            x.get(k).unwrap_or(&null),
                            y.get(k).unwrap_or(&null),
                            out,
                        );
                    }
                }
                _ if a != b => out.push(path.to_string()),
                _ => {}
            }
        }
        let (a, b) = (serde_json::to_value(self), serde_json::to_value(other));
        let mut out = Vec::new();
        match (a, b) {
            (Ok(a), Ok(b)) => walk("", &a, &b, &mut out),
            _ => out.push("(the configuration)".into()),
        }
        out
    }

    /// `self` with every setting that a saved `config.json` (`saved_file`, as read, and
    /// `saved`, the configuration it deserialises to) does not name taken from `saved`, for a
    /// resume: a file written before a setting
    /// existed reads it with the value that keeps the old run's behaviour (its serde default,
    /// e.g. `agent.update.state_tail = clip`), where a new run gets the current default, and the
    /// old run resumes under its own rule instead of being refused as a different run.
    /// [`RESUME_SAFE`] settings keep `self`'s value. Returns the configuration and the paths
    /// taken (those whose value changed), each with the value it took.
    pub fn adopt_unnamed(
        &self,
        saved: &RunConfig,
        saved_file: &serde_json::Value,
    ) -> Result<(RunConfig, Vec<(String, serde_json::Value)>)> {
        fn walk(
            path: &str,
            ours: &mut serde_json::Value,
            file: Option<&serde_json::Value>,
            saved: &serde_json::Value,
            taken: &mut Vec<(String, serde_json::Value)>,
        ) {
            use serde_json::Value::Object;
            match (ours, file) {
                (Object(o), Some(Object(f))) => {
                    for (k, v) in o.iter_mut() {
                        let p = if path.is_empty() {
                            k.clone()
                        } else {
                            format!("{path}.{k}")
                        };
                        let s = saved.get(k).unwrap_or(&serde_json::Value::Null);
                        walk(&p, v, f.get(k), s, taken);
                    }
                }
                (_, Some(_)) => {}
                (ours, None) => {
                    if *ours != *saved && !RESUME_SAFE.contains(&path) {
                        *ours = saved.clone();
                        taken.push((path.to_string(), saved.clone()));
                    }
                }
            }
        }
        let saved = json_form(saved)?;
        let mut ours = json_form(self)?;
        let mut taken = Vec::new();
        walk("", &mut ours, Some(saved_file), &saved, &mut taken);
        let cfg = serde_json::from_value(ours).map_err(config_json_error)?;
        Ok((cfg, taken))
    }

    /// Checks that a resume with `self` may continue the run saved with `saved`: every
    /// difference must be one of [`RESUME_SAFE`]. Returns the differences (all safe); the error
    /// lists the others.
    pub fn check_resume(&self, saved: &RunConfig) -> std::result::Result<Vec<String>, Vec<String>> {
        let (safe, refused): (Vec<String>, Vec<String>) = self
            .differences(saved)
            .into_iter()
            .partition(|p| RESUME_SAFE.contains(&p.as_str()));
        if refused.is_empty() {
            Ok(safe)
        } else {
            Err(refused)
        }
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

fn config_json_error(e: serde_json::Error) -> Error {
    TraitsError::invalid("config.json", format!("the run configuration: {e}")).into()
}

/// `cfg` as the JSON `config.json` holds.
fn json_form(cfg: &RunConfig) -> Result<serde_json::Value> {
    serde_json::to_value(cfg).map_err(config_json_error)
}

/// `cfg`'s JSON form without the settings at the dotted `paths` (a resumed run's file keeps not
/// naming what [`RunConfig::adopt_unnamed`] took from it).
pub(super) fn without(cfg: &RunConfig, paths: &[String]) -> Result<serde_json::Value> {
    let mut v = json_form(cfg)?;
    for p in paths {
        let (parent, last) = p.rsplit_once('.').unwrap_or(("", p));
        let pointer: String = parent
            .split('.')
            .filter(|k| !k.is_empty())
            .map(|k| format!("/{k}"))
            .collect();
        if let Some(obj) = v.pointer_mut(&pointer).and_then(|o| o.as_object_mut()) {
            obj.remove(last);
        }
    }
    Ok(v)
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

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> RunConfig {
        RunConfig::new(
            "native/reach",
            EnvOptions::default(),
            Preset::Girl,
            Size::Small,
            0,
            None,
        )
        .unwrap()
    }

    fn set(s: &[&str]) -> Result<RunConfig> {
        cfg().with_overrides(&s.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    }

    fn err(s: &[&str]) -> String {
        set(s).unwrap_err().to_string()
    }

    /// A new run squashes the states past the normaliser's clip; a run whose config was
    /// written before that choice resumes clipping them, under the rule it started with.
    #[test]
    fn the_state_tail_is_squash_for_new_runs_and_clip_for_older_configs() {
        use crate::normalise::StateTail;
        let c = cfg();
        assert_eq!(c.agent.update.state_tail, StateTail::Squash);
        let mut json = serde_json::to_value(&c).unwrap();
        let update = json["agent"]["update"].as_object_mut().unwrap();
        assert_eq!(update.remove("state_tail"), Some("squash".into()));
        let old: RunConfig = serde_json::from_value(json).unwrap();
        assert_eq!(old.agent.update.state_tail, StateTail::Clip);
        assert!(old.agent.update.refit_unscaled_states);
        for (v, want) in [
            ("\"refit\"", StateTail::Refit),
            ("\"clip\"", StateTail::Clip),
        ] {
            let c = set(&[&format!("agent.update.state_tail={v}")]).unwrap();
            assert_eq!(c.agent.update.state_tail, want);
        }
        assert!(err(&["agent.update.state_tail=\"log\""]).contains("overridden configuration"));
    }

    #[test]
    fn overrides_apply_and_bad_ones_are_typed_errors() {
        let c = set(&["batch=9", "agent.actor_critic.entropy=0.02"]).unwrap();
        assert_eq!((c.batch, c.agent.actor_critic.entropy), (9, 0.02));
        assert!(err(&["batch"]).contains("expected PATH=VALUE"));
        assert!(err(&["agent.nope=1"]).contains("no field `nope`"));
        assert!(err(&["batch=\"many\""]).contains("overridden configuration"));
        assert!(err(&["batch=-3"]).contains("overridden configuration"));
        for fixed in [
            "env=native/reacher",
            "preset=dreamer",
            "size=paper",
            "env_options.obs=pixels",
        ] {
            assert!(err(&[fixed]).contains("its own flag"), "{fixed}");
        }
        assert_eq!(
            set(&["env_options.action_repeat=2"])
                .unwrap()
                .env_options
                .action_repeat,
            2
        );
        // a path into an option that is off (null)
        let mut c = cfg();
        c.agent.rssm.obs.pixels = None;
        let e = c
            .with_overrides(&["agent.rssm.obs.pixels.size=64".to_string()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("`agent.rssm.obs.pixels` is null"), "{e}");
    }

    /// A resume takes from the saved file's run only what the file does not name and a resume
    /// may not change; a safe setting and one the file names keep the new configuration's value.
    #[test]
    fn a_resume_adopts_only_what_the_saved_file_does_not_name() {
        use crate::normalise::StateTail;
        let mut file = serde_json::to_value(cfg()).unwrap();
        file["agent"]["update"]
            .as_object_mut()
            .unwrap()
            .remove("state_tail");
        file["agent"]["actor_critic"]
            .as_object_mut()
            .unwrap()
            .remove("actor_lr");
        let ours = set(&["agent.actor_critic.actor_lr=0.001", "batch=9"]).unwrap();
        let saved: RunConfig = serde_json::from_value(file.clone()).unwrap();
        let (adopted, taken) = ours.adopt_unnamed(&saved, &file).unwrap();
        assert_eq!(
            taken,
            vec![("agent.update.state_tail".to_string(), "clip".into())]
        );
        assert_eq!(adopted.agent.update.state_tail, StateTail::Clip);
        assert_eq!(adopted.agent.actor_critic.actor_lr, 0.001);
        assert_eq!(adopted.batch, 9);
        assert_eq!(adopted.check_resume(&saved).unwrap_err(), vec!["batch"]);
        // a file that names everything gives nothing
        let full = serde_json::to_value(cfg()).unwrap();
        assert!(ours.adopt_unnamed(&cfg(), &full).unwrap().1.is_empty());
    }

    #[test]
    fn a_resume_may_change_the_safe_settings_only() {
        let saved = cfg();
        let ok = set(&[
            "steps=99",
            "agent.actor_critic.actor_lr=0.001",
            "eval_every=7",
        ])
        .unwrap();
        assert_eq!(
            ok.check_resume(&saved).unwrap(),
            vec!["agent.actor_critic.actor_lr", "eval_every", "steps"]
        );
        let bad = set(&["batch=3", "agent.rssm.deter=96", "log_every=2"]).unwrap();
        let diff = bad.check_resume(&saved).unwrap_err();
        assert_eq!(
            diff,
            vec!["agent.rssm.deter".to_string(), "batch".to_string()]
        );
        assert!(saved.differences(&saved).is_empty());
    }

    #[test]
    fn settings_that_cannot_run_are_refused_at_open() {
        assert!(err(&["dfm_horizon=0"]).contains("dfm_horizon"));
        assert!(err(&["agent.replay.capacity=10", "seq=32"]).contains("cannot hold one sequence"));
        // a multi-task run keeps one ring per task: each must hold a sequence
        let suite = RunConfig::new(
            "suite:native",
            EnvOptions::default(),
            Preset::Girl,
            Size::Small,
            0,
            None,
        )
        .unwrap();
        let e = suite
            .with_overrides(&["agent.replay.capacity=40".into(), "seq=32".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("split over") && e.contains("cannot hold one sequence"),
            "{e}"
        );
        let e = set(&["agent.rssm.deter=1000000000"]).unwrap_err();
        assert!(matches!(e, Error::TooLarge { .. }), "{e}");
        if !cfg!(feature = "cuda") {
            let e = set(&["device=cuda:1"]).unwrap_err();
            assert!(
                matches!(
                    e,
                    Error::DeviceUnavailable {
                        feature: "cuda",
                        ..
                    }
                ),
                "{e}"
            );
        }
        let e = set(&["batch=100000000000"]).unwrap_err();
        assert!(matches!(e, Error::TooLarge { .. }), "{e}");
        assert!(e.to_string().contains("too large"), "{e}");
    }
}
