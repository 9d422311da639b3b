//! The `girl` command line: `girl train`, `girl eval`, `girl doctor`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use girl::episode::PolicyMode;
use girl::presets::{Preset, Size};
use girl::trainer::{RunConfig, Trainer};
use girl_envs::{EnvOptions, ObsMode};

/// GIRL: model-based RL with grounded imagination.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train an agent; resumes when the run directory already holds a run.
    Train(TrainArgs),
    /// Evaluate the latest checkpoint of a run and print the metrics as JSON.
    Eval {
        /// The run directory written by `girl train`.
        #[arg(long)]
        run_dir: PathBuf,
        /// Evaluation episodes per task.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// The actions: the actor's mode (the evaluation protocol's), its samples (as training
        /// collects) or uniform random ones, on the same held-out episode seeds.
        #[arg(long, value_enum, default_value_t = EvalPolicy::Greedy)]
        policy: EvalPolicy,
        /// Also write every episode as it was played to this file, one JSON object per line
        /// (task, episode, return, length, success, and the unnormalised `states`, `actions`
        /// and `rewards`; frames are not kept), written atomically.
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Report what is installed (Python side, GL backends) and how to fix what is missing.
    Doctor,
}

/// The actions `girl eval` plays.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum EvalPolicy {
    /// The actor's mode `tanh(μ)`.
    Greedy,
    /// Samples of the actor, as training collects.
    Sample,
    /// Uniform random actions.
    Random,
}

#[derive(clap::Args, Debug)]
struct TrainArgs {
    /// Env id (`native/reacher`, `dmc/cheetah-run`, `mt10/reach-v3`, ...) or `suite:NAME`
    /// (`suite:native`, `suite:mt10`) for a multi-task run.
    #[arg(long)]
    env: String,
    /// Agent preset.
    #[arg(long, value_enum, default_value_t = Preset::Girl)]
    preset: Preset,
    /// Model and loop sizes: `small` for CPU runs, `paper` for tab:hyperparams.
    #[arg(long, value_enum, default_value_t = Size::Small)]
    size: Size,
    /// Env steps to train for (the run stops at the end of that episode); default per size.
    #[arg(long)]
    steps: Option<u64>,
    /// The run's seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the run lives (config, metrics.jsonl, checkpoints, replay); default runs/ENV-PRESET-SEED.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Observations: state, pixels or both.
    #[arg(long, value_enum, default_value_t = Obs::State)]
    obs: Obs,
    /// Action repeat.
    #[arg(long, default_value_t = 1)]
    action_repeat: usize,
    /// DINOv2 weights (Hugging Face layout, config.json beside) for the pixel-grounded presets.
    #[arg(long)]
    dinov2_weights: Option<PathBuf>,
    /// Random-action steps before learning; default per size.
    #[arg(long)]
    prefill: Option<u64>,
    /// Env steps between evaluations; default per size.
    #[arg(long)]
    eval_every: Option<u64>,
    /// Override any field of the run configuration: `--set PATH=VALUE`, PATH dotted into the
    /// JSON of `config.json` (`agent.actor_critic.entropy=0.01`, `batch=16`), VALUE JSON or a
    /// bare string. Repeatable; an unknown PATH is an error.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    set: Vec<String>,
    /// Where the tensors live: cpu, cuda[:N] (feature `cuda`) or metal[:N] (feature `metal`).
    #[arg(long, default_value = "cpu")]
    device: girl::device::DeviceSpec,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Applies `--set PATH=VALUE` overrides to a run configuration ([`RunConfig::with_overrides`]).
fn apply_overrides(cfg: RunConfig, sets: &[String]) -> Result<RunConfig> {
    Ok(cfg.with_overrides(sets)?)
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Obs {
    State,
    Pixels,
    Both,
}

fn main() -> Result<()> {
    let cpu = girl_nn::runtime::configure()?;
    let cli = Cli::parse();
    match cli.command {
        Command::Train(a) => {
            let obs = match a.obs {
                Obs::State => ObsMode::State,
                Obs::Pixels => ObsMode::Pixels,
                Obs::Both => ObsMode::StatePixels,
            };
            let opts = EnvOptions {
                obs,
                action_repeat: a.action_repeat,
                ..EnvOptions::default()
            };
            let mut cfg = RunConfig::new(&a.env, opts, a.preset, a.size, a.seed, a.dinov2_weights)
                .context("building the run configuration")?;
            if let Some(s) = a.steps {
                cfg.steps = s;
            }
            if let Some(p) = a.prefill {
                cfg.prefill = p;
            }
            if let Some(e) = a.eval_every {
                cfg.eval_every = e;
            }
            cfg.device = a.device;
            let cfg = apply_overrides(cfg, &a.set)?;
            let dir = a.run_dir.unwrap_or_else(|| {
                PathBuf::from(format!(
                    "runs/{}-{}-{}",
                    girl::grid::task_dir(&a.env),
                    a.preset.name(),
                    a.seed
                ))
            });
            let mut t = Trainer::open(&dir, cfg)
                .with_context(|| format!("opening run directory {}", dir.display()))?;
            if a.quiet {
                t = t.quiet();
            }
            girl::trainer::stop_on_signals()?;
            match t.run() {
                Ok(summary) => println!("{}", serde_json::to_string_pretty(&summary)?),
                Err(e @ girl::Error::Interrupted { .. }) => eprintln!("{e}"),
                Err(e) => return Err(e.into()),
            }
            eprintln!("run directory: {}", dir.display());
        }
        Command::Eval {
            run_dir,
            episodes,
            policy,
            record,
        } => {
            let mut t = Trainer::resume(&run_dir)
                .with_context(|| format!("opening run directory {}", run_dir.display()))?;
            let mode = match policy {
                EvalPolicy::Greedy => PolicyMode::Greedy,
                EvalPolicy::Sample => PolicyMode::Explore,
                EvalPolicy::Random => PolicyMode::Random,
            };
            let m = match record {
                None => t.evaluate_with(episodes, mode)?,
                Some(path) => {
                    let (m, traces) = t.evaluate_traced(episodes, mode)?;
                    let mut lines = Vec::new();
                    for trace in &traces {
                        serde_json::to_writer(&mut lines, trace)?;
                        lines.push(b'\n');
                    }
                    girl::fsio::atomic_write(&path, &lines)?;
                    eprintln!("{} episodes written to {}", traces.len(), path.display());
                    m
                }
            };
            println!("{}", serde_json::to_string_pretty(&m)?);
        }
        Command::Doctor => {
            println!("{}", girl_envs::doctor());
            let have: Vec<_> = girl_nn::simd::Kernel::supported_kernels()
                .iter()
                .map(|k| k.name())
                .collect();
            println!(
                "CPU kernels: {} (this CPU has {}; force one with {}=...)",
                cpu.kernel,
                have.join(", "),
                girl_nn::simd::KERNEL_VAR
            );
        }
    }
    Ok(())
}
