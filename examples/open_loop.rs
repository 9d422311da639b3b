//! Open-loop predictions of a trained world model against a real episode: the learner's view
//! of "does the model predict what happens", for runs that learn slower than they should.
//!
//! A held-out greedy episode of the run's newest checkpoint; after an observed prefix (5 steps,
//! or `--prefix`) the prior is rolled on the episode's real actions for `--horizon` steps, once
//! conditioned on the real grounding `c_t` (eq:dfm) and once on the semantic head's `Ψ(h_t)`
//! (what imagination uses), and decoded to rewards and states beside the real ones.
//!
//! ```sh
//! cargo run --release --features gymnasium --example open_loop -- \
//!     --run runs/learning_curves/runs/GIRL/dmc_cheetah-run/seed-0 --horizon 50
//! ```
//! Writes `open_loop.json` (the plotted episode's predictions), `summary.json` (reward and state
//! errors and drift over `--episodes` held-out episodes), `reward.{svg,png}`, `drift.{svg,png}`
//! and `state-<i>.{svg,png}` for the first `--dims` state dimensions to `--out` (default
//! `RUN/open_loop`). The run is read,
//! never written: it may be training in another process.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Parser;
use girl::agent::OpenLoopPrediction;
use girl::trainer::Trainer;
use girl_eval::plot::{save_bands, BandFigure, BandPoint};
use girl_rssm::RollGrounding;

#[derive(Parser)]
#[command(about = "Open-loop predictions of a run's world model against a real episode")]
struct Args {
    /// The run directory (with a checkpoint).
    #[arg(long)]
    run: PathBuf,
    /// Observed steps before the roll: it starts from the filtering posterior at step
    /// `prefix − 1` (a prefix just before an event of the episode asks whether the model
    /// predicts it from there).
    #[arg(long, default_value_t = girl::agent::OPEN_LOOP_PREFIX)]
    prefix: usize,
    /// Steps rolled open-loop after the prefix (at most to the episode's end).
    #[arg(long, default_value_t = 50)]
    horizon: usize,
    /// State dimensions plotted (the first N).
    #[arg(long, default_value_t = 4)]
    dims: usize,
    /// The task (multi-task runs).
    #[arg(long, default_value_t = 0)]
    task: usize,
    /// Which held-out evaluation episode is plotted (the same seeds as the run's evaluations).
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Held-out episodes summarised (from `--episode` on): the errors and drift are printed
    /// and written as their mean and standard deviation over episodes.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Output directory (default `RUN/open_loop`).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn name(g: RollGrounding) -> &'static str {
    match g {
        RollGrounding::Real => "model, real c_t",
        RollGrounding::Semantic => "model, Ψ(h_t) (as imagined)",
    }
}

/// A line as a band of zero width.
fn line(values: impl IntoIterator<Item = f64>, prefix: usize) -> Vec<BandPoint> {
    values
        .into_iter()
        .enumerate()
        .map(|(i, v)| ((prefix + i) as f64, v, v, v))
        .collect()
}

fn figure(
    title: String,
    y_label: &str,
    real: Option<Vec<BandPoint>>,
    preds: Vec<(String, Vec<BandPoint>)>,
    stem: &Path,
) -> Result<Vec<PathBuf>> {
    let series = real
        .map(|r| ("real episode".to_string(), r))
        .into_iter()
        .chain(preds)
        .collect();
    let fig = BandFigure {
        title,
        x_label: "episode step".into(),
        y_label: y_label.into(),
        series,
        markers: Vec::new(),
    };
    Ok(save_bands(&fig, stem)?)
}

/// `[reward MSE, state MSE (normalised), mean drift]` of one prediction.
fn errors(p: &OpenLoopPrediction) -> [f64; 3] {
    let mse = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| f64::from(x - y).powi(2))
            .sum::<f64>()
            / a.len().max(1) as f64
    };
    let state = p
        .state_real
        .iter()
        .zip(&p.state_pred)
        .map(|(r, q)| mse(r, q))
        .sum::<f64>()
        / p.state_real.len().max(1) as f64;
    let drift = p.drift.iter().sum::<f64>() / p.drift.len().max(1) as f64;
    [mse(&p.reward_real, &p.reward_pred), state, drift]
}

fn main() -> Result<()> {
    girl_nn::runtime::configure()?;
    let a = Args::parse();
    let mut t = Trainer::resume(&a.run)
        .with_context(|| format!("opening the run {}", a.run.display()))?
        .quiet();
    // imagination conditions on Ψ(h) in every preset (for a learned constant c it regresses
    // the constant)
    let groundings = [RollGrounding::Real, RollGrounding::Semantic];
    let (preds, ret) = t.open_loop_from(a.task, a.episode, a.prefix, a.horizon, &groundings)?;
    let out = a.out.clone().unwrap_or_else(|| a.run.join("open_loop"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let env = t.config().env.clone();
    let step = t.env_step();
    #[derive(serde::Serialize)]
    struct Report<'a> {
        run: String,
        env: &'a str,
        env_step: u64,
        episode_return: f64,
        predictions: &'a [OpenLoopPrediction],
    }
    let report = Report {
        run: a.run.display().to_string(),
        env: &env,
        env_step: step,
        episode_return: ret,
        predictions: &preds,
    };
    let json = out.join("open_loop.json");
    std::fs::write(&json, serde_json::to_vec_pretty(&report)?)
        .with_context(|| format!("writing {}", json.display()))?;
    let mut files = vec![json];
    let p0 = &preds[0];
    let prefix = p0.prefix;
    let head = format!("{env} at {step} env steps");
    files.extend(figure(
        format!("{head}: reward, open loop from step {prefix}"),
        "reward",
        Some(line(p0.reward_real.iter().map(|&v| f64::from(v)), prefix)),
        preds
            .iter()
            .map(|p| {
                let v = p.reward_pred.iter().map(|&v| f64::from(v));
                (name(p.grounding).to_string(), line(v, prefix))
            })
            .collect(),
        &out.join("reward"),
    )?);
    files.extend(figure(
        format!("{head}: drift against the filtering posterior"),
        "(1/K) Σ_k KL(q || p_k) (nats)",
        None,
        preds
            .iter()
            .map(|p| (name(p.grounding).to_string(), line(p.drift.clone(), prefix)))
            .collect(),
        &out.join("drift"),
    )?);
    let dims = p0.state_real.first().map_or(0, Vec::len).min(a.dims);
    for i in 0..dims {
        files.extend(figure(
            format!("{head}: state[{i}] (normalised), open loop from step {prefix}"),
            &format!("state[{i}]"),
            Some(line(p0.state_real.iter().map(|s| f64::from(s[i])), prefix)),
            preds
                .iter()
                .map(|p| {
                    let v = p.state_pred.iter().map(|s| f64::from(s[i]));
                    (name(p.grounding).to_string(), line(v, prefix))
                })
                .collect(),
            &out.join(format!("state-{i}")),
        )?);
    }
    // the summary over `--episodes` held-out episodes (the plotted one first)
    let mut per: Vec<Vec<[f64; 3]>> = vec![Vec::new(); groundings.len()];
    for ep in 0..a.episodes.max(1) {
        let preds = if ep == 0 {
            preds.clone()
        } else {
            t.open_loop_from(a.task, a.episode + ep, a.prefix, a.horizon, &groundings)?
                .0
        };
        for (k, p) in preds.iter().enumerate() {
            per[k].push(errors(p));
        }
    }
    let mut summary = Vec::new();
    for (k, g) in groundings.iter().enumerate() {
        let stat = |i: usize| {
            let v: Vec<f64> = per[k].iter().map(|r| r[i]).collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            (m, sd)
        };
        let (r, s, d) = (stat(0), stat(1), stat(2));
        println!(
            "{}: over {} episodes, reward MSE {:.4} ± {:.4}, state MSE {:.3} ± {:.3} (normalised), drift {:.2} ± {:.2} nats",
            name(*g),
            per[k].len(),
            r.0,
            r.1,
            s.0,
            s.1,
            d.0,
            d.1
        );
        summary.push(serde_json::json!({
            "grounding": g,
            "episodes": per[k].len(),
            "reward_mse": [r.0, r.1],
            "state_mse": [s.0, s.1],
            "drift": [d.0, d.1],
        }));
    }
    let sjson = out.join("summary.json");
    std::fs::write(&sjson, serde_json::to_vec_pretty(&summary)?)
        .with_context(|| format!("writing {}", sjson.display()))?;
    files.push(sjson);
    for f in &files {
        eprintln!("wrote {}", f.display());
    }
    Ok(())
}
