//! The paper's main job (sec:metaworld): one multi-task GIRL agent on Meta-World MT10.
//!
//! The agent sees the state (39 dims), grounds it with the MSAE, concatenates the task's one-hot
//! to c_t, keeps one (δ, β) trust region per task, and conditions actor and critic on the task
//! through FiLM. Episodes cycle over the ten tasks. At the end every seed is evaluated with the
//! official protocol (an episode succeeds when `info["success"]` is set at any step) and the
//! run directory gets a per-task success table (Markdown, CSV, JSON) and plots (SVG, PNG).
//!
//! ```text
//! bash scripts/setup-python.sh      # the pinned venv with metaworld 3.1.1 (once)
//! VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl cargo run --release --features gymnasium \
//!     --example metaworld_mt10 [-- --steps N --seeds S --paper]
//! cargo run --release --example metaworld_mt10 -- --suite native   # no Python needed
//! ```
//!
//! Defaults are sized for a CPU: the small preset, 20 000 env steps (2 000 per task), one seed —
//! roughly an hour on two cores, far from the paper's scale (small models learn little of MT10
//! in 2·10⁴ steps; the defaults show the machinery end to end). `--paper` sets the paper's
//! model sizes, 5·10⁶ steps and 10 seeds. Rerunning the same command resumes every seed where
//! it stopped.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Parser;
use girl::presets::{Preset, Size};
use girl::trainer::{RunConfig, Trainer};
use girl_envs::EnvOptions;
use girl_eval::plot::{save_aggregates, save_bands, AggregateFigure, BandFigure, BandPoint};
use girl_eval::Interval;

#[derive(Parser, Debug)]
#[command(about = "Multi-task GIRL on Meta-World MT10 (or the native manipulation suite)")]
struct Args {
    /// `mt10`: Meta-World MT10 through the gymnasium bridge (feature `gymnasium`);
    /// `native`: the native rapier3d suite (reach, push, drawer, drawer-close), no Python.
    #[arg(long, default_value = "mt10")]
    suite: String,
    /// Total env steps per seed (over all tasks); default 20 000, or 5·10⁶ with `--paper`.
    #[arg(long)]
    steps: Option<u64>,
    /// Seeds 0..N; default 1, or 10 with `--paper`.
    #[arg(long)]
    seeds: Option<u64>,
    /// The paper's scale: paper model sizes, 5·10⁶ steps, 10 seeds.
    #[arg(long)]
    paper: bool,
    /// Agent preset (the paper's main result is `girl`).
    #[arg(long, value_enum, default_value_t = Preset::Girl)]
    preset: Preset,
    /// Evaluation episodes per task at the end (the official protocol uses 50 at paper scale).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Where the runs go: DIR/seed-S per seed, tables and plots in DIR.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Observe pixels and ground them with DINOv2, as the paper's MT10 run does (sec:metaworld);
    /// needs `--dinov2-weights`. Without it the tasks are observed as states and GIRL grounds
    /// them with the MSAE (ProprioGIRL).
    #[arg(long, requires = "dinov2_weights")]
    pixels: bool,
    /// DINOv2 weights (Hugging Face layout, config.json beside) for `--pixels`.
    #[arg(long)]
    dinov2_weights: Option<PathBuf>,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
}

/// What the Python side needs, said exactly.
const SETUP: &str = "Meta-World MT10 runs through the gymnasium bridge. Set it up and build with it:\n\
    \n    bash scripts/setup-python.sh\n    \
    VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl cargo run --release --features gymnasium --example metaworld_mt10\n\
    \nor run the same multi-task machinery on the native suite (no Python):\n\
    \n    cargo run --release --example metaworld_mt10 -- --suite native";

/// One seed's final evaluation, per task.
struct SeedResult {
    seed: u64,
    success: Vec<Option<f64>>,
    returns: Vec<f64>,
}

fn main() -> Result<()> {
    girl_nn::runtime::configure()?;
    let a = Args::parse();
    let (env, tasks) = match a.suite.as_str() {
        "mt10" => {
            if !cfg!(feature = "gymnasium") {
                eprintln!("{SETUP}");
                std::process::exit(2);
            }
            ("suite:mt10", girl_envs::suite("mt10")?.tasks)
        }
        "native" => ("suite:native", girl_envs::suite("native")?.tasks),
        other => bail!("--suite {other}: expected mt10 or native"),
    };
    let size = if a.paper { Size::Paper } else { Size::Small };
    let steps = a.steps.unwrap_or(if a.paper { 5_000_000 } else { 20_000 });
    let seeds = a.seeds.unwrap_or(if a.paper { 10 } else { 1 });
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/{}-{}", a.suite, a.preset.name())));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    eprintln!(
        "{} tasks, {steps} env steps per seed, {seeds} seed(s), {} preset at {size:?} size → {}",
        tasks.len(),
        a.preset.name(),
        out.display()
    );

    let mut results = Vec::new();
    for seed in 0..seeds {
        let opts = EnvOptions {
            obs: if a.pixels {
                girl_envs::ObsMode::Pixels
            } else {
                girl_envs::ObsMode::State
            },
            ..EnvOptions::default()
        };
        let mut cfg = RunConfig::new(env, opts, a.preset, size, seed, a.dinov2_weights.clone())
            .map_err(|e| explain(e, &a.suite))?;
        cfg.steps = steps;
        cfg.eval_every = (steps / 10).max(1);
        cfg.eval_episodes = a.eval_episodes.unwrap_or(if a.paper { 50 } else { 10 });
        let dir = out.join(format!("seed-{seed}"));
        let mut t = Trainer::open(&dir, cfg)
            .with_context(|| format!("opening run directory {}", dir.display()))?;
        if a.quiet {
            t = t.quiet();
        }
        let summary = t.run().map_err(|e| explain(e, &a.suite))?;
        let m = &summary.last_eval;
        results.push(SeedResult {
            seed,
            success: (0..tasks.len())
                .map(|i| m.get(&format!("success_task{i}")).copied())
                .collect(),
            returns: (0..tasks.len())
                .map(|i| {
                    m.get(&format!("return_task{i}"))
                        .copied()
                        .unwrap_or(f64::NAN)
                })
                .collect(),
        });
        eprintln!(
            "seed {seed}: success rate {:.3}, return {:.1}",
            m.get("success_rate").copied().unwrap_or(f64::NAN),
            m.get("eval_return").copied().unwrap_or(f64::NAN)
        );
    }
    let written = write_tables(&out, &tasks, &results)?;
    let mut plots = plot_success(&out, &tasks, &results)?;
    plots.extend(plot_curve(&out, seeds)?);
    println!("{written}");
    for p in plots {
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

/// Turns a missing bridge into the setup instructions; other errors pass through.
fn explain(e: girl::Error, suite: &str) -> anyhow::Error {
    let text = e.to_string();
    if suite == "mt10" && (text.contains("gymnasium") || text.contains("Python")) {
        anyhow::anyhow!("{text}\n\n{SETUP}\n\n{}", girl_envs::doctor())
    } else {
        e.into()
    }
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn short(task: &str) -> &str {
    task.rsplit('/').next().unwrap_or(task)
}

/// `success.md`, `success.csv`, `success.json`: per task, success rate and return (mean over
/// seeds, and each seed). Returns the Markdown table.
fn write_tables(out: &Path, tasks: &[String], results: &[SeedResult]) -> Result<String> {
    let mut md = String::from("| task | success rate | return | seeds |\n|---|---|---|---|\n");
    let mut csv = String::from("task,seed,success_rate,return\n");
    let mut json = BTreeMap::new();
    for (i, task) in tasks.iter().enumerate() {
        let succ = mean(results.iter().filter_map(|r| r.success[i]));
        let ret = mean(results.iter().map(|r| r.returns[i]));
        let fmt = |x: Option<f64>, p: usize| x.map_or("–".into(), |v| format!("{v:.p$}"));
        writeln!(
            md,
            "| {} | {} | {} | {} |",
            short(task),
            fmt(succ, 2),
            fmt(ret, 1),
            results.len()
        )?;
        for r in results {
            writeln!(
                csv,
                "{task},{},{},{}",
                r.seed,
                r.success[i].map_or(String::new(), |v| v.to_string()),
                r.returns[i]
            )?;
        }
        json.insert(
            task.clone(),
            serde_json::json!({ "success_rate": succ, "return": ret,
                "per_seed": results.iter().map(|r| serde_json::json!({
                    "seed": r.seed, "success_rate": r.success[i], "return": r.returns[i] }))
                    .collect::<Vec<_>>() }),
        );
    }
    let overall = mean(
        results
            .iter()
            .flat_map(|r| r.success.iter().flatten().copied()),
    );
    if let Some(o) = overall {
        writeln!(md, "| **mean** | **{o:.2}** | | |")?;
    }
    for (name, text) in [
        ("success.md", md.clone()),
        ("success.csv", csv),
        ("success.json", serde_json::to_string_pretty(&json)?),
    ] {
        girl::fsio::atomic_write(&out.join(name), text.as_bytes())?;
    }
    Ok(md)
}

/// Per-task success rate, mean over seeds with the seeds' range.
fn plot_success(out: &Path, tasks: &[String], results: &[SeedResult]) -> Result<Vec<PathBuf>> {
    let intervals: Vec<Interval> = (0..tasks.len())
        .map(|i| {
            let v: Vec<f64> = results.iter().filter_map(|r| r.success[i]).collect();
            let point = mean(v.iter().copied()).unwrap_or(0.0);
            Interval {
                point,
                lo: v.iter().copied().fold(point, f64::min),
                hi: v.iter().copied().fold(point, f64::max),
            }
        })
        .collect();
    let fig = AggregateFigure {
        methods: tasks.iter().map(|t| short(t).to_string()).collect(),
        panels: vec![("success rate (range over seeds)".into(), intervals)],
    };
    Ok(save_aggregates(&fig, &out.join("success"))?)
}

/// Evaluation success rate (or return) against env steps, mean over seeds with their range.
fn plot_curve(out: &Path, seeds: u64) -> Result<Vec<PathBuf>> {
    let mut by_step: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    let mut key = "success_rate";
    for seed in 0..seeds {
        let path = out.join(format!("seed-{seed}/metrics.jsonl"));
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        for line in text.lines() {
            let v: serde_json::Value = serde_json::from_str(line)?;
            if v["kind"] != "eval" {
                continue;
            }
            let m = &v["metrics"];
            if m.get("success_rate").is_none() {
                key = "eval_return";
            }
            if let (Some(s), Some(x)) = (m["env_step"].as_f64(), m[key].as_f64()) {
                by_step.entry(s as u64).or_default().push(x);
            }
        }
    }
    let points: Vec<BandPoint> = by_step
        .iter()
        .map(|(s, v)| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (*s as f64, m, lo, hi)
        })
        .collect();
    if points.is_empty() {
        return Ok(Vec::new());
    }
    let fig = BandFigure {
        title: format!("evaluation {key} (mean and range over {seeds} seed(s))"),
        x_label: "env steps".into(),
        y_label: key.into(),
        series: vec![("GIRL".into(), points)],
        markers: Vec::new(),
    };
    Ok(save_bands(&fig, &out.join("curve"))?)
}
