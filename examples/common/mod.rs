//! What the grid examples (`ablations`, `dmc`, `adroit`) and `wall_clock` share: their flags,
//! parsed into a [`girl::grid::GridSpec`], and the command-line side of a grid run (printing
//! the tables, exiting with the setup commands when the bridge is missing). Each example uses
//! part of it.
#![allow(dead_code)]

pub mod curves;

use std::path::PathBuf;

use girl::grid::{failures, report, run, run_shared, GridReport, GridSpec};
use girl::presets::{Preset, Size};
use girl::traits::Error as TraitsError;
use girl::{Error, Result};
use girl_envs::EnvOptions;
use girl_eval::Bootstrap;

/// A grid's result, where a stop request (SIGINT or SIGTERM: each run checkpointed at the end of
/// its episode) is not a failure: its message goes to stderr and `None` comes back, so that the
/// example exits with 0 as `girl train` does (a scheduler's stop before its time limit ends the
/// task cleanly); the same command resumes.
pub fn unless_stopped<T>(r: Result<T>) -> Result<Option<T>> {
    match r {
        Err(e @ Error::Interrupted { .. }) => {
            eprintln!("{e}");
            Ok(None)
        }
        r => r.map(Some),
    }
}

/// Observations, as a flag.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ObsFlag {
    /// State vectors.
    State,
    /// Frames.
    Pixels,
    /// Both.
    Both,
}

impl From<ObsFlag> for girl_envs::ObsMode {
    fn from(o: ObsFlag) -> Self {
        match o {
            ObsFlag::State => Self::State,
            ObsFlag::Pixels => Self::Pixels,
            ObsFlag::Both => Self::StatePixels,
        }
    }
}

/// What an example's grid is when its flags are left out.
#[derive(Clone, Debug)]
pub struct GridDefaults {
    /// Methods.
    pub methods: Vec<Preset>,
    /// Tasks.
    pub tasks: Vec<String>,
    /// Observations.
    pub obs: ObsFlag,
    /// Env steps per run at the small size.
    pub steps: u64,
    /// Env steps per run with `--paper` (the paper's budget for the suite: 3·10⁶ for DMC and
    /// Adroit).
    pub paper_steps: u64,
    /// Output directory.
    pub out: PathBuf,
    /// Evaluation episodes per run (the final one, and each periodic one where a run has them).
    pub eval_episodes: usize,
}

/// The flags of the grid examples (`ablations`, `dmc`, `adroit`).
#[derive(Clone, Debug, clap::Parser)]
pub struct GridArgs {
    /// Methods, comma-separated (default: the example's).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub methods: Vec<Preset>,
    /// Env ids, comma-separated (default: the example's).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Seeds 0..N (default 2; 10 with --paper).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// The paper's scale: paper sizes, the paper's env steps per run (3·10⁶ for DMC and
    /// Adroit), 10 seeds, 5·10⁴ bootstrap resamples.
    #[arg(long)]
    pub paper: bool,
    /// Env steps per run (default: the example's; the paper's budget with --paper).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Random-action steps before learning (default: the size's).
    #[arg(long)]
    pub prefill: Option<u64>,
    /// Observations (default: the example's).
    #[arg(long, value_enum)]
    pub obs: Option<ObsFlag>,
    /// DINOv2 weights (Hugging Face layout, config.json beside) for the pixel-grounded methods.
    #[arg(long)]
    pub dinov2_weights: Option<PathBuf>,
    /// Evaluation episodes per run (default: the example's, 5 for most).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// DFM horizons L, comma-separated (default 10,25,50,100; 50,…,1000 with --paper).
    #[arg(long, value_delimiter = ',')]
    pub dfm_horizons: Vec<usize>,
    /// Held-out episodes per run for the DFM curve.
    #[arg(long, default_value_t = 2)]
    pub dfm_episodes: usize,
    /// Override every run's configuration: PATH=VALUE (as `girl train --set`). Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
    /// Run only shard I of N (`I/N`, cells k with k mod N = I): start one process per shard
    /// on the same --out, then `--report-only`. `any`: take any cell no other process runs
    /// (start one process per core with `--shard any`; uneven cells keep every core busy).
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// Only (re)write the report from the finished runs.
    #[arg(long)]
    pub report_only: bool,
    /// Bootstrap resamples of the report's intervals (default 10⁴; the paper's 5·10⁴ with
    /// --paper).
    #[arg(long)]
    pub bootstrap_reps: Option<usize>,
    /// The grid's directory (default: the example's).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Hide the progress bars.
    #[arg(long)]
    pub quiet: bool,
}

impl GridArgs {
    /// The flags of this process, with `about` as the `--help` text's first line.
    pub fn parse_with_about(about: &'static str) -> Self {
        use clap::{CommandFactory, FromArgMatches};
        let matches = Self::command().about(about).get_matches();
        Self::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
    }

    /// Exits with 2 and the setup commands when the example `name` (which needs the gymnasium
    /// bridge) was built without the `gymnasium` feature.
    pub fn require_bridge(name: &str, suite: &str, extra: &str) {
        if !cfg!(feature = "gymnasium") {
            eprintln!(
                "{suite} runs through the gymnasium bridge. Set it up and build with it:\n\n    \
                 bash scripts/setup-python.sh\n    \
                 VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl cargo run --release --features gymnasium --example {name}{extra}"
            );
            std::process::exit(2);
        }
    }

    /// The grid these flags describe over `d`.
    pub fn spec(&self, d: &GridDefaults) -> Result<GridSpec> {
        let paper = self.paper;
        let spec = GridSpec {
            methods: if self.methods.is_empty() {
                d.methods.clone()
            } else {
                self.methods.clone()
            },
            tasks: if self.tasks.is_empty() {
                d.tasks.clone()
            } else {
                self.tasks.clone()
            },
            seeds: (0..self.seeds.unwrap_or(if paper { 10 } else { 2 })).collect(),
            size: if paper { Size::Paper } else { Size::Small },
            steps: self
                .steps
                .unwrap_or(if paper { d.paper_steps } else { d.steps }),
            prefill: self.prefill,
            env_options: EnvOptions {
                obs: self.obs.unwrap_or(d.obs).into(),
                ..EnvOptions::default()
            },
            dinov2: self.dinov2_weights.clone(),
            eval_episodes: self.eval_episodes.unwrap_or(d.eval_episodes),
            dfm_horizons: if !self.dfm_horizons.is_empty() {
                self.dfm_horizons.clone()
            } else if paper {
                vec![50, 100, 250, 500, 750, 1000]
            } else {
                vec![10, 25, 50, 100]
            },
            dfm_episodes: self.dfm_episodes,
            overrides: self.set.clone(),
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Whether `--shard any`: every process takes the next cell that no other one runs.
    pub fn shared(&self) -> bool {
        self.shard.trim() == "any"
    }

    /// `(I, N)` from `--shard I/N` (`(0, 1)` for `--shard any`).
    pub fn shard(&self) -> Result<(usize, usize)> {
        if self.shared() {
            return Ok((0, 1));
        }
        let bad = || -> Error {
            TraitsError::invalid(
                "--shard",
                format!("`{}`: expected I/N with 0 ≤ I < N, or `any`", self.shard),
            )
            .into()
        };
        let (i, n) = self.shard.split_once('/').ok_or_else(bad)?;
        let (i, n) = (
            i.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if n == 0 || i >= n {
            return Err(bad());
        }
        Ok((i, n))
    }

    /// Runs the grid (this process's shard, unless `--report-only`) and writes the report;
    /// prints the tables to stdout and the files to stderr.
    pub fn main(&self, d: &GridDefaults) -> Result<GridReport> {
        let (spec, out) = self.run_shard(d)?;
        self.report(&spec, &out)
    }

    /// The report's bootstrap: `--bootstrap-reps`, else 10⁴ (5·10⁴ with `--paper`), seed 0.
    pub fn bootstrap(&self) -> Bootstrap {
        Bootstrap {
            reps: self
                .bootstrap_reps
                .unwrap_or(if self.paper { 50_000 } else { 10_000 }),
            seed: 0,
            ..Bootstrap::default()
        }
    }

    /// The grid and its directory; runs this process's shard unless `--report-only`.
    pub fn run_shard(&self, d: &GridDefaults) -> Result<(GridSpec, PathBuf)> {
        let spec = self.spec(d)?;
        let out = self.out.clone().unwrap_or_else(|| d.out.clone());
        if !self.report_only {
            girl::trainer::stop_on_signals()?;
            if self.shared() {
                run_shared(&spec, &out, self.quiet)?;
            } else {
                run(&spec, &out, self.shard()?, self.quiet)?;
            }
        } else {
            spec.save_or_check(&out)?;
        }
        Ok((spec, out))
    }

    /// Writes the grid's report from its finished runs; an error listing them if cells failed.
    pub fn report(&self, spec: &GridSpec, out: &std::path::Path) -> Result<GridReport> {
        let failed = failures(spec, out)?;
        let r = report(out, &self.bootstrap())?;
        println!("{}", r.markdown);
        for f in &r.files {
            eprintln!("wrote {}", f.display());
        }
        if !failed.is_empty() {
            for f in &failed {
                eprintln!(
                    "FAILED: {} on {} seed {}: {}",
                    f.method, f.task, f.seed, f.error
                );
            }
            return Err(TraitsError::invalid(
                "grid",
                format!(
                    "{} cell(s) failed (failed.json in each run directory); run the shard again to retry them",
                    failed.len()
                ),
            )
            .into());
        }
        Ok(r)
    }
}
