//! The training loop: prefill, collect/update at the configured ratio, trust-region warm start
//! (inside the region), periodic evaluation and DFM on held-out episodes, JSONL metrics, a
//! progress bar, atomic checkpoints and exact resume.
//!
//! A run stops, and checkpoints are taken, only at episode boundaries: every episode starts
//! from `reset(seed_of(episode))`, so a resumed run continues exactly where the saved one was.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use girl_envs::EnvOptions;
use girl_rssm::Rssm;
use girl_traits::{
    Env, Error as TraitsError, Metrics, Noise, NoiseState, ObsBatch, Observation, TrustRegion,
};
use girl_trust::PerTask;
use serde::{Deserialize, Serialize};

use crate::actor_critic::ActorCritic;
use crate::agent::{Agent, AgentParts, AgentState};
use crate::batch::{observations, sequence_batch};
use crate::checkpoint::CheckpointStore;
use crate::fsio::atomic_write;
use crate::normalise::StateNorm;
use crate::presets::{AgentConfig, EnvSpec, Preset, Size};
use crate::replay::{Batch, Replay, StepLayout, StepRecord};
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
        self.env_options
            .validate()
            .map_err(|e| TraitsError::external("env options", e))?;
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

    fn task_ids(&self) -> Result<Vec<String>> {
        task_ids(&self.env)
    }
}

fn task_ids(env: &str) -> Result<Vec<String>> {
    Ok(match env.strip_prefix("suite:") {
        Some(name) => {
            girl_envs::suite(name)
                .map_err(|e| TraitsError::external("suite", e))?
                .tasks
        }
        None => vec![env.to_string()],
    })
}

fn make_env(id: &str, opts: &EnvOptions) -> Result<Box<dyn Env>> {
    girl_envs::make(id, opts).map_err(|e| TraitsError::external(format!("env {id}"), e).into())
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

/// The counters and RNG streams of a run, saved with each checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct LoopState {
    env_step: u64,
    updates: u64,
    episodes: u64,
    next_eval: u64,
    next_checkpoint: u64,
    action_noise: NoiseState,
    sample_noise: NoiseState,
    agent: AgentState,
}

/// A summary of a finished run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    /// Env steps taken.
    pub env_steps: u64,
    /// Updates made.
    pub updates: u64,
    /// Training episodes.
    pub episodes: u64,
    /// The last evaluation's metrics.
    pub last_eval: Metrics,
}

/// A training run in a directory.
pub struct Trainer {
    dir: PathBuf,
    cfg: RunConfig,
    envs: Vec<Box<dyn Env>>,
    agent: Agent,
    replays: Vec<Replay>,
    store: CheckpointStore,
    state: LoopState,
    action_noise: Noise,
    sample_noise: Noise,
    started: Instant,
    start_step: u64,
    last_eval: Metrics,
    show_progress: bool,
}

fn layout_of(env: &dyn Env) -> StepLayout {
    let o = env.observation_space();
    StepLayout {
        state_dim: o.state.as_ref().map_or(0, |s| s.dim()),
        pixels: o.pixels,
        action_dim: env.action_space().dim(),
        feature_dim: 0,
    }
}

/// The agent of a run. The replay layout's `feature_dim` is set here: a grounder with a frozen
/// backbone ([`Grounder::feature_dim`]) gets its features cached once per stored step.
fn build_agent(cfg: &RunConfig, mut layout: StepLayout, tasks: usize) -> Result<Agent> {
    let dev = Device::Cpu;
    let a = &cfg.agent;
    let wm = Rssm::new(a.rssm.clone(), &dev, cfg.seed)?;
    let grounder = a
        .grounder
        .build(&dev)
        .map_err(|e| TraitsError::external("grounder", e))?;
    layout.feature_dim = grounder.feature_dim().unwrap_or(0);
    let trust = PerTask::replicate(a.trust.build()?, tasks)?;
    let ac = ActorCritic::new(
        a.actor_critic.clone(),
        a.rssm.feat_dim(),
        layout.action_dim,
        cfg.seed ^ 0xa11ce,
    )?;
    let parts = AgentParts {
        world_model: wm,
        grounder,
        trust,
        actor_critic: ac,
    };
    Agent::new(parts, layout, a.update.clone(), tasks, cfg.seed)
}

impl Trainer {
    /// Opens `dir`: resumes the run saved there (its `config.json` must match `cfg` in everything
    /// but `steps`), or starts a new one and saves `cfg`.
    pub fn open(dir: &Path, cfg: RunConfig) -> Result<Self> {
        cfg.validate()?;
        // a GIRL_CPU_KERNEL this CPU cannot honour stops the run before anything is written
        girl_nn::simd::kernel_choice()?;
        let cpath = dir.join("config.json");
        let mut cfg = cfg;
        let resuming = cpath.exists();
        if resuming {
            let saved: RunConfig = serde_json::from_slice(&crate::fsio::read(&cpath)?)
                .map_err(|e| Error::corrupt(&cpath, e.to_string()))?;
            let mut cmp = saved.clone();
            cmp.steps = cfg.steps;
            if cmp != cfg {
                return Err(Error::corrupt(&cpath, "the run directory holds a different run (config differs in more than --steps); pick another --run-dir"));
            }
            cfg = cmp;
        }
        atomic_write(
            &cpath,
            &serde_json::to_vec_pretty(&cfg).map_err(|e| TraitsError::external("config", e))?,
        )?;
        let opts = &cfg.env_options;
        let envs = cfg
            .task_ids()?
            .iter()
            .map(|id| make_env(id, opts))
            .collect::<Result<Vec<_>>>()?;
        let layout = layout_of(envs[0].as_ref());
        for e in &envs {
            if layout_of(e.as_ref()) != layout {
                return Err(TraitsError::invalid(
                    "suite",
                    format!(
                        "{} observes or acts differently from {}",
                        e.id(),
                        envs[0].id()
                    ),
                )
                .into());
            }
        }
        let tasks = envs.len();
        let mut agent = build_agent(&cfg, layout, tasks)?;
        let layout = *agent.layout();
        let per_task =
            girl_traits::Error::invalid("replay", "capacity smaller than the number of tasks");
        let rcfg = crate::replay::ReplayConfig {
            capacity: (cfg.agent.replay.capacity / tasks).max(1),
            ..cfg.agent.replay.clone()
        };
        if rcfg.capacity < cfg.seq {
            return Err(per_task.into());
        }
        let store = CheckpointStore::new(dir, 2);
        let mut replays = Vec::with_capacity(tasks);
        let mut state = LoopState {
            env_step: 0,
            updates: 0,
            episodes: 0,
            next_eval: if cfg.eval_every == 0 {
                u64::MAX
            } else {
                cfg.eval_every
            },
            next_checkpoint: cfg.checkpoint_every.max(1),
            action_noise: Noise::new(cfg.seed ^ 0xac).state(),
            sample_noise: Noise::new(cfg.seed ^ 0x5a).state(),
            agent: agent.json_state(),
        };
        match store.latest::<LoopState>(&Device::Cpu)? {
            Some(ck) if resuming => {
                agent.load_tensors(&ck.tensors)?;
                agent.load_json_state(ck.state.agent.clone())?;
                for t in 0..tasks {
                    replays.push(Replay::load(
                        &dir.join(format!("replay/task-{t}")),
                        layout,
                        rcfg.clone(),
                    )?);
                }
                state = ck.state;
                truncate_metrics(&dir.join("metrics.jsonl"), state.env_step)?;
            }
            _ => {
                for _ in 0..tasks {
                    replays.push(Replay::new(layout, rcfg.clone())?);
                }
            }
        }
        let action_noise = Noise::from_state(&state.action_noise);
        let sample_noise = Noise::from_state(&state.sample_noise);
        let start_step = state.env_step;
        Ok(Self {
            dir: dir.to_path_buf(),
            cfg,
            envs,
            agent,
            replays,
            store,
            state,
            action_noise,
            sample_noise,
            started: Instant::now(),
            start_step,
            last_eval: Metrics::new(),
            show_progress: true,
        })
    }

    /// Reopens the run saved in `dir` with its own configuration (for `girl eval`). The
    /// directory must hold a checkpoint.
    pub fn resume(dir: &Path) -> Result<Self> {
        let cpath = dir.join("config.json");
        let cfg: RunConfig = serde_json::from_slice(&crate::fsio::read(&cpath)?)
            .map_err(|e| Error::corrupt(&cpath, e.to_string()))?;
        if !CheckpointStore::new(dir, 2).exists() {
            return Err(Error::corrupt(
                dir.join("checkpoints"),
                "no checkpoint yet: train first",
            ));
        }
        Self::open(dir, cfg)
    }

    /// Hides the progress bar (tests, batch jobs).
    pub fn quiet(mut self) -> Self {
        self.show_progress = false;
        self
    }

    /// The run's configuration.
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }

    /// The agent.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// Task `task`'s replay.
    pub fn replay(&self, task: usize) -> Option<&Replay> {
        self.replays.get(task)
    }

    /// The agent, mutably (to act with it outside the loop; changes are not checkpointed
    /// unless the run continues).
    pub fn agent_mut(&mut self) -> &mut Agent {
        &mut self.agent
    }

    /// The grounder's pretraining on the replays' state episodes (once, before the first
    /// update); its first and last logged losses go to `metrics.jsonl` as a `pretrain` line.
    fn pretrain_grounder(&mut self) -> Result<()> {
        if self.cfg.grounder_pretrain_steps == 0 {
            return Ok(());
        }
        let episodes: Vec<Vec<Vec<f32>>> = self
            .replays
            .iter()
            .flat_map(Replay::state_episodes)
            .collect();
        let started = Instant::now();
        if let Some(losses) = self
            .agent
            .pretrain_grounder(episodes, self.cfg.grounder_pretrain_steps)?
        {
            let mut m = Metrics::new();
            m.insert("steps".into(), self.cfg.grounder_pretrain_steps as f64);
            if let (Some(first), Some(last)) = (losses.first(), losses.last()) {
                m.insert("loss_first".into(), f64::from(*first));
                m.insert("loss_last".into(), f64::from(*last));
            }
            m.insert("pretrain_s".into(), started.elapsed().as_secs_f64());
            self.log("pretrain", m)?;
        }
        Ok(())
    }

    fn log(&self, kind: &str, mut m: Metrics) -> Result<()> {
        m.insert("env_step".into(), self.state.env_step as f64);
        m.insert("updates".into(), self.state.updates as f64);
        let wall = self.started.elapsed().as_secs_f64();
        m.insert("wall_s".into(), wall);
        m.insert(
            "steps_per_s".into(),
            (self.state.env_step - self.start_step) as f64 / wall.max(1e-9),
        );
        let line = serde_json::json!({ "kind": kind, "metrics": m });
        let path = self.dir.join("metrics.jsonl");
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        writeln!(f, "{line}").map_err(|e| Error::io(&path, e))?;
        Ok(())
    }

    fn episode_seed(&self, episode: u64) -> u64 {
        self.cfg.seed.wrapping_mul(1_000_003).wrapping_add(episode)
    }

    fn sample(&mut self) -> Result<Batch> {
        let tasks = self.replays.len();
        let mut parts = Vec::with_capacity(tasks);
        for (t, r) in self.replays.iter().enumerate() {
            let n = self.cfg.batch / tasks + usize::from(t < self.cfg.batch % tasks);
            if n > 0 {
                parts.push(r.sample_with_history(
                    n,
                    self.cfg.seq,
                    self.agent.history_rows(),
                    self.sample_noise.rng(),
                )?);
            }
        }
        Batch::concat(parts)
    }

    fn ready(&self) -> bool {
        self.replays.iter().all(|r| r.len() >= self.cfg.seq)
    }

    /// Trains until `steps` env steps (then the end of that episode), evaluating and
    /// checkpointing on schedule; returns a summary. A NaN loss stops with an error and leaves
    /// the last checkpoint as it was.
    pub fn run(&mut self) -> Result<RunSummary> {
        let bar = if self.show_progress {
            indicatif::ProgressBar::new(self.cfg.steps)
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} env steps {per_sec} eta {eta} {msg}",
            )
            .map_err(|e| TraitsError::external("progress bar", e))?,
        );
        bar.set_position(self.state.env_step);
        while self.state.env_step < self.cfg.steps {
            let ret = self.train_episode(&bar)?;
            bar.set_position(self.state.env_step);
            bar.set_message(format!("return {ret:.1}"));
            if self.state.env_step >= self.state.next_eval || self.state.env_step >= self.cfg.steps
            {
                let m = self.evaluate(self.cfg.eval_episodes)?;
                self.log("eval", m.clone())?;
                self.last_eval = m;
                while self.cfg.eval_every > 0 && self.state.next_eval <= self.state.env_step {
                    self.state.next_eval += self.cfg.eval_every;
                }
            }
            if self.state.env_step >= self.state.next_checkpoint
                || self.state.env_step >= self.cfg.steps
            {
                self.checkpoint()?;
                while self.state.next_checkpoint <= self.state.env_step {
                    self.state.next_checkpoint += self.cfg.checkpoint_every.max(1);
                }
            }
        }
        bar.finish_and_clear();
        Ok(RunSummary {
            env_steps: self.state.env_step,
            updates: self.state.updates,
            episodes: self.state.episodes,
            last_eval: self.last_eval.clone(),
        })
    }

    fn push(
        &mut self,
        task: usize,
        obs: &Observation,
        action: &[f32],
        reward: f64,
        first: bool,
        terminal: bool,
    ) -> Result<()> {
        let features = self.features_of(obs)?;
        self.replays[task].push(&record(
            task,
            obs,
            features.as_deref(),
            action,
            reward,
            first,
            terminal,
        ))
    }

    /// The grounder's cacheable features of one observation when the replay stores them:
    /// zeros once the grounder no longer reads them (a retired teacher).
    fn features_of(&self, obs: &Observation) -> Result<Option<Vec<f32>>> {
        let layout = self.agent.layout();
        if layout.feature_dim == 0 {
            return Ok(None);
        }
        let g = self.agent.grounder();
        if g.feature_dim() != Some(layout.feature_dim) {
            return Ok(Some(vec![0.0; layout.feature_dim]));
        }
        let o = crate::batch::single(obs, layout, &Device::Cpu)?;
        let flat = |t: Option<Tensor>| -> Result<Option<Tensor>> {
            Ok(match t {
                Some(t) => {
                    let dims = t.dims()[1..].to_vec();
                    Some(t.reshape(dims)?)
                }
                None => None,
            })
        };
        let batch = ObsBatch {
            pixels: flat(o.pixels)?,
            state: flat(o.state)?,
            ..ObsBatch::default()
        };
        // the replay's push checks the row's length against the layout
        Ok(Some(g.features(&batch)?.flatten_all()?.to_vec1::<f32>()?))
    }

    fn train_episode(&mut self, bar: &indicatif::ProgressBar) -> Result<f64> {
        let tasks = self.envs.len();
        let task = (self.state.episodes % tasks as u64) as usize;
        let seed = self.episode_seed(self.state.episodes);
        let (mut obs, _) = self.envs[task].reset(Some(seed))?;
        let adim = self.agent.layout().action_dim;
        self.push(task, &obs, &vec![0.0; adim], 0.0, true, false)?;
        let mut act_state = self.agent.act_state()?;
        let (mut first, mut ret) = (true, 0.0);
        loop {
            let action = if self.state.env_step < self.cfg.prefill {
                self.envs[task]
                    .action_space()
                    .sample(self.action_noise.rng())
            } else {
                self.agent.act(&mut act_state, &obs, first, task, true)?
            };
            first = false;
            let step = self.envs[task].step(&action)?;
            self.state.env_step += 1;
            ret += step.reward;
            self.push(
                task,
                &step.obs,
                &action,
                step.reward,
                false,
                step.terminated,
            )?;
            if self.state.env_step >= self.cfg.prefill
                && self.state.env_step % self.cfg.env_steps_per_update == 0
                && self.ready()
            {
                if self.agent.wants_state_norm() {
                    let replays: Vec<&Replay> = self.replays.iter().collect();
                    self.agent.set_state_norm(StateNorm::fit(&replays))?;
                }
                // pretraining belongs to the run's first update; a run resumed after it has
                // updated does not repeat it
                if self.state.updates == 0 {
                    self.pretrain_grounder()?;
                }
                let batch = self.sample()?;
                let m = self.agent.update(&batch, self.state.env_step)?;
                self.state.updates += 1;
                if self.state.updates % self.cfg.log_every.max(1) == 0 {
                    self.log("train", m)?;
                }
            }
            if self.state.env_step % 256 == 0 {
                bar.set_position(self.state.env_step);
            }
            if step.done() {
                break;
            }
            obs = step.obs;
        }
        self.state.episodes += 1;
        let mut m = Metrics::new();
        m.insert("return".into(), ret);
        m.insert("task".into(), task as f64);
        self.log("episode", m)?;
        Ok(ret)
    }

    /// Runs `episodes` evaluation episodes per task with the policy's mode, and DFM on the
    /// first episode of each task (held out: never in the replay).
    pub fn evaluate(&mut self, episodes: usize) -> Result<Metrics> {
        let saved = self.agent.noise_states();
        let m = self.evaluate_inner(episodes);
        self.agent.restore_noise(&saved);
        m
    }

    fn evaluate_inner(&mut self, episodes: usize) -> Result<Metrics> {
        let tasks = self.envs.len();
        let mut m = Metrics::new();
        let (mut sum, mut succ, mut succ_n, mut dfm_sum, mut dfm_n) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for task in 0..tasks {
            let (mut task_ret, mut task_succ, mut task_succ_n) = (0.0, 0.0, 0.0);
            for ep in 0..episodes {
                let (held, ret, success) = self.held_out_episode(task, task * episodes + ep)?;
                sum += ret;
                task_ret += ret;
                if let Some(s) = success {
                    succ += f64::from(u8::from(s));
                    succ_n += 1.0;
                    task_succ += f64::from(u8::from(s));
                    task_succ_n += 1.0;
                }
                m.insert(format!("return_task{task}_ep{ep}"), ret);
                if ep == 0 {
                    if let Some(d) = self.held_out_dfm(&held, task, self.cfg.dfm_horizon)? {
                        dfm_sum += d.dfm;
                        dfm_n += 1.0;
                    }
                }
            }
            m.insert(format!("return_task{task}"), task_ret / episodes as f64);
            if task_succ_n > 0.0 {
                m.insert(format!("success_task{task}"), task_succ / task_succ_n);
            }
        }
        m.insert("eval_return".into(), sum / (tasks * episodes) as f64);
        if succ_n > 0.0 {
            m.insert("success_rate".into(), succ / succ_n);
        }
        if dfm_n > 0.0 {
            m.insert("dfm".into(), dfm_sum / dfm_n);
        }
        Ok(m)
    }

    /// Evaluation episode `index` of `task` with the policy's mode, held out (never in the
    /// training replay): the episode as a replay of its own, its return and, when the env
    /// reports one, whether it succeeded at any step.
    fn held_out_episode(
        &mut self,
        task: usize,
        index: usize,
    ) -> Result<(Replay, f64, Option<bool>)> {
        let seed = self.episode_seed(u64::MAX / 2 + index as u64);
        let (mut obs, _) = self.envs[task].reset(Some(seed))?;
        let mut st = self.agent.act_state()?;
        let (mut first, mut ret, mut success) = (true, 0.0, None);
        let layout = *self.agent.layout();
        let mut held = Replay::new(
            layout,
            crate::replay::ReplayConfig {
                capacity: 100_000,
                chunk_steps: 4096,
                memory_budget: None,
            },
        )?;
        let f = self.features_of(&obs)?;
        held.push(&record(
            task,
            &obs,
            f.as_deref(),
            &vec![0.0; layout.action_dim],
            0.0,
            true,
            false,
        ))?;
        loop {
            let a = self.agent.act(&mut st, &obs, first, task, false)?;
            first = false;
            let s = self.envs[task].step(&a)?;
            ret += s.reward;
            if let Some(x) = s.info.success {
                success = Some(success.unwrap_or(false) || x);
            }
            let f = self.features_of(&s.obs)?;
            held.push(&record(
                task,
                &s.obs,
                f.as_deref(),
                &a,
                s.reward,
                false,
                s.terminated,
            ))?;
            if s.done() {
                break;
            }
            obs = s.obs;
        }
        Ok((held, ret, success))
    }

    /// DFM on `episodes` held-out episodes per task, at every horizon in `horizons` (each
    /// capped by the episode's length after the 5-step prefix): `DFM(L)` averaged over
    /// episodes and tasks, by L. The per-step KLs of one open-loop roll to the longest horizon
    /// give every shorter `DFM(L)` (eq:dfm is a running mean). Training state is untouched.
    pub fn dfm_curve(
        &mut self,
        horizons: &[usize],
        episodes: usize,
    ) -> Result<std::collections::BTreeMap<usize, f64>> {
        let longest = horizons.iter().copied().max().unwrap_or(0);
        if longest == 0 || episodes == 0 {
            return Err(TraitsError::invalid(
                "dfm_curve",
                "needs a horizon ≥ 1 and at least one episode",
            )
            .into());
        }
        let saved = self.agent.noise_states();
        let out = (|| {
            let mut sums: std::collections::BTreeMap<usize, (f64, f64)> = Default::default();
            for task in 0..self.envs.len() {
                for ep in 0..episodes {
                    let (held, _, _) = self.held_out_episode(task, task * episodes + ep)?;
                    let Some(d) = self.held_out_dfm(&held, task, longest)? else {
                        continue;
                    };
                    for &l in horizons {
                        let l = l.min(d.per_step.len());
                        if l == 0 {
                            continue;
                        }
                        let v = d.per_step[..l].iter().sum::<f64>() / l as f64;
                        let e = sums.entry(l).or_insert((0.0, 0.0));
                        e.0 += v;
                        e.1 += 1.0;
                    }
                }
            }
            Ok(sums.into_iter().map(|(l, (s, n))| (l, s / n)).collect())
        })();
        self.agent.restore_noise(&saved);
        out
    }

    /// The open-loop drift on one held-out episode, L = min(horizon, length − prefix).
    fn held_out_dfm(
        &mut self,
        held: &Replay,
        task: usize,
        horizon: usize,
    ) -> Result<Option<girl_rssm::Dfm>> {
        let len = held.len();
        let prefix = 5usize;
        if len < prefix + 2 {
            return Ok(None);
        }
        let horizon = horizon.min(len - prefix);
        // a fixed stream: measuring DFM must not move the training RNGs
        let mut rng = Noise::new(task as u64);
        let mut b = held.window(0, len)?;
        if let Some(n) = self.agent.state_norm() {
            n.apply(&mut b.states);
        }
        let dev = Device::Cpu;
        let layout = *self.agent.layout();
        let obs = observations(&b, &layout, &dev)?;
        let c = crate::batch::ground(self.agent.grounder(), &b, &obs, &layout, &dev)?.detach();
        let seq = sequence_batch(&b, &layout, obs, c, self.envs.len() > 1, &dev)?;
        Ok(Some(
            self.agent
                .world_model()
                .dfm(&seq, prefix, horizon, &mut rng)?,
        ))
    }

    fn checkpoint(&mut self) -> Result<()> {
        for (t, r) in self.replays.iter_mut().enumerate() {
            r.save(&self.dir.join(format!("replay/task-{t}")))?;
        }
        self.state.action_noise = self.action_noise.state();
        self.state.sample_noise = self.sample_noise.state();
        self.state.agent = self.agent.json_state();
        self.store
            .save(self.state.env_step, &self.agent.tensors()?, &self.state)?;
        Ok(())
    }

    /// The metrics file.
    pub fn metrics_path(&self) -> PathBuf {
        self.dir.join("metrics.jsonl")
    }

    /// The agent's β for a task (for reports).
    pub fn beta(&self, task: usize) -> Result<f64> {
        Ok(self.agent.trust().beta(task)?)
    }

    /// A checksum-like summary of every weight (for the resume test).
    pub fn weights(&self) -> Result<Vec<(String, Vec<f32>)>> {
        self.agent
            .tensors()?
            .into_iter()
            .map(|(k, t)| Ok((k, t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)))
            .collect()
    }
}

/// The replay row of an env observation, with the grounder's cached features when the
/// replay stores them.
fn record<'a>(
    task: usize,
    obs: &'a Observation,
    features: Option<&'a [f32]>,
    action: &'a [f32],
    reward: f64,
    first: bool,
    terminal: bool,
) -> StepRecord<'a> {
    StepRecord {
        state: obs.state.as_deref(),
        pixels: obs.pixels.as_ref().map(|p| p.data.as_slice()),
        action,
        reward: reward as f32,
        is_first: first,
        is_terminal: terminal,
        task: task as u32,
        features,
    }
}

/// Drops metric lines logged after `env_step` (they are replayed by the resumed run).
fn truncate_metrics(path: &Path, env_step: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["metrics"]["env_step"].as_f64())
                .is_some_and(|s| s <= env_step as f64)
        })
        .collect();
    let mut out = kept.join("\n");
    if !out.is_empty() {
        out.push('\n');
    }
    atomic_write(path, out.as_bytes())
}
