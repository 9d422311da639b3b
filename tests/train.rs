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

/// Two runs' weights ([`Trainer::weights`]) agree name for name and bit for bit.
fn assert_same_weights(want: &[(String, Vec<f32>)], got: &[(String, Vec<f32>)]) {
    assert_eq!(want.len(), got.len());
    for ((kw, w), (kg, g)) in want.iter().zip(got) {
        assert_eq!(kw, kg);
        assert!(
            w.iter().zip(g).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{kw} differs after resume"
        );
    }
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
    assert_same_weights(&want, &got);
    // a different run in the same directory is refused
    assert!(Trainer::open(&a, tiny("native/reach", Preset::Girl, 500)).is_err());
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// A run whose `config.json` was written before a setting existed (here the state normaliser's
/// `state_tail`, which such a file reads as `clip` while a new run gets `squash`) resumes under
/// its own rule from the current preset's configuration, instead of being refused as a
/// different run, goes on exactly as it would have, and resumes so again later.
#[test]
fn a_run_saved_before_a_setting_existed_resumes_under_its_own_value() {
    use girl::normalise::StateTail;
    let (a, b) = (tmp("older-a"), tmp("older-b"));
    let cfg = |steps, tail| {
        let mut c = tiny("native/reacher", Preset::Dreamer, steps);
        c.prefill = 100;
        c.agent.update.state_tail = tail;
        c
    };
    assert_eq!(
        tiny("native/reacher", Preset::Dreamer, 1)
            .agent
            .update
            .state_tail,
        StateTail::Squash
    );
    let mut t = Trainer::open(&b, cfg(300, StateTail::Clip))
        .unwrap()
        .quiet();
    t.run().unwrap();
    let want = t.weights().unwrap();
    let mut t = Trainer::open(&a, cfg(200, StateTail::Clip))
        .unwrap()
        .quiet();
    t.run().unwrap();
    drop(t);
    // the file as the build before the setting wrote it
    let path = a.join("config.json");
    let mut file: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let update = file["agent"]["update"].as_object_mut().unwrap();
    assert_eq!(update.remove("state_tail"), Some("clip".into()));
    std::fs::write(&path, serde_json::to_vec_pretty(&file).unwrap()).unwrap();
    // the current preset's configuration, squash and all, resumes it
    let mut t = Trainer::open(&a, cfg(300, StateTail::Squash))
        .unwrap()
        .quiet();
    t.run().unwrap();
    assert_same_weights(&want, &t.weights().unwrap());
    // the file goes on not naming it, so every later resume takes it again
    drop(t);
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    assert!(written["agent"]["update"].get("state_tail").is_none());
    assert!(written["agent"]["update"].get("wm_lr").is_some());
    drop(Trainer::open(&a, cfg(300, StateTail::Squash)).unwrap());
    // a setting the file names is not adopted: a different rule is still a different run
    std::fs::write(
        &path,
        serde_json::to_vec_pretty(&{
            let mut f = written.clone();
            f["agent"]["update"]["state_tail"] = "clip".into();
            f
        })
        .unwrap(),
    )
    .unwrap();
    let e = match Trainer::open(&a, cfg(300, StateTail::Refit)) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a run with another state_tail resumed"),
    };
    assert!(e.contains("agent.update.state_tail"), "{e}");
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// A run whose entropy temperature is tuned (`actor_critic.entropy_target`) resumes with the
/// temperature it had: N + resume + N equals 2N bit for bit.
#[test]
fn a_tuned_entropy_temperature_resumes_exactly() {
    let (a, b) = (tmp("temperature-a"), tmp("temperature-b"));
    let cfg = |steps| {
        let mut c = tiny("native/reacher", Preset::Dreamer, steps);
        c.prefill = 100;
        c.agent.actor_critic.entropy_target = Some(-0.5);
        c.agent.actor_critic.entropy_lr = 0.1;
        c
    };
    let mut t = Trainer::open(&b, cfg(300)).unwrap().quiet();
    t.run().unwrap();
    let want = t.weights().unwrap();
    let mut t = Trainer::open(&a, cfg(200)).unwrap().quiet();
    t.run().unwrap();
    drop(t);
    let mut t = Trainer::open(&a, cfg(300)).unwrap().quiet();
    t.run().unwrap();
    assert_same_weights(&want, &t.weights().unwrap());
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// An agent with the score-function actor (`actor_critic.actor_grad = "reinforce"`, whose
/// imagination records no graph) trains, its actor moves with it, and it resumes exactly.
#[test]
fn a_reinforce_actor_trains_in_the_agent_and_resumes_exactly() {
    use girl::actor_critic::ActorGrad;
    let (a, b, c) = (tmp("reinforce-a"), tmp("reinforce-b"), tmp("reinforce-c"));
    let cfg = |steps, grad| {
        let mut c = tiny("native/reacher", Preset::Dreamer, steps);
        c.prefill = 100;
        c.agent.actor_critic.actor_grad = grad;
        c
    };
    let mut t = Trainer::open(&b, cfg(300, ActorGrad::Reinforce))
        .unwrap()
        .quiet();
    t.run().unwrap();
    let want = t.weights().unwrap();
    let mut t = Trainer::open(&c, cfg(300, ActorGrad::Dynamics))
        .unwrap()
        .quiet();
    t.run().unwrap();
    let (diff, _) = worst_difference(&want, &t.weights().unwrap());
    assert!(
        diff > 0.0,
        "the two actor gradients trained the same weights"
    );
    let mut t = Trainer::open(&a, cfg(200, ActorGrad::Reinforce))
        .unwrap()
        .quiet();
    t.run().unwrap();
    drop(t);
    let mut t = Trainer::open(&a, cfg(300, ActorGrad::Reinforce))
        .unwrap()
        .quiet();
    t.run().unwrap();
    assert_same_weights(&want, &t.weights().unwrap());
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

#[test]
fn evaluation_in_any_policy_mode_leaves_training_as_it_was() {
    use girl::episode::PolicyMode;
    let (a, b) = (tmp("evalmodes-a"), tmp("evalmodes-b"));
    let cfg = || tiny("native/reacher", Preset::Girl, 400);
    let mut plain = Trainer::open(&b, cfg()).unwrap().quiet();
    plain.run().unwrap();
    let want = plain.weights().unwrap();
    // sampled actions move the noise streams, random ones draw actions: evaluation sets all
    // of it back
    let mut t = Trainer::open(&a, cfg()).unwrap().quiet();
    for mode in [PolicyMode::Explore, PolicyMode::Random, PolicyMode::Greedy] {
        let m = t.evaluate_with(2, mode).unwrap();
        assert!(m["eval_return"].is_finite(), "{mode:?}: {m:?}");
    }
    t.run().unwrap();
    assert_same_weights(&want, &t.weights().unwrap());
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// `evaluate_traced` plays the same held-out episodes as `evaluate_with`, and each trace is
/// the episode as played: one state more than actions, rewards that sum to the return, the
/// env's state width and action width, and the same traces on a second call.
#[test]
fn traced_evaluation_records_the_episodes_it_scores() {
    use girl::episode::PolicyMode;
    use girl_rssm::RollGrounding;
    let dir = tmp("traced");
    let mut t = Trainer::open(&dir, tiny("native/reacher", Preset::Girl, 400))
        .unwrap()
        .quiet();
    t.run().unwrap();
    for mode in [PolicyMode::Greedy, PolicyMode::Random] {
        let plain = t.evaluate_with(3, mode).unwrap();
        let (m, traces) = t.evaluate_traced(3, mode).unwrap();
        assert_eq!(plain, m, "{mode:?}");
        assert_eq!(traces.len(), 3);
        for (e, tr) in traces.iter().enumerate() {
            assert_eq!((tr.task, tr.episode), (0, e));
            assert!(tr.length > 0);
            assert_eq!(tr.actions.len(), tr.length);
            assert_eq!(tr.rewards.len(), tr.length);
            assert_eq!(tr.states.len(), tr.length + 1);
            let sum: f64 = tr.rewards.iter().sum();
            assert!(
                (sum - tr.ret).abs() < 1e-9 * (1.0 + tr.ret.abs()),
                "{sum} vs {}",
                tr.ret
            );
            assert_eq!(tr.ret, m[&format!("return_task0_ep{e}")]);
            let widths = (tr.states[0].len(), tr.actions[0].len());
            assert!(widths.0 > 0 && widths.1 > 0, "{widths:?}");
            assert!(tr.states.iter().all(|s| s.len() == widths.0));
            assert!(tr.actions.iter().all(|a| a.len() == widths.1));
        }
        let (_, again) = t.evaluate_traced(3, mode).unwrap();
        assert_eq!(traces, again, "{mode:?}");
        if mode == PolicyMode::Greedy {
            // an episode is the same played alone (the open-loop tool plays one) as third of
            // an evaluation: it depends on its index, not on the episodes played before it
            for (e, tr) in traces.iter().enumerate() {
                let (_, ret) = t.open_loop(0, e, 5, &[RollGrounding::Real]).unwrap();
                assert_eq!(ret, tr.ret, "episode {e}");
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The largest difference between two runs' weights, tensor by tensor, relative to the
/// tensor's largest magnitude, and the tensor it is in.
fn worst_difference(a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)]) -> (f64, String) {
    assert_eq!(a.len(), b.len());
    let mut worst = (0.0f64, String::new());
    for ((ka, x), (kb, y)) in a.iter().zip(b) {
        assert_eq!(ka, kb);
        let scale = y
            .iter()
            .fold(0f64, |m, v| m.max(f64::from(v.abs())))
            .max(1e-3);
        let err = x
            .iter()
            .zip(y)
            .fold(0f64, |m, (p, q)| m.max(f64::from((p - q).abs())))
            / scale;
        if err > worst.0 {
            worst = (err, ka.clone());
        }
    }
    worst
}

/// The fused CPU ops and their candle-op references (the path every other device runs) give
/// the same training to float tolerance: seeded runs of GIRL (MSAE grounding, K = 5 priors,
/// trust region, actor–critic) and of the Dreamer preset, 20 updates each on each path
/// (`girl_nn::runtime::set_fused_ops`), every weight compared.
///
/// The first run trains on the test device, `GIRL_TEST_DEVICE` (default `cpu`, where it takes
/// the fused path; `scripts/gpu-check.sh` sets `cuda:0`, where every op takes its reference
/// path on the GPU), and its checkpoint then resumes on the CPU for 10 more updates.
#[test]
fn fused_and_reference_paths_train_alike() {
    let device: girl::device::DeviceSpec = std::env::var("GIRL_TEST_DEVICE")
        .unwrap_or_else(|_| "cpu".into())
        .parse()
        .expect("GIRL_TEST_DEVICE: cpu, cuda:N or metal:N");
    let tolerance = if device == girl::device::DeviceSpec::Cpu {
        PATHS_TOLERANCE
    } else {
        DEVICE_TOLERANCE
    };
    for preset in [Preset::Girl, Preset::Dreamer] {
        let run = move |fused: bool, device: girl::device::DeviceSpec| {
            std::thread::spawn(move || {
                girl::nn::runtime::set_fused_ops(fused);
                let dir = tmp(&format!("paths-{}-{fused}-{device}", preset.name()));
                let mut cfg = tiny("native/reacher", preset, 340);
                cfg.env_steps_per_update = 2;
                cfg.device = device;
                let mut t = Trainer::open(&dir, cfg.clone()).unwrap().quiet();
                t.run().unwrap();
                let w = t.weights().unwrap();
                drop(t);
                (w, dir, cfg)
            })
            .join()
            .unwrap()
        };
        let (fused, dir, cfg) = run(true, device);
        let (reference, ref_dir, _) = run(false, girl::device::DeviceSpec::Cpu);
        let worst = worst_difference(&fused, &reference);
        eprintln!(
            "{}: {device} (fused where the CPU) vs the CPU reference path: largest relative difference {:.2e} ({})",
            preset.name(),
            worst.0,
            worst.1
        );
        assert!(
            worst.0 < tolerance,
            "{}: {} differs by {:.2e}",
            preset.name(),
            worst.1,
            worst.0
        );
        // the test device's checkpoint resumes on the CPU (the device is a resume-safe setting)
        let mut more = cfg;
        more.steps += 20;
        more.device = girl::device::DeviceSpec::Cpu;
        let mut t = Trainer::open(&dir, more).unwrap().quiet();
        let summary = t.run().unwrap();
        assert!(summary.env_steps >= 360, "{}", summary.env_steps);
        let after = t.weights().unwrap();
        assert!(after.iter().all(|(_, w)| w.iter().all(|x| x.is_finite())));
        assert!(
            worst_difference(&after, &fused).0 > 0.0,
            "the resumed run trained"
        );
        drop(t);
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_dir_all(&ref_dir);
    }
}

/// `GIRL_FUSED=0` runs a whole `girl train` on the reference path: its weights differ from the
/// fused run's (the switch took effect) by no more than the paths' tolerance.
#[test]
fn girl_fused_0_forces_the_reference_path() {
    let run = |fused: Option<&str>| {
        let dir = tmp(&format!("fused-var-{}", fused.unwrap_or("default")));
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_girl"));
        c.args([
            "train",
            "--env",
            "native/reacher",
            "--preset",
            "dreamer",
            "--quiet",
        ])
        .args([
            "--steps",
            "340",
            "--prefill",
            "300",
            "--seed",
            "3",
            "--eval-every",
            "0",
        ])
        .args([
            "--set",
            "batch=8",
            "--set",
            "seq=16",
            "--set",
            "env_steps_per_update=2",
        ])
        .arg("--run-dir")
        .arg(&dir)
        .env("CANDLE_NUM_THREADS", "1");
        match fused {
            Some(v) => c.env("GIRL_FUSED", v),
            None => c.env_remove("GIRL_FUSED"),
        };
        let out = c.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let t = Trainer::resume(&dir).unwrap();
        let w = t.weights().unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        w
    };
    let (fused, reference) = (run(None), run(Some("0")));
    let worst = worst_difference(&fused, &reference);
    eprintln!("GIRL_FUSED=0 vs default: {:.2e} ({})", worst.0, worst.1);
    assert!(worst.0 > 0.0, "GIRL_FUSED=0 changed nothing");
    assert!(
        worst.0 < PATHS_TOLERANCE,
        "{} differs by {:.2e}",
        worst.1,
        worst.0
    );
}

/// Largest difference between a weight tensor of the two paths after 20 updates, relative to
/// the tensor's largest magnitude: measured 4.6e-4 with `avx2` and with `scalar` on a 2-core EPYC
/// (docs/girl-nn.md).
const PATHS_TOLERANCE: f64 = 2e-3;

/// The same bound for another device against the CPU reference path (other GEMMs and
/// reductions; not yet measured on a GPU, `scripts/gpu-check.sh` prints the difference).
const DEVICE_TOLERANCE: f64 = 1e-2;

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

/// A short pixel run grounded by the tiny DINOv2 fixture: 300 random steps, batch 4 × 8, no
/// evaluation during training, no checkpoint before the end.
fn tiny_pixels(env: &str, preset: Preset, opts: EnvOptions, seed: u64) -> RunConfig {
    let fixture = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("girl-grounding/tests/fixtures/dinov2_tiny/model.safetensors");
    let mut cfg = RunConfig::new(env, opts, preset, Size::Small, seed, Some(fixture)).unwrap();
    cfg.prefill = 300;
    cfg.batch = 4;
    cfg.seq = 8;
    cfg.eval_every = 0;
    cfg.eval_episodes = 1;
    cfg.checkpoint_every = 1_000_000;
    cfg
}

#[test]
fn frozen_backbone_features_are_cached_once_per_step() {
    let opts = EnvOptions {
        obs: ObsMode::Pixels,
        ..EnvOptions::default()
    };
    let mut cfg = tiny_pixels("native/reacher", Preset::Girl, opts, 3);
    cfg.steps = 330;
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
        .cache()
        .expect("a frozen backbone")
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

// ---------------------------------------------------------------------------------------------
// Learning tests: several seeds of one protocol, a statistic over them, and a margin measured on
// every CPU kernel variant this repository's machines have (where the kernels round differently,
// the runs differ; on an AVX2 + FMA CPU `scalar` and `avx2` give the same bits:
// docs/benchmarks.md, "Learning test"). Each seed's run is reproducible on one machine and one
// variant; nothing here compares bits across variants.
// ---------------------------------------------------------------------------------------------

/// One seed of the learning protocol: the small GIRL-NoGround preset on `native/reach` (dense
/// reward `exp(−d/0.1)` per step, 150-step episodes), 500 random steps, then one 8 × 16 update
/// per env step, greedy evaluation (10 held-out episodes) every 500 env steps.
fn learning_config(seed: u64, steps: u64) -> RunConfig {
    let mut cfg = RunConfig::new(
        "native/reach",
        EnvOptions::default(),
        Preset::NoGround,
        Size::Small,
        seed,
        None,
    )
    .unwrap();
    cfg.steps = steps;
    cfg.prefill = 500;
    cfg.batch = 8;
    cfg.seq = 16;
    cfg.env_steps_per_update = 1;
    cfg.eval_every = 500;
    cfg.eval_episodes = 10;
    cfg.checkpoint_every = 1_000_000;
    cfg
}

/// A seed's learning curve: the untrained greedy policy's return (reported, not asserted on: at
/// initialisation the greedy policy scores about what a random one does) and the greedy return
/// at each evaluation `(env step, return)`.
#[derive(Debug)]
struct Curve {
    seed: u64,
    untrained: f64,
    evals: Vec<(u64, f64)>,
}

impl Curve {
    /// The greedy return of the first evaluation (after 100 updates, at 600 env steps).
    fn early(&self) -> f64 {
        assert!(!self.evals.is_empty(), "seed {}: no evaluation", self.seed);
        self.evals[0].1
    }

    /// The mean greedy return of the evaluations at or after `from` env steps.
    fn late(&self, from: u64) -> f64 {
        let late: Vec<f64> = self
            .evals
            .iter()
            .filter(|(step, _)| *step >= from)
            .map(|(_, r)| *r)
            .collect();
        assert!(
            !late.is_empty(),
            "seed {}: no evaluation after {from}",
            self.seed
        );
        late.iter().sum::<f64>() / late.len() as f64
    }
}

fn learning_curve(seed: u64, steps: u64) -> Curve {
    let dir = tmp(&format!("learn-{steps}-{seed}"));
    let mut t = Trainer::open(&dir, learning_config(seed, steps))
        .unwrap()
        .quiet();
    // evaluation restores the agent's noise streams, so the run below is the same with it
    let untrained = t.evaluate(10).unwrap()["eval_return"];
    t.run().unwrap();
    let evals = std::fs::read_to_string(t.metrics_path())
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|l| l["kind"] == "eval")
        .map(|l| {
            let m = &l["metrics"];
            (
                m["env_step"].as_f64().unwrap() as u64,
                m["eval_return"].as_f64().unwrap(),
            )
        })
        .collect();
    let _ = std::fs::remove_dir_all(&dir);
    Curve {
        seed,
        untrained,
        evals,
    }
}

/// The learning curves of `seeds`, two runs at a time (the suite's machines have two cores;
/// each run is single-threaded at this size, and the seeds' runs are independent). They are
/// printed and written to `target/tmp/learning-{kernel}-{test}.json`, the measurements
/// docs/benchmarks.md records.
fn learning_curves(test: &str, seeds: &[u64], steps: u64) -> Vec<Curve> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut curves: Vec<Curve> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&seed) = seeds.get(i) else {
                            return mine;
                        };
                        mine.push(learning_curve(seed, steps));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap())
            .collect()
    });
    curves.sort_by_key(|c| c.seed);
    let kernel = girl::nn::simd::kernel_choice().unwrap();
    let record = serde_json::json!({
        "test": test,
        "kernel": kernel.name(),
        "steps": steps,
        "curves": curves.iter().map(|c| serde_json::json!({
            "seed": c.seed,
            "untrained": c.untrained,
            "evals": c.evals,
        })).collect::<Vec<_>>(),
    });
    let out =
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("learning-{kernel}-{test}.json"));
    std::fs::write(&out, serde_json::to_vec_pretty(&record).unwrap()).unwrap();
    for c in &curves {
        eprintln!(
            "native/reach [{kernel}] seed {}: untrained {:.2}, evaluations {:?}",
            c.seed,
            c.untrained,
            c.evals
                .iter()
                .map(|(s, r)| format!("{s}: {r:.2}"))
                .collect::<Vec<_>>()
        );
    }
    curves
}

/// The learning tests' statistic and assertions, over the runs of `seeds`: the mean greedy
/// return of the late evaluations (at or after half the run) is at least [`LEARN_GAIN`] times
/// the mean return of the first evaluation (after 100 updates), and each seed's own late return
/// is at least [`LEARN_SEED_GAIN`] times its first one: the policy's real return grows with
/// training. (The first 100 updates bring the greedy policy from about a random policy's return
/// down to a fifth of it; docs/benchmarks.md, "Learning test".)
fn assert_learns(test: &str, seeds: &[u64]) {
    let curves = learning_curves(test, seeds, LEARN_STEPS);
    let n = curves.len() as f64;
    let late: Vec<f64> = curves.iter().map(|c| c.late(LEARN_STEPS / 2)).collect();
    let early = curves.iter().map(Curve::early).sum::<f64>() / n;
    let gain = late.iter().sum::<f64>() / n / early.max(1e-9);
    let per_seed: Vec<f64> = curves
        .iter()
        .zip(&late)
        .map(|(c, l)| l / c.early().max(1e-9))
        .collect();
    eprintln!(
        "native/reach: late / first evaluation {gain:.2} over {} seeds, per seed {per_seed:.2?}",
        seeds.len()
    );
    assert!(
        gain >= LEARN_GAIN,
        "over seeds {seeds:?} the late greedy return is {gain:.2} × the first evaluation's, below {LEARN_GAIN}: {curves:?}"
    );
    for (c, g) in curves.iter().zip(&per_seed) {
        assert!(
            *g >= LEARN_SEED_GAIN,
            "seed {}: late greedy return {g:.2} × the first evaluation's, below {LEARN_SEED_GAIN}: {c:?}",
            c.seed
        );
    }
}

/// The small agent learns `native/reach` on every kernel variant: over seeds 0–3, the late
/// greedy return (evaluations at 1 050 and 1 500 env steps, 10 episodes each) is at least
/// [`LEARN_GAIN`] times the first evaluation's (600 env steps, after 100 updates), and every
/// seed improves by at least [`LEARN_SEED_GAIN`] ([`assert_learns`]; measurements at
/// [`LEARN_GAIN`]).
#[test]
fn small_agent_learns_native_reach() {
    assert_learns("full", &[0, 1, 2, 3]);
}

/// The short form of [`small_agent_learns_native_reach`], seeds 0 and 1 only, with the same
/// thresholds (each seed's run is the same as in the full form): `scripts/test-kernels.sh` runs
/// it once per kernel variant.
#[test]
#[ignore = "run per kernel variant by scripts/test-kernels.sh"]
fn small_agent_learns_native_reach_short() {
    assert_learns("short", &[0, 1]);
}

/// The long form, against a random policy: over seeds 0–3 and 4 000 env steps (3 500 updates),
/// the mean late greedy return (evaluations from 2 000 env steps on) beats a uniformly random
/// policy's (27.6 over 30 episodes). Takes about 40 minutes on two cores, so it is not in the
/// suite: `cargo test --test train beats_random -- --ignored`. Measured in
/// docs/benchmarks.md ("Learning test").
#[test]
#[ignore = "40 minutes: the long form against a random policy"]
fn small_agent_beats_random_on_native_reach() {
    let curves = learning_curves("long", &[0, 1, 2, 3], 4000);
    let late = curves.iter().map(|c| c.late(2000)).sum::<f64>() / curves.len() as f64;
    let random = random_return("native/reach", 30);
    eprintln!("native/reach: late {late:.2} over 4 seeds, random {random:.2}");
    assert!(
        late > random,
        "the late greedy return {late:.2} does not beat random ({random:.2}): {curves:?}"
    );
}

/// Env steps of the learning tests' runs (1 000 updates after the 500-step prefill).
const LEARN_STEPS: u64 = 1500;
/// Least late / first-evaluation return ratio over the seeds. Measured with
/// `scripts/learning-runs.sh` and by this test, which reproduced the script's runs bit for bit
/// (docs/benchmarks.md, "Learning test"; the `avx2` and `scalar` variants give the same bits on
/// an AVX2 + FMA CPU): late returns 17.3, 16.1, 16.7, 20.0 for seeds 0–3, first evaluations
/// 5.9, 5.2, 4.3, 6.5 — a ratio of 3.2 over the seeds, 2.9–3.9 per seed. The threshold leaves
/// a third of that for runs that round differently.
const LEARN_GAIN: f64 = 2.0;
/// Least late / first-evaluation return ratio of any one seed (a seed that does not learn
/// scores about 1); measured 2.9–3.9.
const LEARN_SEED_GAIN: f64 = 1.3;

/// GIRL-Distill through the whole loop, with the tiny DINOv2 fixture as teacher and
/// distillation from env step 350 (student lr 10⁻², see [`DISTILL_TAU`]): the student's weights change (its own Adam, stepped from
/// the update's gradients), its loss falls below τ, the teacher retires, and a run stopped
/// before retirement and again after it, then resumed, ends with the same weights, student and
/// schedule included, as an uninterrupted one.
#[test]
fn distill_trains_the_student_retires_the_teacher_and_resumes_exactly() {
    let cfg = |steps: u64| {
        let opts = EnvOptions {
            obs: ObsMode::Pixels,
            width: 32,
            height: 32,
            // runs stop at the end of an episode: short ones put the stops where asked
            max_episode_steps: Some(50),
            ..EnvOptions::default()
        };
        let mut cfg = tiny_pixels("native/reach", Preset::Distill, opts, 5);
        cfg.steps = steps;
        cfg.env_steps_per_update = 2;
        cfg.log_every = 1;
        cfg.dfm_horizon = 5;
        cfg.with_overrides(&[
            "agent.grounder.distill.start_step=350".into(),
            format!("agent.grounder.distill.tau={DISTILL_TAU}"),
            format!("agent.grounder.distill.patience={DISTILL_PATIENCE}"),
            "agent.grounder.distill.lr=0.01".into(),
            "agent.grounder.student.channels=[8,16]".into(),
        ])
        .unwrap()
    };
    let student = |w: &[(String, Vec<f32>)]| -> Vec<Vec<f32>> {
        w.iter()
            .filter(|(k, _)| k.starts_with("grounder.student."))
            .map(|(_, v)| v.clone())
            .collect()
    };
    // uninterrupted
    let a = tmp("distill-a");
    let mut t = Trainer::open(&a, cfg(700)).unwrap().quiet();
    let init = student(&t.weights().unwrap());
    assert!(
        !init.is_empty(),
        "the student's weights are in the checkpoint"
    );
    let generation = |t: &Trainer| t.agent().grounder().cache().map(|c| c.generation());
    assert_eq!(generation(&t), Some(0), "the teacher grounds first");
    t.run().unwrap();
    let want = t.weights().unwrap();
    assert!(
        student(&want).iter().zip(&init).any(|(a, b)| a != b),
        "the student never trained"
    );
    // the distillation losses: logged from the start step until retirement, falling below τ
    let losses: Vec<f64> = std::fs::read_to_string(t.metrics_path())
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|l| l["kind"] == "train")
        .filter_map(|l| l["metrics"]["grounder_loss"].as_f64())
        .collect();
    eprintln!("distillation losses: {losses:?}");
    assert_eq!(generation(&t), Some(1), "the teacher never retired");
    // after retirement the replay holds the frozen student's outputs, every row of it (the
    // oldest ones were computed again at retirement), and an update reads them from there
    let replay = t.replay(0).unwrap();
    assert_eq!(replay.feature_generation(), 1);
    // the refresh at retirement is logged once: every row stored by then
    let refreshes: Vec<serde_json::Value> = std::fs::read_to_string(t.metrics_path())
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|l| l["kind"] == "features")
        .collect();
    assert_eq!(refreshes.len(), 1, "{refreshes:?}");
    let rows = refreshes[0]["metrics"]["rows"].as_f64().unwrap();
    eprintln!(
        "the teacher retired at env step {} after {} distillation updates",
        refreshes[0]["metrics"]["env_step"],
        losses.len()
    );
    assert!(
        rows > 0.0 && rows <= replay.len() as f64,
        "{rows} rows refreshed of {}",
        replay.len()
    );
    let layout = *t.agent().layout();
    let dev = candle_core::Device::Cpu;
    let g = t.agent().grounder();
    for offset in [0, replay.len() - 8] {
        let b = replay.window(offset, 8).unwrap();
        let obs = girl::batch::observations(&b, &layout, &dev).unwrap();
        let input = girl::batch::grounder_batch(g, &b, &obs, &layout, &dev).unwrap();
        let cached = input
            .features
            .clone()
            .expect("the update reads cached features");
        let fresh = g
            .cache()
            .unwrap()
            .features(&girl::traits::ObsBatch {
                pixels: input.pixels.clone(),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(
            cached.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            fresh.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            "rows {offset}..: the cached student outputs are not the student's"
        );
        let from_cache = g.ground(&input).unwrap();
        let from_frames = g
            .ground(&girl::traits::ObsBatch {
                pixels: input.pixels.clone(),
                ..Default::default()
            })
            .unwrap();
        let diff = (from_cache - from_frames)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(diff, 0.0, "grounding from the cache differs by {diff}");
    }
    assert!(
        losses.len() >= DISTILL_PATIENCE,
        "{} distillation updates",
        losses.len()
    );
    assert!(losses[0] > DISTILL_TAU, "the first loss is already below τ");
    assert!(losses[losses.len() - DISTILL_PATIENCE..]
        .iter()
        .all(|&l| l < DISTILL_TAU));
    assert!(
        losses[0] > 20.0 * losses[losses.len() - 1],
        "the loss did not fall"
    );
    // stopped before retirement (at 400) and after it, resumed each time
    let b = tmp("distill-b");
    for steps in [400, 600, 700] {
        let mut t = Trainer::open(&b, cfg(steps)).unwrap().quiet();
        t.run().unwrap();
        let retired = generation(&t) == Some(1);
        assert_eq!(
            retired,
            steps > 400,
            "stopped at {steps}: retired = {retired}"
        );
    }
    let t = Trainer::open(&b, cfg(700)).unwrap().quiet();
    let got = t.weights().unwrap();
    assert_same_weights(&want, &got);
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

/// τ_distill of the Distill test: the paper's 0.05. With the test's student lr of 10⁻² (the
/// paper's 10⁻³ would need some ten times more updates) the loss falls from about 2.5 to 0.05
/// in some 20 updates (one per two env steps from step 350).
const DISTILL_TAU: f64 = 0.05;
/// Updates in a row below [`DISTILL_TAU`] before the teacher retires. With 15 the teacher
/// retires near env step 420, after the stop "before retirement" at 400 (with 5 it retired
/// near 398 once the preset's prior read `Ψ(h)` only, and the test could not stop before it).
const DISTILL_PATIENCE: usize = 15;

/// The trust rule is one `--set` away: the paper's literal form in the GIRL preset, and a
/// controller floor that disagrees with the free nats refused before anything runs.
#[test]
fn trust_rule_overrides() {
    let cfg = tiny("native/reach", Preset::Girl, 500);
    let lit = cfg
        .clone()
        .with_overrides(&[r#"agent.trust.rule={"kind":"literal"}"#.into()])
        .unwrap();
    let json = serde_json::to_value(&lit.agent.trust).unwrap();
    assert_eq!(json["rule"]["kind"], "literal");
    assert!(cfg
        .with_overrides(&["agent.rssm.loss.free_nats=0.0".into()])
        .is_err());
}

/// Open-loop predictions on a held-out episode, read-only on a saved run: one per conditioning,
/// of the requested horizon, with the real rewards and states beside the predicted ones; the
/// roll on Ψ(h) is not the roll on the real c_t; a later prefix rolls the same episode from
/// later on; nothing of the run changes.
#[test]
fn open_loop_predictions_compare_the_model_with_a_real_episode() {
    use girl_rssm::RollGrounding;
    let dir = tmp("open-loop");
    let mut cfg = tiny("native/reach", Preset::Girl, 340);
    cfg.grounder_pretrain_steps = 5;
    let mut t = Trainer::open(&dir, cfg).unwrap().quiet();
    t.run().unwrap();
    let (before, steps) = (t.weights().unwrap(), t.env_step());
    assert!(steps >= 340, "a run stops at the end of an episode");
    // the evaluation logs eq:dfm's DFM and the one of imagination's rolls (on Ψ(h))
    let text = std::fs::read_to_string(t.metrics_path()).unwrap();
    let eval = text
        .lines()
        .rev()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|l| l["kind"] == "eval")
        .expect("a final evaluation");
    let (real, imagined) = (
        eval["metrics"]["dfm"].as_f64().unwrap(),
        eval["metrics"]["dfm_imagined"].as_f64().unwrap(),
    );
    assert!(real.is_finite() && imagined.is_finite() && real != imagined);
    drop(t);
    let mut r = Trainer::resume(&dir).unwrap().quiet();
    let (preds, ret) = r
        .open_loop(0, 0, 30, &[RollGrounding::Real, RollGrounding::Semantic])
        .unwrap();
    assert!(ret.is_finite());
    assert_eq!(preds.len(), 2);
    let d = r.agent().layout().state_dim;
    for p in &preds {
        assert_eq!(p.prefix, 5);
        assert_eq!(p.reward_real.len(), 30);
        assert_eq!(p.reward_pred.len(), 30);
        assert_eq!(p.drift.len(), 30);
        assert_eq!(p.state_real.len(), 30);
        assert!(p.state_pred.iter().all(|s| s.len() == d));
        assert!(p.drift.iter().all(|x| x.is_finite() && *x >= 0.0));
    }
    assert_eq!(preds[0].reward_real, preds[1].reward_real, "one episode");
    assert_eq!(preds[0].state_real, preds[1].state_real);
    assert_ne!(preds[0].state_pred, preds[1].state_pred, "Ψ(h) is not c_t");
    assert_eq!(r.env_step(), steps);
    assert_same_weights(&before, &r.weights().unwrap());
    assert!(r.open_loop(1, 0, 30, &[RollGrounding::Real]).is_err());
    assert!(r.open_loop(0, 0, 0, &[RollGrounding::Real]).is_err());
    // a later prefix: the same episode, the roll starting at step 20 (the default is 5)
    let (same, _) = r
        .open_loop_from(0, 0, 5, 30, &[RollGrounding::Real])
        .unwrap();
    assert_eq!(
        same[0].state_pred, preds[0].state_pred,
        "prefix 5 is open_loop's"
    );
    let (later, ret_later) = r
        .open_loop_from(0, 0, 20, 30, &[RollGrounding::Real])
        .unwrap();
    assert_eq!(ret_later, ret);
    assert_eq!(later[0].prefix, 20);
    assert_eq!(later[0].state_real[..15], preds[0].state_real[15..]);
    assert_eq!(later[0].reward_real[..15], preds[0].reward_real[15..]);
    assert_ne!(later[0].state_pred[..15], preds[0].state_pred[15..]);
    assert!(r
        .open_loop_from(0, 0, 0, 30, &[RollGrounding::Real])
        .is_err());
    assert!(r
        .open_loop_from(0, 0, 100_000, 30, &[RollGrounding::Real])
        .is_err());
    let _ = std::fs::remove_dir_all(&dir);
}
