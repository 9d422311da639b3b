//! The trust region as it behaves in real runs: β, δ, Δ, EIG and RPL from the `metrics.jsonl`
//! of training runs, plotted per signal (SVG and PNG, girl-eval's plotting) and summarised after
//! the warm start: the share of logged updates with β or δ at a clip, and how often δ rose and
//! fell between logged updates.
//!
//! ```sh
//! cargo run --release --example trust_traces -- --out docs/results/trust \
//!     reach-literal=runs/trust/native-reach-literal-seed0 reach=runs/trust/native-reach-controller-seed0
//! ```
//! Each argument is `LABEL=RUN_DIR` (or a run directory, labelled by its name). Writes
//! `traces.csv`, `summary.json`, `summary.md` and `trust-{beta,delta,drift,eig,rpl}.{svg,png}`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Parser;
use girl_eval::plot::{save_bands, BandFigure};
use serde::Serialize;

#[derive(Parser)]
#[command(about = "Plot and summarise β, δ, Δ, EIG and RPL from training runs")]
struct Args {
    /// Output directory.
    #[arg(long, default_value = "runs/trust-traces")]
    out: PathBuf,
    /// `LABEL=RUN_DIR` or `RUN_DIR`, one per run.
    #[arg(required = true)]
    runs: Vec<String>,
}

const SIGNALS: [(&str, &str); 5] = [
    ("beta", "β"),
    ("delta", "δ"),
    ("drift", "E[Δ] (nats)"),
    ("eig", "EIG (nats)"),
    ("rpl", "RPL (nats)"),
];

/// One logged update.
struct Row {
    step: f64,
    values: [Option<f64>; 5],
}

/// What a run's trust region did after its warm start.
#[derive(Serialize)]
struct Summary {
    label: String,
    env: String,
    rule: String,
    /// Env step from which the summary counts (first update + the warm start's env steps).
    warm_until: f64,
    /// Logged updates after the warm start.
    logged: usize,
    beta_at_min: f64,
    beta_at_max: f64,
    beta_first: f64,
    beta_last: f64,
    beta_range: (f64, f64),
    delta_at_clip: f64,
    delta_rises: usize,
    delta_falls: usize,
    delta_range: (f64, f64),
    mean_drift: f64,
    mean_eig: f64,
    mean_rpl: f64,
}

fn read_run(dir: &Path) -> anyhow::Result<(serde_json::Value, Vec<Row>)> {
    let cfg: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("config.json"))
            .with_context(|| format!("{}: no config.json", dir.display()))?,
    )?;
    let text = std::fs::read_to_string(dir.join("metrics.jsonl"))
        .with_context(|| format!("{}: no metrics.jsonl", dir.display()))?;
    let mut rows = Vec::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue; // a line cut by an interrupted run
        };
        if v["kind"] != "train" {
            continue;
        }
        let m = &v["metrics"];
        let Some(step) = m["env_step"].as_f64() else {
            continue;
        };
        rows.push(Row {
            step,
            values: SIGNALS.map(|(k, _)| m[k].as_f64()),
        });
    }
    if rows.is_empty() {
        bail!("{}: no training updates logged", dir.display());
    }
    Ok((cfg, rows))
}

fn summarise(label: &str, cfg: &serde_json::Value, rows: &[Row]) -> Summary {
    let trust = &cfg["agent"]["trust"];
    let rule = match trust["kind"].as_str() {
        Some("fixed") => "fixed".to_string(),
        _ => trust["rule"]["kind"]
            .as_str()
            .unwrap_or("literal")
            .to_string(),
    };
    let warm = trust["warm_start"]["env_steps"].as_f64().unwrap_or(0.0);
    let warm_until = rows[0].step + warm;
    let after: Vec<&Row> = rows.iter().filter(|r| r.step > warm_until).collect();
    let col = |i: usize| -> Vec<f64> { after.iter().filter_map(|r| r.values[i]).collect() };
    let (beta, delta) = (col(0), col(1));
    let f = |k: &str, d: f64| trust[k].as_f64().unwrap_or(d);
    let (bmin, bmax, dmin, dmax) = (
        f("beta_min", 0.01),
        f("beta_max", 10.0),
        f("delta_min", 0.01),
        f("delta_max", 2.0),
    );
    let share = |v: &[f64], p: &dyn Fn(f64) -> bool| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().filter(|&&x| p(x)).count() as f64 / v.len() as f64
        }
    };
    let near = |x: f64, c: f64| (x - c).abs() <= 1e-9 * c.abs().max(1.0);
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let range = |v: &[f64]| {
        v.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            })
    };
    Summary {
        label: label.to_string(),
        env: cfg["env"].as_str().unwrap_or("?").to_string(),
        rule,
        warm_until,
        logged: after.len(),
        beta_at_min: share(&beta, &|x| near(x, bmin)),
        beta_at_max: share(&beta, &|x| near(x, bmax)),
        beta_first: beta.first().copied().unwrap_or(f64::NAN),
        beta_last: beta.last().copied().unwrap_or(f64::NAN),
        beta_range: range(&beta),
        delta_at_clip: share(&delta, &|x| near(x, dmin) || near(x, dmax)),
        delta_rises: delta.windows(2).filter(|w| w[1] > w[0]).count(),
        delta_falls: delta.windows(2).filter(|w| w[1] < w[0]).count(),
        delta_range: range(&delta),
        mean_drift: mean(&col(2)),
        mean_eig: mean(&col(3)),
        mean_rpl: mean(&col(4)),
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    std::fs::create_dir_all(&args.out)?;
    let mut runs = Vec::new();
    for a in &args.runs {
        let (label, dir) = match a.split_once('=') {
            Some((l, d)) => (l.to_string(), PathBuf::from(d)),
            None => {
                let d = PathBuf::from(a);
                let l = d
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| a.clone());
                (l, d)
            }
        };
        let (cfg, rows) = read_run(&dir)?;
        runs.push((label, cfg, rows));
    }
    let mut csv = String::from("run,env_step,beta,delta,drift,eig,rpl\n");
    for (label, _, rows) in &runs {
        for r in rows {
            let v: Vec<String> = r
                .values
                .iter()
                .map(|x| x.map(|x| x.to_string()).unwrap_or_default())
                .collect();
            csv.push_str(&format!("{label},{},{}\n", r.step, v.join(",")));
        }
    }
    std::fs::write(args.out.join("traces.csv"), csv)?;
    for (i, (key, name)) in SIGNALS.iter().enumerate() {
        let series = runs
            .iter()
            .map(|(label, _, rows)| {
                let pts = rows
                    .iter()
                    .filter_map(|r| r.values[i].map(|v| (r.step, v, v, v)))
                    .collect();
                (label.clone(), pts)
            })
            .collect();
        let fig = BandFigure {
            title: format!("{name} over training"),
            x_label: "env steps".into(),
            y_label: name.to_string(),
            series,
            markers: Vec::new(),
        };
        save_bands(&fig, &args.out.join(format!("trust-{key}")))?;
    }
    let summaries: Vec<Summary> = runs.iter().map(|(l, c, r)| summarise(l, c, r)).collect();
    std::fs::write(
        args.out.join("summary.json"),
        serde_json::to_string_pretty(&summaries)?,
    )?;
    let mut md = String::from(
        "| run | env | rule | logged | β at β_min | β at β_max | β first → last (range) | δ at a clip | δ rises / falls | δ range | E[Δ] | EIG | RPL |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for s in &summaries {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {:.0} % | {:.0} % | {:.2} → {:.2} ({:.2}–{:.2}) | {:.0} % | {} / {} | {:.3}–{:.3} | {:.2} | {:.3} | {:.2} |\n",
            s.label,
            s.env,
            s.rule,
            s.logged,
            100.0 * s.beta_at_min,
            100.0 * s.beta_at_max,
            s.beta_first,
            s.beta_last,
            s.beta_range.0,
            s.beta_range.1,
            100.0 * s.delta_at_clip,
            s.delta_rises,
            s.delta_falls,
            s.delta_range.0,
            s.delta_range.1,
            s.mean_drift,
            s.mean_eig,
            s.mean_rpl,
        ));
    }
    std::fs::write(args.out.join("summary.md"), &md)?;
    println!("{md}");
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
