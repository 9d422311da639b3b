//! Learning curves against peers (docs/benchmarks.md, "Learning curves"): GIRL and the Dreamer
//! preset at the small size on DMC proprio tasks (state observations, action repeat 1), greedy
//! evaluation every 10⁴ env steps (10 episodes, the same held-out seeds each time), against
//! stable-baselines3 SAC with its default hyperparameters run through the same venv, env
//! wrappers and evaluation protocol (`scripts/sac_peer.py`, `--peers sac`), with DreamerV3's and
//! TD-MPC2's published curves (docs/results/published/) drawn as points.
//!
//! A thin wrapper over `girl::grid`: resumable (every run checkpoints; run the same command
//! again) and shardable (`--shard I/N`: grid cells and peer runs are dealt out together).
//!
//! ```sh
//! bash scripts/setup-python.sh --with-sac
//! export VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl
//! for i in 0 1; do   # one process per core, each takes the next run no other one holds
//!   cargo run --release --features gymnasium --example learning_curves -- \
//!     --seeds 3 --steps 100000 --peers sac --shard any --quiet &
//! done; wait
//! cargo run --release --features gymnasium --example learning_curves -- \
//!     --seeds 3 --steps 100000 --peers sac --report-only
//! ```
//!
//! Writes, beside the grid's own report in `--out` (default `runs/learning_curves`), the folder
//! `curves/`: `CURVES.json` (`{METHOD: {STEP: {TASK: [return per seed]}}}`, girl-eval's
//! learning-curve layout), `SCORES.json` (the last common evaluation, DMC returns ÷ 1000), per-task
//! curves with bootstrap bands and the published points (`curve-<task>.svg/.png`), the IQM
//! curve (`curve-iqm.svg/.png`), and `table.md`: each evaluation step's means with intervals,
//! the final IQM and PI with intervals, the targets of the suite, and how far each run got. The
//! curves are written from whatever the runs have logged so far, finished or not.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Parser;
use girl::grid::GridSpec;
use girl::presets::Preset;

mod common;

use common::curves::{collect, peer_dir, read_published, write_curves, CurveOptions};
use common::{GridArgs, GridDefaults, ObsFlag};

/// The suite's tasks by default: three DMC proprio tasks with published DreamerV3 and TD-MPC2
/// curves.
const TASKS: [&str; 3] = [
    "dmc/cheetah-run",
    "dmc/finger-turn_hard",
    "dmc/cartpole-swingup",
];

/// Peer learners this command can run beside the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Peer {
    /// stable-baselines3 SAC, default hyperparameters (scripts/sac_peer.py).
    Sac,
}

impl Peer {
    fn name(self) -> &'static str {
        match self {
            Self::Sac => "SAC",
        }
    }
}

/// Learning curves: GIRL and the Dreamer preset against SAC and published DreamerV3/TD-MPC2.
#[derive(Debug, clap::Parser)]
struct Args {
    #[command(flatten)]
    grid: GridArgs,
    /// Greedy evaluation every N env steps (`--eval-episodes` episodes each, default 10).
    #[arg(long, default_value_t = 10_000)]
    eval_every: u64,
    /// Peer learners to run in this command's shards too, comma-separated (`sac`).
    #[arg(long, value_enum, value_delimiter = ',')]
    peers: Vec<Peer>,
    /// Published curves (CSV `method,task,seed,step,reward`) drawn as points.
    #[arg(long, default_value = "docs/results/published/tdmpc2-repo-dmc.csv")]
    published: PathBuf,
}

fn main() -> Result<()> {
    // a stop request (every run checkpointed) ends the suite with 0, as `girl train` does
    match run() {
        Err(e) if matches!(e.downcast_ref(), Some(girl::Error::Interrupted { .. })) => {
            eprintln!("{e}");
            Ok(())
        }
        r => r,
    }
}

fn run() -> Result<()> {
    girl_nn::runtime::configure()?;
    let mut args = Args::parse();
    if args.eval_every == 0 {
        bail!("--eval-every must be at least 1");
    }
    // the periodic evaluation, before the user's own --set (which win)
    args.grid
        .set
        .insert(0, format!("eval_every={}", args.eval_every));
    let defaults = GridDefaults {
        methods: vec![Preset::Girl, Preset::Dreamer],
        tasks: TASKS.iter().map(|t| t.to_string()).collect(),
        obs: ObsFlag::State,
        steps: 100_000,
        paper_steps: 500_000,
        out: PathBuf::from("runs/learning_curves"),
        eval_episodes: 10,
    };
    let spec = args.grid.spec(&defaults)?;
    let bridged = spec
        .tasks
        .iter()
        .any(|t| !(t.starts_with("native/") || t.starts_with("debug/")));
    if bridged && !args.grid.report_only {
        GridArgs::require_bridge("learning_curves", "DeepMind Control", " -- --peers sac");
    }
    if spec.steps % args.eval_every != 0 {
        bail!(
            "--steps {} is not a multiple of --eval-every {}: the last evaluation would fall off the grid",
            spec.steps,
            args.eval_every
        );
    }
    let out = args
        .grid
        .out
        .clone()
        .unwrap_or_else(|| defaults.out.clone());
    let mut peer_failures = Vec::new();
    if args.grid.report_only {
        spec.save_or_check(&out)?;
    } else if args.grid.shared() {
        // seed by seed, the peers' runs of a seed after the grid's: a suite stopped early has
        // every method on the same seeds
        girl::trainer::stop_on_signals()?;
        for &seed in &spec.seeds {
            girl::grid::run_shared_where(&spec, &out, args.grid.quiet, |c| c.seed == seed)?;
            peer_failures.extend(run_peers(&args, &spec, &out, Some(seed))?);
        }
    } else {
        args.grid.run_shard(&defaults)?;
        if !args.peers.is_empty() {
            peer_failures = run_peers(&args, &spec, &out, None)?;
        }
    }
    let opts = CurveOptions {
        eval_every: args.eval_every,
        // SAC's runs are shown whenever they are there, run by this command or by hand
        peers: vec![Peer::Sac.name().to_string()],
        bootstrap: args.grid.bootstrap(),
    };
    let curves = collect(&opts, &spec, &out)?;
    let published = read_published(&args.published, &spec.tasks)?;
    let files = write_curves(&opts, &spec, &out, &curves, &published)?;
    for f in &files {
        eprintln!("wrote {}", f.display());
    }
    // the grid's own report (final scores and DFM) once some method finished every task of a
    // seed: what it aggregates are such seeds
    if spec.has_complete_seed(&out) {
        args.grid.report(&spec, &out)?;
    } else {
        eprintln!(
            "the grid's own report (SCORES.json, DFM.json in {}) waits for a method to finish every task of a seed",
            out.display()
        );
    }
    if !peer_failures.is_empty() {
        bail!("peer runs failed: {}", peer_failures.join("; "));
    }
    Ok(())
}

/// Runs this shard's peer runs (after the grid cells: peer run k is cell `cells + k` of the
/// deal; with `--shard any` every one no other process runs; with `only`, of that seed), each as
/// `python scripts/sac_peer.py`, which resumes from its own checkpoint, under the run
/// directory's `LOCK`. Returns the failed ones.
fn run_peers(args: &Args, spec: &GridSpec, out: &Path, only: Option<u64>) -> Result<Vec<String>> {
    let (shard, of) = args.grid.shard()?;
    let shared = args.grid.shared();
    let python = std::env::var_os("VIRTUAL_ENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(".venv"))
        .join("bin")
        .join("python");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/sac_peer.py");
    let mut k = spec.cells().len();
    let mut failed = Vec::new();
    for &peer in &args.peers {
        for task in &spec.tasks {
            for &seed in &spec.seeds {
                let mine = (shared || girl::grid::in_shard(k, (shard, of)))
                    && only.is_none_or(|s| s == seed);
                k += 1;
                let dir = peer_dir(out, peer.name(), task, seed);
                if !mine || dir.join("result.json").exists() {
                    continue;
                }
                if girl::trainer::stop_requested() {
                    return Ok(failed);
                }
                let _lock = match girl::lock::RunLock::acquire(&dir) {
                    Ok(l) => l,
                    Err(girl::Error::Locked { .. }) if shared => continue,
                    Err(e) => return Err(e.into()),
                };
                if dir.join("result.json").exists() {
                    continue; // finished by another process meanwhile
                }
                eprintln!("{}: {task} seed {seed} ({})", peer.name(), dir.display());
                let status = std::process::Command::new(&python)
                    .arg(&script)
                    .args(["--task", task, "--seed", &seed.to_string()])
                    .args(["--steps", &spec.steps.to_string()])
                    .args(["--eval-every", &args.eval_every.to_string()])
                    .args(["--eval-episodes", &spec.eval_episodes.to_string()])
                    .arg("--out")
                    .arg(&dir)
                    .status()
                    .with_context(|| format!("starting {}", python.display()))?;
                if !status.success() {
                    failed.push(format!("{} {task} seed {seed}: {status}", peer.name()));
                }
            }
        }
    }
    Ok(failed)
}
