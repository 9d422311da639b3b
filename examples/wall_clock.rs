//! tab:wall_clock on this machine: milliseconds per training iteration (one agent update: world
//! model, imagination, actor–critic) at the paper's batch of 50 sequences × 50 steps, and what
//! each GIRL component adds to a Dreamer-style baseline. Prints a Markdown table.
//!
//! ```sh
//! cargo run --release --example wall_clock                        # native/cheetah-run, state, paper sizes
//! cargo run --release --example wall_clock -- --obs pixels        # 64×64 frames, DINOv2 rows
//! cargo run --release --example wall_clock -- --size small --iters 20
//! cargo run --release --example wall_clock -- --bench [--size small] [--rounds 5]   # against PyTorch
//! ```
//!
//! `--bench` times the baseline and GIRL (state observations) against the same iteration in
//! PyTorch (`scripts/iteration_torch.py`, run by `GIRL_TORCH_PYTHON`, else
//! `.venv-torch/bin/python`, with this run's sizes), in alternating rounds, and prints the
//! median of the per-round ratios (ours / PyTorch) for the iteration and each phase.
//!
//! Components are measured by difference, one preset change at a time, on real updates (the
//! trainer's per-phase timers, after `--warmup` untimed updates):
//! - baseline: the Dreamer preset (one prior, constant c, fixed β, no intrinsic bonus);
//! - ensemble: + K = 5 priors with EIG/RPL in the loss and the α·EIG bonus in imagination;
//! - trust region: + the adaptive (δ, β) updates (GIRL-NoGround's configuration);
//! - grounding: + the grounder and the world-model parts that read a real c_t (GIRL): the MSAE
//!   for state observations; for pixels W_proj + LN on cached DINOv2 features;
//! - DINOv2 inference (pixels): the frozen ViT-B/14 (random weights: the time does not depend
//!   on them) on the env steps one update pays for (cached, the trainer's way) and on all B·T
//!   frames of a batch (uncached, the paper's accounting); the distilled student on B·T frames
//!   (`--frames-sample N` times both on N frames and scales to B·T);
//! - GIRL-Distill after retirement (pixels), measured on real updates: the teacher retires at
//!   the first update, the replay then caches the frozen student's outputs, and an update runs
//!   neither the teacher nor the student (the student runs on each update's new frames).
//!
//! With `--obs pixels` the GIRL variant needs DINOv2 weights for its grounder's projection;
//! without `--dinov2-weights` the tiny test fixture is used (its CLS width is 32, not 768:
//! W_proj's share is then smaller than at B/14, a few ms at most).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
mod common;

use common::ObsFlag;
use girl::device::DeviceSpec;
use girl::presets::{Preset, Size};
use girl::trainer::{RunConfig, Trainer};
use girl_envs::EnvOptions;
use girl_grounding::{
    Dinov2Backbone, Dinov2Config, Dinov2Grounder, Dinov2GrounderConfig, StudentCnn, StudentConfig,
};
use girl_traits::Noise;

#[derive(Parser)]
#[command(about = "Wall-clock per training iteration and per GIRL component (tab:wall_clock)")]
struct Args {
    /// Env id.
    #[arg(long, default_value = "native/cheetah-run")]
    env: String,
    /// Observations.
    #[arg(long, value_enum, default_value_t = ObsFlag::State)]
    obs: ObsFlag,
    /// Model sizes (`paper`: tab:hyperparams).
    #[arg(long, value_enum, default_value_t = Size::Paper)]
    size: Size,
    /// Sequences per batch (default: the size's, 50 at paper size).
    #[arg(long)]
    batch: Option<usize>,
    /// Steps per sequence (default: the size's, 50 at paper size).
    #[arg(long)]
    seq: Option<usize>,
    /// Timed updates per variant.
    #[arg(long, default_value_t = 3)]
    iters: usize,
    /// Untimed updates first.
    #[arg(long, default_value_t = 1)]
    warmup: usize,
    /// DINOv2 weights for the pixel GIRL variant (default: the tiny test fixture).
    #[arg(long)]
    dinov2_weights: Option<PathBuf>,
    /// Frames of the uncached DINOv2 and student timings (scaled to B·T: both are linear in
    /// the frame count); default all B·T.
    #[arg(long)]
    frames_sample: Option<usize>,
    /// Against PyTorch: alternating rounds of ours and `scripts/iteration_torch.py`.
    #[arg(long)]
    bench: bool,
    /// Rounds of `--bench`.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Where the iteration runs: `cpu`, `cuda[:N]` (build with `--features cuda`), `metal[:N]`;
    /// `--bench` runs the PyTorch reference on the same device.
    #[arg(long, default_value = "cpu", value_parser = parse_device)]
    device: DeviceSpec,
}

/// A file of the repository: under the current folder if it is there (a binary carried to
/// another machine runs from that machine's checkout), else where this one was built.
fn repo_file(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.exists() {
        here
    } else {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
    }
}

fn parse_device(s: &str) -> std::result::Result<DeviceSpec, String> {
    s.parse().map_err(|e: girl::Error| e.to_string())
}

/// Mean and standard deviation of one variant's update times, ms.
struct Timing {
    mean: f64,
    std: f64,
    phases: [f64; 3],
}

fn time_variant(a: &Args, preset: Preset, sets: &[&str]) -> Result<Timing> {
    Ok(run_variant(a, preset, sets)?.0)
}

/// [`time_variant`], with the run's configuration.
fn run_variant(a: &Args, preset: Preset, sets: &[&str]) -> Result<(Timing, RunConfig)> {
    // episodes as long as one update's collection, so that the run (which ends at an episode
    // end) stops right after the timed updates
    let opts = EnvOptions {
        obs: a.obs.into(),
        max_episode_steps: Some(4),
        ..EnvOptions::default()
    };
    let weights = a.dinov2_weights.clone().or_else(|| {
        Some(repo_file(
            "girl-grounding/tests/fixtures/dinov2_tiny/model.safetensors",
        ))
    });
    let mut cfg = RunConfig::new(&a.env, opts, preset, a.size, 0, weights)?;
    if let Some(b) = a.batch {
        cfg.batch = b;
    }
    if let Some(t) = a.seq {
        cfg.seq = t;
    }
    cfg.env_steps_per_update = 4;
    cfg.device = a.device;
    let updates = (a.warmup + a.iters) as u64;
    cfg.prefill = 300.max(cfg.seq as u64 + 1);
    cfg.steps = cfg.prefill + updates * cfg.env_steps_per_update;
    cfg.eval_every = 0;
    cfg.eval_episodes = 1;
    cfg.log_every = 1;
    cfg.checkpoint_every = u64::MAX / 2;
    cfg.grounder_pretrain_steps = 0;
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let cfg = cfg.with_overrides(&sets)?;
    let dir = std::env::temp_dir().join(format!(
        "girl-wall-clock-{}-{}",
        preset.name(),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let mut t = Trainer::open(&dir, cfg.clone())?.quiet();
    t.run()?;
    let text = std::fs::read_to_string(t.metrics_path())?;
    let _ = std::fs::remove_dir_all(&dir);
    let mut rows = Vec::new();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line)?;
        if v["kind"] == "train" {
            let m = &v["metrics"];
            let f = |k: &str| m[k].as_f64().unwrap_or(0.0);
            rows.push([
                f("time_wm_ms"),
                f("time_imagine_ms"),
                f("time_actor_critic_ms"),
            ]);
        }
    }
    let rows: Vec<[f64; 3]> = rows.into_iter().skip(a.warmup).collect();
    anyhow::ensure!(!rows.is_empty(), "no timed updates for {}", preset.name());
    let n = rows.len() as f64;
    let totals: Vec<f64> = rows.iter().map(|r| r.iter().sum()).collect();
    let mean = totals.iter().sum::<f64>() / n;
    let std = (totals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    let mut phases = [0.0; 3];
    for r in &rows {
        for (p, x) in phases.iter_mut().zip(r) {
            *p += x / n;
        }
    }
    Ok((Timing { mean, std, phases }, cfg))
}

/// The PyTorch interpreter of `--bench`.
fn torch_python() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("GIRL_TORCH_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    let p = repo_file(".venv-torch/bin/python");
    anyhow::ensure!(
        p.exists(),
        "--bench needs PyTorch: set GIRL_TORCH_PYTHON or create .venv-torch (python3 -m venv \
         .venv-torch && .venv-torch/bin/pip install torch)"
    );
    Ok(p)
}

/// The same iteration in PyTorch, with `cfg`'s sizes: per-phase mean ms (world model,
/// imagination, actor–critic) and the total.
fn torch_variant(a: &Args, python: &PathBuf, cfg: &RunConfig) -> Result<Timing> {
    let g = &cfg.agent;
    let r = &g.rssm;
    let ac = &g.actor_critic;
    let state_dim = r
        .obs
        .state_dim
        .context("--bench times state observations")?;
    let mut args: Vec<String> = vec![
        format!("--batch={}", cfg.batch),
        format!("--seq={}", cfg.seq),
        format!("--state-dim={state_dim}"),
        format!("--action-dim={}", r.action_dim),
        format!("--deter={}", r.deter),
        format!("--stoch={}", r.stoch),
        format!("--hidden={}", r.hidden),
        format!("--embed={}", r.embed),
        format!("--grounding={}", r.d_g),
        format!("--ensemble={}", r.ensemble),
        format!("--proj-hidden={}", r.projector_hidden),
        format!("--min-std={}", r.min_std),
        format!("--free-nats={}", r.loss.free_nats),
        format!("--kl-balance={}", r.loss.kl_balance),
        format!("--ac-hidden={}", ac.hidden),
        format!("--horizon={}", g.update.horizon),
        format!("--intrinsic={}", g.update.intrinsic),
        format!("--wm-lr={}", g.update.wm_lr),
        format!("--actor-lr={}", ac.actor_lr),
        format!("--critic-lr={}", ac.critic_lr),
        format!("--entropy={}", ac.entropy),
        format!("--iters={}", a.iters),
        format!("--warmup={}", a.warmup),
        format!("--device={}", a.device),
        format!(
            "--threads={}",
            std::thread::available_parallelism().map_or(1, |n| n.get())
        ),
    ];
    match &g.grounder {
        girl_grounding::GrounderConfig::Msae(m) => args.extend([
            "--grounder=msae".to_string(),
            format!("--msae-window={}", m.window),
            format!("--msae-d={}", m.d_model),
            format!("--msae-heads={}", m.heads),
            format!("--msae-layers={}", m.layers),
            format!("--msae-ff={}", m.ff),
            format!("--msae-mask={}", m.mask_rate),
        ]),
        _ => args.push("--grounder=constant".into()),
    }
    let script = repo_file("scripts/iteration_torch.py");
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(&args)
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(
        out.stdout
            .split(|b| *b == b'\n')
            .rfind(|l| !l.is_empty())
            .unwrap_or_default(),
    )?;
    let mean = |k: &str| -> f64 {
        let xs: Vec<f64> = v["ms"][k]
            .as_array()
            .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
            .unwrap_or_default();
        xs.iter().sum::<f64>() / xs.len().max(1) as f64
    };
    Ok(Timing {
        mean: mean("total"),
        std: 0.0,
        phases: [mean("wm"), mean("imagine"), mean("actor_critic")],
    })
}

/// The median of `xs`.
fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// `--bench`: rounds of ours and PyTorch's iteration for the baseline and GIRL; prints each
/// round and the median per-round ratios.
fn bench(a: &Args) -> Result<()> {
    anyhow::ensure!(a.obs == ObsFlag::State, "--bench times state observations");
    let python = torch_python()?;
    let no_warm = "agent.trust.warm_start=null";
    let variants: [(&str, Preset, &[&str]); 2] = [
        ("baseline", Preset::Dreamer, &[]),
        ("GIRL", Preset::Girl, &[no_warm]),
    ];
    // ratios[variant][phase: wm, imagine, actor-critic, total] per round
    let mut ratios = vec![vec![Vec::new(); 4]; variants.len()];
    let mut ours_all = vec![Vec::new(); variants.len()];
    let mut torch_all = vec![Vec::new(); variants.len()];
    for round in 0..a.rounds {
        for (i, (name, preset, sets)) in variants.iter().enumerate() {
            let (ours, cfg) = run_variant(a, *preset, sets)?;
            let torch = torch_variant(a, &python, &cfg)?;
            let (o, t) = (
                [ours.phases[0], ours.phases[1], ours.phases[2], ours.mean],
                [
                    torch.phases[0],
                    torch.phases[1],
                    torch.phases[2],
                    torch.mean,
                ],
            );
            eprintln!(
                "round {round} {name}: ours {:.0} ms, PyTorch {:.0} ms ({:.2})",
                o[3],
                t[3],
                o[3] / t[3]
            );
            for p in 0..4 {
                ratios[i][p].push(o[p] / t[p]);
            }
            ours_all[i].push(o);
            torch_all[i].push(t);
        }
    }
    println!(
        "| variant ({}, {:?}) | ours ms | PyTorch ms | ours / PyTorch (median of {} rounds) | world model | imagination | actor–critic |",
        a.env, a.size, a.rounds
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for (i, (name, _, _)) in variants.iter().enumerate() {
        let med = |xs: &Vec<[f64; 4]>, p: usize| median(xs.iter().map(|x| x[p]).collect());
        println!(
            "| {name} | {:.0} | {:.0} | **{:.2}** | {:.2} | {:.2} | {:.2} |",
            med(&ours_all[i], 3),
            med(&torch_all[i], 3),
            median(ratios[i][3].clone()),
            median(ratios[i][0].clone()),
            median(ratios[i][1].clone()),
            median(ratios[i][2].clone()),
        );
    }
    let overhead = |xs: &Vec<Vec<[f64; 4]>>| {
        median(
            xs[1]
                .iter()
                .zip(&xs[0])
                .map(|(g, b)| g[3] / b[3] - 1.0)
                .collect(),
        ) * 100.0
    };
    println!();
    println!(
        "GIRL over the baseline: ours {:+.1} %, PyTorch {:+.1} % (median over rounds)",
        overhead(&ours_all),
        overhead(&torch_all)
    );
    Ok(())
}

/// Mean ms of `f` over `reps` calls after one untimed call.
fn time_ms(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let t = Instant::now();
    for _ in 0..reps {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() * 1e3 / reps as f64)
}

fn main() -> Result<()> {
    girl_nn::runtime::configure()?;
    let a = Args::parse();
    if a.bench {
        return bench(&a);
    }
    let probe = RunConfig::new(
        &a.env,
        EnvOptions {
            obs: a.obs.into(),
            ..EnvOptions::default()
        },
        Preset::NoGround,
        a.size,
        0,
        None,
    )?;
    let (b, t) = (a.batch.unwrap_or(probe.batch), a.seq.unwrap_or(probe.seq));
    eprintln!(
        "timing 4 variants at {b} × {t}, {} updates each ...",
        a.iters
    );
    let no_warm = "agent.trust.warm_start=null";
    let base = time_variant(&a, Preset::Dreamer, &[])?;
    let ens = time_variant(
        &a,
        Preset::Dreamer,
        &["agent.rssm.ensemble=5", "agent.update.intrinsic=0.01"],
    )?;
    let trust = time_variant(&a, Preset::NoGround, &[no_warm])?;
    let girl = time_variant(&a, Preset::Girl, &[no_warm])?;

    let pixels = a.obs != ObsFlag::State;
    let mut dinov2 = None;
    if pixels {
        let dev = a.device.device()?;
        let mut noise = Noise::new(0);
        let backbone = Arc::new(Dinov2Backbone::random(
            Dinov2Config::base(),
            &mut noise,
            &dev,
        )?);
        let g = Dinov2Grounder::new(
            backbone,
            128,
            Dinov2GrounderConfig::paper().preprocess,
            50,
            &mut noise,
        )?;
        let frames = |n: usize| {
            candle_core::Tensor::rand(0f32, 1f32, (n, 3, 64, 64), &dev).context("frames")
        };
        let per_update = probe.env_steps_per_update as usize;
        let few = frames(per_update)?;
        let cached = time_ms(3, || {
            g.features(&few)?;
            Ok(())
        })?;
        let sample = a.frames_sample.unwrap_or(b * t).clamp(1, b * t);
        let scale = (b * t) as f64 / sample as f64;
        let all = frames(sample)?;
        let uncached = scale
            * time_ms(1, || {
                g.features(&all)?;
                Ok(())
            })?;
        let student = StudentCnn::new(&StudentConfig::paper(), &dev)?;
        let student_ms = scale
            * time_ms(1, || {
                student.forward(&all)?;
                Ok(())
            })?;
        let student_cached = time_ms(3, || {
            student.forward(&few)?;
            Ok(())
        })?;
        // GIRL-Distill after retirement, measured: the teacher retires at the first update
        // (a loss below τ = 10³⁰ once), the replay's rows are recomputed as the student's
        // outputs before the next, and the timed updates read them from the replay
        let distilled = time_variant(
            &a,
            Preset::Distill,
            &[
                no_warm,
                "agent.grounder.distill.start_step=0",
                "agent.grounder.distill.tau=1e30",
                "agent.grounder.distill.patience=1",
            ],
        )?;
        dinov2 = Some((
            per_update,
            cached,
            uncached,
            student_ms,
            student_cached,
            distilled,
        ));
    }

    let pct = |ms: f64| 100.0 * ms / base.mean;
    println!(
        "| component ({}, {:?}, {b} × {t}, {} timed updates) | ms per iteration | % of baseline |",
        a.env, a.obs, a.iters
    );
    println!("|---|---:|---:|");
    println!(
        "| Dreamer-style baseline (full iteration) | {:.0} ± {:.0} | 100 % |",
        base.mean, base.std
    );
    let row = |name: &str, ms: f64| println!("| {name} | {ms:+.0} | {:+.1} % |", pct(ms));
    row(
        "GIRL: ensemble (K = 5 priors, EIG/RPL, EIG bonus)",
        ens.mean - base.mean,
    );
    row("GIRL: trust-region (δ, β) updates", trust.mean - ens.mean);
    row(
        if pixels {
            "GIRL: grounding (W_proj + LN on cached DINOv2 features, c_t-dependent losses)"
        } else {
            "GIRL: grounding (MSAE forward, masked loss, c_t-dependent losses)"
        },
        girl.mean - trust.mean,
    );
    let mut girl_total = girl.mean;
    if let Some((k, cached, uncached, ..)) = &dinov2 {
        let (k, cached, uncached) = (*k, *cached, *uncached);
        row(
            &format!("GIRL: DINOv2-B/14 inference, cached ({k} new frames per update)"),
            cached,
        );
        println!(
            "| (DINOv2-B/14 on all {} frames of the batch, uncached) | {uncached:.0} | {:+.1} % |",
            b * t,
            pct(uncached)
        );
        girl_total += cached;
    }
    println!(
        "| **GIRL total** | **{girl_total:.0} ± {:.0}** | **{:+.1} %** |",
        girl.std,
        pct(girl_total - base.mean)
    );
    if let Some((k, _, _, student_ms, student_cached, distilled)) = &dinov2 {
        let uncached = girl.mean + student_ms;
        println!(
            "| (GIRL-Distill with the student on all {} frames of the batch, uncached) | {uncached:.0} | {:+.1} % |",
            b * t,
            pct(uncached - base.mean)
        );
        let total = distilled.mean + student_cached;
        println!(
            "| **GIRL-Distill total after retirement** (measured: the student's outputs cached; the student on {k} new frames per update) | **{total:.0} ± {:.0}** | **{:+.1} %** |",
            distilled.std,
            pct(total - base.mean)
        );
    }
    println!();
    println!("| variant | world model | imagination | actor–critic | total |");
    println!("|---|---:|---:|---:|---:|");
    for (name, v) in [
        ("baseline", &base),
        ("+ ensemble", &ens),
        ("+ trust region", &trust),
        ("GIRL", &girl),
    ]
    .into_iter()
    .chain(dinov2.as_ref().map(|d| ("GIRL-Distill (retired)", &d.5)))
    {
        println!(
            "| {name} | {:.0} | {:.0} | {:.0} | {:.0} |",
            v.phases[0], v.phases[1], v.phases[2], v.mean
        );
    }
    Ok(())
}
