//! The `girl-eval` command line: rliable-grade aggregates, probability of improvement, and
//! full reports from a `SCORES.json` file (`{"METHOD": {"TASK": [run scores...]}}`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use girl_eval::drift::{dfm_curves, phase_transition_check, SeedOutcome};
use girl_eval::normalise::NormalisationTable;
use girl_eval::report::{aggregate_set, write_report, PiReport, ReportOptions};
use girl_eval::{Aggregate, Bootstrap, IntervalMethod, ScoreSet};

/// rliable-grade evaluation of RL score sets.
#[derive(Parser, Debug)]
#[command(name = "girl-eval", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print IQM, median, mean and optimality gap (γ = 1) with intervals for every method.
    Aggregate {
        #[command(flatten)]
        input: Input,
        #[command(flatten)]
        bootstrap: BootstrapArgs,
        /// Interval method: `percentile` (rliable's default) or `bca`.
        #[arg(long, default_value = "percentile")]
        method: IntervalMethod,
    },
    /// Print the probability of improvement P(X > Y) with its interval.
    Pi {
        #[command(flatten)]
        input: Input,
        /// Method X.
        #[arg(long)]
        x: String,
        /// Method Y.
        #[arg(long)]
        y: String,
        #[command(flatten)]
        bootstrap: BootstrapArgs,
        /// Interval method: `percentile` (rliable's default) or `bca`.
        #[arg(long, default_value = "percentile")]
        method: IntervalMethod,
    },
    /// Write JSON, CSV and Markdown tables and SVG/PNG plots into a directory.
    Report {
        #[command(flatten)]
        input: Input,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        bootstrap: BootstrapArgs,
        /// Interval method: `percentile` (rliable's default) or `bca`.
        #[arg(long, default_value = "percentile")]
        method: IntervalMethod,
        /// Resamples for the performance-profile bands (rliable's default: 2000).
        #[arg(long, default_value_t = 2_000)]
        profile_reps: usize,
        /// Compare this method against every other for PI and Wilcoxon (default: all pairs).
        #[arg(long)]
        reference: Option<String>,
        /// Learning curves to plot: `{"METHOD": {"STEP": {"TASK": [runs...]}}}`.
        #[arg(long)]
        curves: Option<PathBuf>,
        /// DFM values to plot: `{"METHOD": {"L": [one value per seed...]}}`.
        #[arg(long)]
        drift: Option<PathBuf>,
        /// Phase-transition data: `[{"seed": "0", "dfm": 1e-6, "solved": true}, ...]` (DFM at L = 250).
        #[arg(long)]
        phase: Option<PathBuf>,
        /// Threshold ε* of the phase check; (1−γ)²R/(2γ) ≈ 1.256e-6 for γ = 0.995, R = 0.1.
        #[arg(long, default_value_t = girl_eval::drift::phase_threshold(0.995, 0.1))]
        phase_threshold: f64,
        /// Skip the plots.
        #[arg(long)]
        no_plots: bool,
    },
}

#[derive(Args, Debug)]
struct Input {
    /// SCORES.json: `{"METHOD": {"TASK": [score of run 1, run 2, ...], ...}, ...}`.
    #[arg(long)]
    input: PathBuf,
    /// Normalise raw returns with the built-in table of random and reference scores
    /// (see docs/eval.md); without it the scores must already be normalised.
    /// (`--normalize` is accepted as an alias.)
    #[arg(long, alias = "normalize")]
    normalise: bool,
}

#[derive(Args, Debug)]
struct BootstrapArgs {
    /// Number of stratified bootstrap resamples.
    #[arg(long, default_value_t = 50_000)]
    reps: usize,
    /// Seed of the resampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Confidence level of the two-sided intervals, in (0, 1).
    #[arg(long, default_value_t = 0.95)]
    confidence: f64,
}

impl BootstrapArgs {
    fn with(&self, method: IntervalMethod) -> Bootstrap {
        Bootstrap {
            reps: self.reps,
            confidence: self.confidence,
            method,
            seed: self.seed,
        }
    }
}

fn load(input: &Input) -> Result<ScoreSet> {
    let set = ScoreSet::from_path(&input.input)
        .with_context(|| format!("reading {}", input.input.display()))?;
    if input.normalise {
        return NormalisationTable::paper()
            .normalise_set(&set)
            .context("normalising scores");
    }
    Ok(set)
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Aggregate {
            input,
            bootstrap,
            method,
        } => {
            let set = load(&input)?;
            let report = aggregate_set(&set, &Aggregate::ALL, &bootstrap.with(method))?;
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Command::Pi {
            input,
            x,
            y,
            bootstrap,
            method,
        } => {
            let set = load(&input)?;
            let pi = bootstrap
                .with(method)
                .probability_of_improvement(set.get(&x)?, set.get(&y)?)?;
            println!("{}", serde_json::to_string_pretty(&PiReport { pi })?);
        }
        Command::Report {
            input,
            out,
            bootstrap,
            method,
            profile_reps,
            reference,
            curves,
            drift,
            phase,
            phase_threshold,
            no_plots,
        } => {
            let set = load(&input)?;
            let bs = bootstrap.with(method);
            let curves = curves
                .map(|p| -> Result<_> {
                    let text = std::fs::read_to_string(&p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    Ok(girl_eval::curves::learning_curves_from_json(
                        &text,
                        Aggregate::Iqm,
                        &bs,
                    )?)
                })
                .transpose()?;
            let drift = drift
                .map(|p| -> Result<_> { Ok(dfm_curves(&ScoreSet::from_path(&p)?, &bs)?) })
                .transpose()?;
            let phase = phase
                .map(|p| -> Result<_> {
                    let text = std::fs::read_to_string(&p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    let seeds: Vec<SeedOutcome> =
                        serde_json::from_str(&text).context("parsing the phase file")?;
                    Ok(phase_transition_check(&seeds, phase_threshold)?)
                })
                .transpose()?;
            let opts = ReportOptions {
                bootstrap: bs,
                profile_reps,
                pi_reference: reference,
                curves,
                drift,
                phase,
                plots: !no_plots,
                ..ReportOptions::default()
            };
            for path in write_report(&set, &out, &opts)? {
                println!("{}", path.display());
            }
        }
    }
    Ok(())
}
