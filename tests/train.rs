//! End-to-end: the small agent learns a native task, and a resumed run equals an uninterrupted one.

use std::path::PathBuf;

use girl::presets::{Preset, Size};
use girl::trainer::{RunConfig, Trainer};
use girl_envs::EnvOptions;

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
