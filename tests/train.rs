//! End-to-end: the small agent learns a native task, and a resumed run equals an uninterrupted one.

use std::path::PathBuf;

use girl::presets::{Preset, Size};
use girl::trainer::{RunConfig, Trainer};
use girl_envs::{EnvOptions, ObsMode};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("girl-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A tiny configuration: the small preset with a short loop.
fn tiny(env: &str, preset: Preset, steps: u64) -> RunConfig {
    let mut cfg = RunConfig::new(env, EnvOptions::default(), preset, Size::Small, 3, None).unwrap();
    cfg.steps = steps;
    cfg.prefill = 300;
    cfg.batch = 8;
    cfg.seq = 16;
    cfg.eval_every = 0;
    cfg.eval_episodes = 2;
    cfg.checkpoint_every = 1_000_000;
    cfg.dfm_horizon = 20;
    cfg.grounder_pretrain_steps = 20;
    cfg
}

#[test]
fn resume_continues_exactly() {
    let (a, b) = (tmp("resume-a"), tmp("resume-b"));
    // 2N uninterrupted
    let mut t = Trainer::open(&b, tiny("native/reacher", Preset::Girl, 500))
        .unwrap()
        .quiet();
    t.run().unwrap();
    let want = t.weights().unwrap();
    // N, stop, resume, N more
    let mut t = Trainer::open(&a, tiny("native/reacher", Preset::Girl, 250))
        .unwrap()
        .quiet();
    t.run().unwrap();
    drop(t);
    let mut t = Trainer::open(&a, tiny("native/reacher", Preset::Girl, 500))
        .unwrap()
        .quiet();
    t.run().unwrap();
    let got = t.weights().unwrap();
    assert_eq!(want.len(), got.len());
    for ((kw, w), (kg, g)) in want.iter().zip(&got) {
        assert_eq!(kw, kg);
        assert!(
            w.iter().zip(g).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{kw} differs after resume"
        );
    }
    // a different run in the same directory is refused
    assert!(Trainer::open(&a, tiny("native/reach", Preset::Girl, 500)).is_err());
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn msae_pretrains_on_the_prefill_before_the_first_update() {
    let dir = tmp("pretrain");
    let mut cfg = tiny("native/reacher", Preset::Girl, 320);
    cfg.grounder_pretrain_steps = 200;
    let mut t = Trainer::open(&dir, cfg).unwrap().quiet();
    t.run().unwrap();
    let log = std::fs::read_to_string(t.metrics_path()).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let pos = |kind: &str| lines.iter().position(|l| l["kind"] == kind);
    let pre = pos("pretrain").expect("a pretrain line in metrics.jsonl");
    // exactly once, before the first train line
    assert_eq!(lines.iter().filter(|l| l["kind"] == "pretrain").count(), 1);
    if let Some(train) = pos("train") {
        assert!(pre < train);
    }
    let m = &lines[pre]["metrics"];
    assert_eq!(m["steps"], 200.0);
    assert_eq!(
        m["env_step"], 300.0,
        "pretraining runs at the end of the prefill"
    );
    let (first, last) = (
        m["loss_first"].as_f64().unwrap(),
        m["loss_last"].as_f64().unwrap(),
    );
    assert!(
        last < 0.8 * first,
        "MSAE pretraining loss {first} -> {last}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn frozen_backbone_features_are_cached_once_per_step() {
    let fixture = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("crates/girl-grounding/tests/fixtures/dinov2_tiny/model.safetensors");
    let opts = EnvOptions {
        obs: ObsMode::Pixels,
        ..EnvOptions::default()
    };
    let mut cfg = RunConfig::new(
        "native/reacher",
        opts,
        Preset::Girl,
        Size::Small,
        3,
        Some(fixture),
    )
    .unwrap();
    cfg.steps = 330;
    cfg.prefill = 300;
    cfg.batch = 4;
    cfg.seq = 8;
    cfg.eval_every = 0;
    cfg.eval_episodes = 1;
    cfg.checkpoint_every = 1_000_000;
    cfg.dfm_horizon = 10;
    let dir = tmp("features");
    let mut t = Trainer::open(&dir, cfg).unwrap().quiet();
    let layout = *t.agent().layout();
    assert_eq!(layout.feature_dim, 32, "the tiny backbone's CLS width");
    let summary = t.run().unwrap();
    assert!(summary.updates > 0);
    let replay = t.replay(0).unwrap();
    let b = replay.window(replay.len() - 8, 8).unwrap();
    let dev = candle_core::Device::Cpu;
    let obs = girl::batch::observations(&b, &layout, &dev).unwrap();
    let g = t.agent().grounder();
    let input = girl::batch::grounder_batch(g, &b, &obs, &layout, &dev).unwrap();
    let cached = input
        .features
        .clone()
        .expect("the update reads the cached features");
    let fresh = g
        .features(&girl::traits::ObsBatch {
            pixels: input.pixels.clone(),
            ..Default::default()
        })
        .unwrap();
    let max_abs = |t: candle_core::Tensor| {
        t.abs()
            .and_then(|t| t.max_all())
            .and_then(|t| t.to_scalar::<f32>())
            .unwrap()
    };
    let diff = max_abs((cached - &fresh).unwrap());
    let scale = max_abs(fresh);
    assert!(
        scale > 0.0 && diff <= 1e-5 * scale,
        "stored features differ by {diff}"
    );
    // grounding from the cache equals grounding from the frames
    let from_pixels = g
        .ground(&girl::traits::ObsBatch {
            pixels: input.pixels.clone(),
            ..Default::default()
        })
        .unwrap();
    let d = max_abs((from_pixels - g.ground(&input).unwrap()).unwrap());
    assert!(d <= 1e-4, "grounding from the cache differs by {d}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The mean return of uniform random actions over `episodes` seeded episodes.
fn random_return(env: &str, episodes: u64) -> f64 {
    girl::grid::random_return(env, &EnvOptions::default(), episodes, 99).unwrap()
}

/// The small GIRL-NoGround preset learns `native/reach` (dense reward `exp(−d/0.1)` per step,
/// 150 steps): after 4 000 env steps (500 random, then one update of 8 × 16 per env step) the
/// greedy policy's mean return over 10 held-out episodes beats a random policy's by 40 %.
/// Measured (docs/benchmarks.md, "Learning"): 56.0 against 27.6 with the AVX2 GEMM kernels,
/// 41.2 with the AVX-512 ones (the float rounding differs, so the run does); the untrained
/// greedy policy scores 5.7.
#[test]
fn small_agent_learns_native_reach() {
    let dir = tmp("learn");
    let mut cfg = RunConfig::new(
        "native/reach",
        EnvOptions::default(),
        Preset::NoGround,
        Size::Small,
        0,
        None,
    )
    .unwrap();
    cfg.steps = STEPS;
    cfg.prefill = 500;
    cfg.batch = 8;
    cfg.seq = 16;
    cfg.env_steps_per_update = 1;
    cfg.eval_every = 0;
    cfg.checkpoint_every = 1_000_000;
    let mut t = Trainer::open(&dir, cfg).unwrap().quiet();
    let summary = t.run().unwrap();
    let trained = summary.last_eval["eval_return"];
    let random = random_return("native/reach", 30);
    eprintln!("native/reach: trained {trained:.2}, random {random:.2}");
    assert!(
        trained > 1.4 * random,
        "after {STEPS} steps the greedy return {trained:.2} does not beat 1.4 × random ({random:.2})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

const STEPS: u64 = 4000;
