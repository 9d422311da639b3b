//! The grid examples' flags (examples/common): shards and specs are checked.

#[path = "../examples/common/mod.rs"]
mod common;

use std::path::PathBuf;

use common::curves::{collect, peer_dir, read_published, write_curves, CurveOptions};
use common::{GridArgs, GridDefaults, ObsFlag};
use girl::grid::GridSpec;
use girl::presets::{Preset, Size};
use girl_envs::EnvOptions;
use girl_eval::Bootstrap;

#[test]
fn shards_and_specs_are_checked() {
    use clap::Parser;
    let d = GridDefaults {
        methods: vec![Preset::NoGround],
        tasks: vec!["native/reach".into()],
        obs: ObsFlag::State,
        steps: 100,
        paper_steps: 3_000_000,
        out: PathBuf::from("x"),
        eval_episodes: 7,
    };
    let a = GridArgs::parse_from(["x", "--shard", "1/3"]);
    assert_eq!(a.shard().unwrap(), (1, 3));
    for bad in ["3/3", "1", "a/b", "0/0"] {
        assert!(
            GridArgs::parse_from(["x", "--shard", bad]).shard().is_err(),
            "{bad}"
        );
    }
    let spec = GridArgs::parse_from(["x", "--methods", "girl,dreamer", "--seeds", "3"])
        .spec(&d)
        .unwrap();
    assert_eq!(spec.methods, vec![Preset::Girl, Preset::Dreamer]);
    assert_eq!(spec.seeds, vec![0, 1, 2]);
    assert_eq!(spec.cells().len(), 6);
    assert_eq!(spec.eval_episodes, 7, "the example's default");
    assert!(GridArgs::parse_from(["x", "--methods", "girl,girl"])
        .spec(&d)
        .is_err());
    let paper = GridArgs::parse_from(["x", "--paper"]).spec(&d).unwrap();
    assert_eq!((paper.steps, paper.seeds.len()), (3_000_000, 10));
    assert!(GridArgs::parse_from(["x", "--eval-episodes", "0"])
        .spec(&d)
        .is_err());
}

#[test]
fn learning_curves_gather_every_run_and_a_peer_into_curves_tables_and_scores() {
    let out = std::env::temp_dir().join(format!("girl-curves-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let spec = GridSpec {
        methods: vec![Preset::NoGround, Preset::Dreamer],
        tasks: vec!["native/reacher".into()],
        seeds: vec![0, 1],
        size: Size::Small,
        steps: 300,
        prefill: Some(100),
        env_options: EnvOptions {
            max_episode_steps: Some(50),
            ..EnvOptions::default()
        },
        dinov2: None,
        eval_episodes: 1,
        dfm_horizons: vec![5],
        dfm_episodes: 1,
        overrides: vec!["batch=4".into(), "seq=8".into(), "eval_every=100".into()],
    };
    let done = girl::grid::run(&spec, &out, (0, 1), true).unwrap();
    assert!(done.failures.is_empty());
    assert!(spec.has_complete_seed(&out));
    // a second task nobody ran yet: no seed is complete, the grid's report waits
    let mut wider = spec.clone();
    wider.tasks.push("debug/line".into());
    assert!(!wider.has_complete_seed(&out));
    // two peer runs as scripts/sac_peer.py leaves them: one finished, one cut short
    for (seed, evals) in [(0u64, 3usize), (1, 2)] {
        let dir = peer_dir(&out, "SAC", "native/reacher", seed);
        std::fs::create_dir_all(&dir).unwrap();
        let e: Vec<_> = (1..=evals)
            .map(|k| serde_json::json!({"env_step": 100 * k, "mean": -50.0 + k as f64, "returns": [0.0]}))
            .collect();
        let v = serde_json::json!({"method": "SAC", "env_steps": 100 * evals, "wall_s": 3.0, "evals": e});
        std::fs::write(dir.join("curve.json"), v.to_string()).unwrap();
        if evals == 3 {
            std::fs::write(dir.join("result.json"), v.to_string()).unwrap();
        }
    }
    // final policies over more episodes (`learning-curves.sh --final-evals`): both Dreamer
    // seeds, NoGround's seed 0 and both SAC runs, of which only the finished one counts
    let final_eval = |dir: PathBuf, episodes: usize, mean: f64| {
        let mut v = serde_json::json!({"eval_return": mean, "return_task0": mean});
        for e in 0..episodes {
            v[format!("return_task0_ep{e}")] = serde_json::json!(mean);
        }
        std::fs::write(dir.join("final-eval.json"), v.to_string()).unwrap();
    };
    for cell in spec.cells() {
        if cell.method == Preset::Dreamer || cell.seed == 0 {
            let mean = if cell.method == Preset::Dreamer {
                -30.0 - cell.seed as f64
            } else {
                -20.0
            };
            final_eval(spec.run_dir(&out, &cell), 20, mean);
        }
    }
    for seed in [0, 1] {
        final_eval(peer_dir(&out, "SAC", "native/reacher", seed), 20, -10.0);
    }
    let opts = CurveOptions {
        eval_every: 100,
        peers: vec!["SAC".into()],
        bootstrap: Bootstrap {
            reps: 500,
            ..Bootstrap::default()
        },
    };
    let runs = collect(&opts, &spec, &out).unwrap();
    assert_eq!(runs.len(), 6);
    for r in &runs {
        let steps: Vec<u64> = r.evals.iter().map(|e| e.0).collect();
        let want: &[u64] = if r.method == "SAC" && r.seed == 1 {
            &[100, 200]
        } else {
            &[100, 200, 300]
        };
        assert_eq!(steps, want, "{} seed {}", r.method, r.seed);
        assert!(r.evals.iter().all(|e| e.1.is_finite()));
        if r.method != "SAC" {
            assert!(r.finished && r.env_steps == 300 && r.wall_s > 0.0, "{r:?}");
        }
        let want = match (r.method.as_str(), r.seed) {
            ("Dreamer", s) => Some(-30.0 - s as f64),
            ("GIRL-NoGround", 0) => Some(-20.0),
            ("SAC", 0) => Some(-10.0),
            _ => None,
        };
        assert_eq!(
            r.final_eval.map(|f| (f.episodes, f.mean)),
            want.map(|m| (20, m)),
            "{r:?}"
        );
    }
    // a published CSV for the task: drawn as points, listed in the table
    let csv = out.join("published.csv");
    std::fs::write(
        &csv,
        "method,task,seed,step,reward\nDreamerV3,native/reacher,1,200,-40.5\nDreamerV3,native/reacher,2,200,-39.5\nDreamerV3,dmc/other,1,200,1\n",
    )
    .unwrap();
    let published = read_published(&csv, &spec.tasks).unwrap();
    assert_eq!(
        published["native/reacher"]["DreamerV3"][&200],
        vec![-40.5, -39.5]
    );
    assert!(!published.contains_key("dmc/other"));
    let files = write_curves(&opts, &spec, &out, &runs, &published).unwrap();
    let dir = out.join("curves");
    for f in [
        "CURVES.json",
        "SCORES.json",
        "table.md",
        "curve-native_reacher.svg",
        "curve-iqm.png",
        "learner/native_reacher-wm_total.svg",
        "learner/native_reacher-value_error.png",
        "learner/native_reacher-return_scale.svg",
    ] {
        assert!(files.contains(&dir.join(f)), "{f} not written: {files:?}");
    }
    // CURVES.json reads back through girl-eval, every method at every step it reached
    let text = std::fs::read_to_string(dir.join("CURVES.json")).unwrap();
    let curves = girl_eval::curves::learning_curves_from_json(
        &text,
        girl_eval::Aggregate::Mean,
        &opts.bootstrap,
    )
    .unwrap();
    assert_eq!(curves.methods["SAC"].len(), 3);
    assert_eq!(curves.methods["GIRL-NoGround"].len(), 3);
    // SAC at 300 has one seed, at 200 two: mean (-48 - 48) / 2
    assert_eq!(curves.methods["SAC"][1].point, -48.0);
    // the final comparison is at the last step every method reached on every task
    let table = std::fs::read_to_string(dir.join("table.md")).unwrap();
    assert!(table.contains("## At 300 env steps"), "{table}");
    assert!(table.contains("| SAC | native/reacher |"), "{table}");
    // two seeds per method: no claim either way
    assert!(
        table.contains("| Dreamer | all |") && table.contains("| too few seeds |"),
        "{table}"
    );
    assert!(
        table.contains("| DreamerV3 | 200 | -40.0 | -40.5 / -39.5 |"),
        "{table}"
    );
    assert!(
        table.contains("| SAC | native/reacher | 1 | 200 / 300 | no |"),
        "{table}"
    );
    // the final policies: means over the seeds that have one, PI per task and over tasks
    assert!(
        table.contains("## Final policies over 20 held-out episodes"),
        "{table}"
    );
    assert!(
        table.contains("| native/reacher | -20.0 [-20.0, -20.0] (1) | -30.5 ["),
        "{table}"
    );
    assert!(table.contains("| -10.0 [-10.0, -10.0] (1) |"), "{table}");
    // NoGround's one seed is above both Dreamer seeds and below SAC's
    assert!(
        table.contains("| Dreamer | all | 1.00 [1.00, 1.00] | too few seeds |"),
        "{table}"
    );
    assert!(
        table.contains("| SAC | all | 0.00 [0.00, 0.00] | too few seeds |"),
        "{table}"
    );
    // a broken final-eval.json is an error that names it, not a panic or a silent skip
    let broken = spec.run_dir(&out, &spec.cells()[0]).join("final-eval.json");
    std::fs::write(&broken, "{\"eval_return\": 1.0").unwrap();
    let err = collect(&opts, &spec, &out).unwrap_err();
    assert!(format!("{err:#}").contains("final-eval.json"), "{err:#}");
    std::fs::write(&broken, "{\"eval_return\": 1.0}").unwrap();
    let err = collect(&opts, &spec, &out).unwrap_err();
    assert!(
        format!("{err:#}").contains("no per-episode returns"),
        "{err:#}"
    );
    let scores = girl_eval::ScoreSet::from_path(dir.join("SCORES.json")).unwrap();
    assert_eq!(scores.get("Dreamer").unwrap().num_runs(), 2);
    assert_eq!(scores.get("SAC").unwrap().num_runs(), 1);
    let _ = std::fs::remove_dir_all(&out);
}

/// A stop request ends a grid example with status 0 (its message on stderr); any other error
/// is still an error.
#[test]
fn a_stop_request_is_not_a_failure_of_the_grid() {
    let stopped: girl::Result<()> = Err(girl::Error::Interrupted { env_step: 7 });
    assert!(matches!(common::unless_stopped(stopped), Ok(None)));
    assert!(matches!(common::unless_stopped(Ok(3)), Ok(Some(3))));
    let failed: girl::Result<()> = Err(girl::Error::corrupt("x", "y"));
    assert!(common::unless_stopped(failed).is_err());
}
