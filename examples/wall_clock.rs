//! tab:wall_clock on this machine: milliseconds per training iteration (one agent update: world
//! model, imagination, actor–critic) at the paper's batch of 50 sequences × 50 steps, and what
//! each GIRL component adds to a Dreamer-style baseline. Prints a Markdown table.
//!
//! ```sh
//! cargo run --release --example wall_clock                        # native/cheetah-run, state, paper sizes
//! cargo run --release --example wall_clock -- --obs pixels        # 64×64 frames, DINOv2 rows
//! cargo run --release --example wall_clock -- --size small --iters 20
//! ```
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
//!   (`--frames-sample N` times both on N frames and scales to B·T).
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
}

/// Mean and standard deviation of one variant's update times, ms.
struct Timing {
    mean: f64,
    std: f64,
    phases: [f64; 3],
}

fn time_variant(a: &Args, preset: Preset, sets: &[&str]) -> Result<Timing> {
    // episodes as long as one update's collection, so that the run (which ends at an episode
    // end) stops right after the timed updates
    let opts = EnvOptions {
        obs: a.obs.into(),
        max_episode_steps: Some(4),
        ..EnvOptions::default()
    };
    let weights = a.dinov2_weights.clone().or_else(|| {
        Some(
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("girl-grounding/tests/fixtures/dinov2_tiny/model.safetensors"),
        )
    });
    let mut cfg = RunConfig::new(&a.env, opts, preset, a.size, 0, weights)?;
    if let Some(b) = a.batch {
        cfg.batch = b;
    }
    if let Some(t) = a.seq {
        cfg.seq = t;
    }
    cfg.env_steps_per_update = 4;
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
    let mut t = Trainer::open(&dir, cfg)?.quiet();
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
    Ok(Timing { mean, std, phases })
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
        let dev = candle_core::Device::Cpu;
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
        dinov2 = Some((per_update, cached, uncached, student_ms));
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
    if let Some((k, cached, uncached, _)) = dinov2 {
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
    if let Some((_, _, _, student_ms)) = dinov2 {
        let distill = girl.mean + student_ms;
        println!(
            "| **GIRL-Distill total** (student CNN on the batch's {} frames in place of the cached teacher) | **{distill:.0}** | **{:+.1} %** |",
            b * t,
            pct(distill - base.mean)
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
    ] {
        println!(
            "| {name} | {:.0} | {:.0} | {:.0} | {:.0} |",
            v.phases[0], v.phases[1], v.phases[2], v.mean
        );
    }
    Ok(())
}
