//! The training loop: prefill, collect/update at the configured ratio, trust-region warm start
//! (inside the region), periodic evaluation and DFM on held-out episodes, JSONL metrics, a
//! progress bar, atomic checkpoints and exact resume.
//!
//! A run stops, and checkpoints are taken, only at episode boundaries: every episode starts
//! from `reset(seed_of(episode))`, so a resumed run continues exactly where the saved one was.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::DType;
use girl_rssm::Rssm;
use girl_traits::{Env, Error as TraitsError, Metrics, Noise, NoiseState, TrustRegion};
use girl_trust::PerTask;
use serde::{Deserialize, Serialize};

use crate::actor_critic::ActorCritic;
use crate::agent::{Agent, AgentParts, AgentState};
use crate::checkpoint::CheckpointStore;
use crate::episode::{run_episode, PolicyMode};
use crate::fsio::{read_json, write_json};
use crate::lock::RunLock;
use crate::replay::{Batch, Replay, StepLayout};
use crate::{Error, Result};

mod config;
mod eval;
mod rundir;

use config::make_env;
pub use config::{env_spec, RunConfig, RESUME_SAFE};
pub use eval::{EpisodeTrace, EvalReport};
use rundir::{append_metrics, rotate_metrics, store, truncate_metrics};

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
    /// Rows each task's replay had pushed at this checkpoint: the position a resume loads
    /// ([`Replay::load_at`]); empty in checkpoints written before it was recorded (their
    /// replay's manifest is read instead).
    #[serde(default)]
    replay_totals: Vec<u64>,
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
    /// `dir/LOCK` while this trainer may write the directory; `None` when read-only.
    lock: Option<RunLock>,
}

static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Asks every running [`Trainer::run`] of this process to checkpoint at its next episode end
/// and return [`Error::Interrupted`].
pub fn request_stop() {
    STOP.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// Whether a stop was requested ([`request_stop`]).
pub fn stop_requested() -> bool {
    STOP.load(std::sync::atomic::Ordering::SeqCst)
}

/// Installs handlers that turn SIGINT and SIGTERM (SIGHUP too; Ctrl-C on Windows) into
/// [`request_stop`]: the run checkpoints at the next episode end and exits cleanly, so a batch
/// scheduler's preemption or a Ctrl-C loses at most one episode. A second signal while the first
/// is pending exits at once (the last checkpoint stays valid: writes are atomic). For programs
/// (`girl`, the grid examples); a library never installs handlers on its own.
pub fn stop_on_signals() -> Result<()> {
    static INSTALLED: std::sync::OnceLock<std::result::Result<(), String>> =
        std::sync::OnceLock::new();
    INSTALLED
        .get_or_init(|| install_stop_handler().map_err(|e| e.to_string()))
        .clone()
        .map_err(|e| TraitsError::external("signal handler", std::io::Error::other(e)).into())
}

fn install_stop_handler() -> std::result::Result<(), ctrlc::Error> {
    ctrlc::set_handler(|| {
        if stop_requested() {
            eprintln!("second stop signal: exiting now (the last checkpoint is intact)");
            std::process::exit(130);
        }
        eprintln!("stop requested: checkpointing at the end of this episode");
        request_stop();
    })
}

/// How [`Trainer::open_with`] opens a run directory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Access {
    /// The one writer: lock, config, replay, metrics.
    Train,
    /// Reads the checkpoint only; writes nothing, loads no replay.
    ReadOnly,
}

/// Where task `t`'s replay lives in the run directory `dir`.
fn replay_dir(dir: &Path, t: usize) -> PathBuf {
    dir.join("replay").join(format!("task-{t}"))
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
/// backbone ([`Grounder::cache`]) gets its features cached once per stored step.
fn build_agent(cfg: &RunConfig, mut layout: StepLayout, tasks: usize) -> Result<Agent> {
    let dev = cfg.device.device()?;
    let a = &cfg.agent;
    let wm = Rssm::new(a.rssm.clone(), &dev, cfg.seed)?;
    let grounder = a.grounder.build(&dev)?;
    layout.feature_dim = grounder.cache().map_or(0, |c| c.feature_dim());
    let trust = PerTask::replicate(a.trust.build()?, tasks)?;
    let ac = ActorCritic::new_on(
        a.actor_critic.clone(),
        a.rssm.feat_dim(),
        layout.action_dim,
        cfg.seed ^ 0xa11ce,
        &dev,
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
    /// Opens `dir` as its one writer: resumes the run saved there (its `config.json` may differ
    /// from `cfg` only in [`RESUME_SAFE`]), or starts a new one and saves `cfg`. A directory another
    /// running process has open is refused with [`Error::Locked`].
    pub fn open(dir: &Path, cfg: RunConfig) -> Result<Self> {
        Self::open_with(dir, cfg, Access::Train)
    }

    /// Reopens the run saved in `dir` with its own configuration, read-only (for `girl eval`):
    /// the newest checkpoint is loaded, nothing in the directory is written (no `config.json`,
    /// no metrics, no lock) and the replay is not read. [`Trainer::run`] refuses such a trainer.
    /// The directory must hold a checkpoint.
    pub fn resume(dir: &Path) -> Result<Self> {
        let cpath = dir.join("config.json");
        let cfg: RunConfig = read_json(&cpath)?;
        if !CheckpointStore::new(dir, 2).exists() {
            return Err(Error::corrupt(
                dir.join("checkpoints"),
                "no checkpoint yet: train first",
            ));
        }
        Self::open_with(dir, cfg, Access::ReadOnly)
    }

    fn open_with(dir: &Path, cfg: RunConfig, access: Access) -> Result<Self> {
        cfg.validate()?;
        // a GIRL_CPU_KERNEL this CPU cannot honour stops the run before anything is written
        girl_nn::simd::kernel_choice()?;
        let writer = access == Access::Train;
        let lock = if writer {
            Some(RunLock::acquire(dir)?)
        } else {
            None
        };
        let cpath = dir.join("config.json");
        let resuming = cpath.exists();
        let mut cfg = cfg;
        // the settings taken from a saved file that does not name them stay unnamed in it, so
        // that every later resume takes them again
        let mut unnamed = Vec::new();
        if resuming && writer {
            let file: serde_json::Value = read_json(&cpath)?;
            let saved: RunConfig = serde_json::from_value(file.clone())
                .map_err(|e| Error::corrupt(&cpath, e.to_string()))?;
            // a setting the saved file predates keeps the old run's value
            let (adopted, taken) = cfg.adopt_unnamed(&saved, &file)?;
            if !taken.is_empty() {
                let said: Vec<String> = taken.iter().map(|(p, v)| format!("{p} = {v}")).collect();
                eprintln!(
                    "note: {} predates these settings, so the run resumes with its own: {}",
                    cpath.display(),
                    said.join(", ")
                );
            }
            cfg = adopted;
            unnamed = taken.into_iter().map(|(p, _)| p).collect();
            let changed = cfg.check_resume(&saved).map_err(|diff| {
                Error::corrupt(
                    &cpath,
                    format!(
                        "the run directory holds a different run: {} differ{} from it (a resume may change only {}); pick another --run-dir",
                        diff.join(", "),
                        if diff.len() == 1 { "s" } else { "" },
                        config::RESUME_SAFE.join(", ")
                    ),
                )
            })?;
            if !changed.is_empty() {
                eprintln!("note: resuming with new {}", changed.join(", "));
            }
        }
        if writer {
            write_json(&cpath, &config::without(&cfg, &unnamed)?)?;
        }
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
        // one ring per task (validate checked that each holds a sequence)
        let rcfg = crate::replay::ReplayConfig {
            capacity: cfg.agent.replay.capacity / tasks,
            ..cfg.agent.replay.clone()
        };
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
            replay_totals: Vec::new(),
        };
        let metrics = dir.join("metrics.jsonl");
        let dev = agent.world_model().device().clone();
        match store.latest::<LoopState>(&dev)? {
            Some(ck) if resuming => {
                agent.load_tensors(&ck.tensors)?;
                agent.load_json_state(ck.state.agent.clone())?;
                state = ck.state;
                for t in 0..tasks {
                    if writer {
                        replays.push(Replay::load_at(
                            &replay_dir(dir, t),
                            layout,
                            rcfg.clone(),
                            state.replay_totals.get(t).copied(),
                        )?);
                    } else {
                        replays.push(Replay::new(layout, rcfg.clone())?);
                    }
                }
                if writer {
                    truncate_metrics(&metrics, state.env_step)?;
                }
            }
            _ => {
                for _ in 0..tasks {
                    replays.push(Replay::new(layout, rcfg.clone())?);
                }
                if writer {
                    // a run that stopped before its first checkpoint left nothing to resume:
                    // its metrics are kept aside and its replay files removed
                    rotate_metrics(&metrics)?;
                    let rdir = dir.join("replay");
                    if rdir.exists() {
                        std::fs::remove_dir_all(&rdir).map_err(|e| Error::io(&rdir, e))?;
                    }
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
            lock,
        })
    }

    /// Whether this trainer may write its directory (not [`Trainer::resume`]'s read-only view).
    pub fn is_writer(&self) -> bool {
        self.lock.is_some()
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

    /// Env steps trained so far (as of the loaded checkpoint, for a read-only trainer).
    pub fn env_step(&self) -> u64 {
        self.state.env_step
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

    /// Appends a metrics line of `kind`, stamped with the run's counters and speed.
    fn log(&self, kind: &str, m: Metrics) -> Result<()> {
        log_line(
            &self.dir,
            &self.state,
            self.started,
            self.start_step,
            kind,
            m,
        )
    }

    fn episode_seed(&self, episode: u64) -> u64 {
        self.cfg.seed.wrapping_mul(1_000_003).wrapping_add(episode)
    }

    /// Trains until `steps` env steps (then the end of that episode), evaluating and
    /// checkpointing on schedule; returns a summary. A NaN loss stops with an error and leaves
    /// the last checkpoint as it was.
    pub fn run(&mut self) -> Result<RunSummary> {
        if !self.is_writer() {
            return Err(TraitsError::invalid(
                "trainer",
                "opened read-only (Trainer::resume, for evaluation): open it with Trainer::open to train",
            )
            .into());
        }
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
            let stop = stop_requested();
            if self.state.env_step >= self.state.next_checkpoint
                || self.state.env_step >= self.cfg.steps
                || stop
            {
                // the checkpoint records the next one's step, so that a resumed run checkpoints
                // where the uninterrupted one does
                while self.state.next_checkpoint <= self.state.env_step {
                    self.state.next_checkpoint += self.cfg.checkpoint_every.max(1);
                }
                self.checkpoint()?;
            }
            if stop && self.state.env_step < self.cfg.steps {
                bar.finish_and_clear();
                return Err(Error::Interrupted {
                    env_step: self.state.env_step,
                });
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

    fn train_episode(&mut self, bar: &indicatif::ProgressBar) -> Result<f64> {
        let task = (self.state.episodes % self.envs.len() as u64) as usize;
        let seed = self.episode_seed(self.state.episodes);
        let Trainer {
            dir,
            cfg,
            envs,
            agent,
            replays,
            state,
            action_noise,
            sample_noise,
            started,
            start_step,
            ..
        } = self;
        let log = |state: &LoopState, kind: &str, m: Metrics| {
            log_line(dir, state, *started, *start_step, kind, m)
        };
        let outcome = run_episode(
            &mut *envs[task],
            agent,
            task,
            seed,
            action_noise.rng(),
            |agent, t| {
                store(agent, &mut replays[task], task, t)?;
                if !t.first {
                    state.env_step += 1;
                    let due = state.env_step >= cfg.prefill
                        && state.env_step % cfg.env_steps_per_update == 0
                        && replays.iter().all(|r| r.len() >= cfg.seq);
                    if due {
                        // pretraining belongs to the run's first update; a run resumed after
                        // it has updated does not repeat it
                        let t0 = Instant::now();
                        let steps = cfg.grounder_pretrain_steps;
                        if let Some(losses) =
                            agent.prepare_update(replays, state.updates == 0, steps)?
                        {
                            log(state, "pretrain", pretrain_metrics(steps, &losses, t0))?;
                        }
                        // rows cached under another generation of the grounder's features
                        // (a distilling grounder that just retired its teacher; a replay
                        // loaded after it) are computed again before they are read
                        let t1 = Instant::now();
                        let rows = agent.sync_replay_features(replays)?;
                        if rows > 0 {
                            let mut m = Metrics::new();
                            m.insert("rows".into(), rows as f64);
                            m.insert("refresh_s".into(), t1.elapsed().as_secs_f64());
                            log(state, "features", m)?;
                        }
                        let batch = sample(replays, cfg, agent.history_rows(), sample_noise)?;
                        let m = agent.update(&batch, state.env_step)?;
                        state.updates += 1;
                        if state.updates % cfg.log_every.max(1) == 0 {
                            log(state, "train", m)?;
                        }
                    }
                    if state.env_step % 256 == 0 {
                        bar.set_position(state.env_step);
                    }
                }
                Ok(if state.env_step < cfg.prefill {
                    PolicyMode::Random
                } else {
                    PolicyMode::Explore
                })
            },
        )?;
        self.state.episodes += 1;
        // the finished episode's rows: one per step and the reset's
        self.agent
            .refit_state_norm(&self.replays, task, outcome.length + 1);
        let mut m = Metrics::new();
        m.insert("return".into(), outcome.ret);
        m.insert("task".into(), task as f64);
        self.log("episode", m)?;
        Ok(outcome.ret)
    }

    /// Saves the replays (new chunks and a tail named by their position), then the checkpoint
    /// that records those positions; `LATEST` moving is the commit. Only then are the files no
    /// position needs any more deleted. A crash anywhere leaves the previous checkpoint and
    /// every replay file it names.
    fn checkpoint(&mut self) -> Result<()> {
        for (t, r) in self.replays.iter_mut().enumerate() {
            r.save(&replay_dir(&self.dir, t))?;
        }
        self.state.action_noise = self.action_noise.state();
        self.state.sample_noise = self.sample_noise.state();
        self.state.agent = self.agent.json_state();
        self.state.replay_totals = self.replays.iter().map(Replay::total).collect();
        self.store
            .save(self.state.env_step, &self.agent.tensors()?, &self.state)?;
        for (t, r) in self.replays.iter().enumerate() {
            r.prune(&replay_dir(&self.dir, t))?;
        }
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

/// One batch for an update: the sequences split over the tasks' replays as evenly as the batch
/// allows (the first tasks take the remainder), each with the agent's history rows.
fn sample(replays: &[Replay], cfg: &RunConfig, history: usize, noise: &mut Noise) -> Result<Batch> {
    let tasks = replays.len();
    let mut parts = Vec::with_capacity(tasks);
    for (t, r) in replays.iter().enumerate() {
        let n = cfg.batch / tasks + usize::from(t < cfg.batch % tasks);
        if n > 0 {
            parts.push(r.sample_with_history(n, cfg.seq, history, noise.rng())?);
        }
    }
    Batch::concat(parts)
}

/// The `pretrain` line: steps, first and last logged loss, wall time.
fn pretrain_metrics(steps: usize, losses: &[f32], started: Instant) -> Metrics {
    let mut m = Metrics::new();
    m.insert("steps".into(), steps as f64);
    if let (Some(first), Some(last)) = (losses.first(), losses.last()) {
        m.insert("loss_first".into(), f64::from(*first));
        m.insert("loss_last".into(), f64::from(*last));
    }
    m.insert("pretrain_s".into(), started.elapsed().as_secs_f64());
    m
}

/// Appends a metrics line to the run directory's `metrics.jsonl`, stamped with the env step,
/// the updates, the wall time and the env steps per second since the run (or resume) started.
fn log_line(
    dir: &Path,
    state: &LoopState,
    started: Instant,
    start_step: u64,
    kind: &str,
    mut m: Metrics,
) -> Result<()> {
    m.insert("env_step".into(), state.env_step as f64);
    m.insert("updates".into(), state.updates as f64);
    let wall = started.elapsed().as_secs_f64();
    m.insert("wall_s".into(), wall);
    m.insert(
        "steps_per_s".into(),
        (state.env_step - start_step) as f64 / wall.max(1e-9),
    );
    append_metrics(&dir.join("metrics.jsonl"), kind, &m)
}
