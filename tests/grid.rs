//! The experiment grid end to end: runs, resume, SCORES.json and the report.

use std::path::PathBuf;

use girl::grid::{report, run, run_shared, GridSpec};
use girl::presets::{Preset, Size};
use girl_envs::EnvOptions;
use girl_eval::{Bootstrap, ScoreSet};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("girl-grid-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn tiny() -> GridSpec {
    GridSpec {
        methods: vec![Preset::NoGround, Preset::Dreamer],
        tasks: vec!["native/reacher".into()],
        seeds: vec![0, 1],
        size: Size::Small,
        steps: 150,
        prefill: Some(100),
        env_options: EnvOptions::default(),
        dinov2: None,
        eval_episodes: 1,
        dfm_horizons: vec![5, 10, 20],
        dfm_episodes: 1,
        overrides: vec!["batch=4".into(), "seq=8".into()],
    }
}

#[test]
fn shared_runners_split_the_grid_between_them_and_run_every_cell_once() {
    let out = tmp("shared");
    let spec = tiny();
    // two runners, as two processes on the same --out would (the lock holds the pid, so two
    // threads of one process exclude each other just the same)
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| run_shared(&spec, &out, true).unwrap());
        let b = s.spawn(|| run_shared(&spec, &out, true).unwrap());
        (a.join().unwrap(), b.join().unwrap())
    });
    assert!(a.failures.is_empty() && b.failures.is_empty());
    let mut done: Vec<(String, u64)> = a
        .results
        .iter()
        .chain(&b.results)
        .map(|r| (r.method.clone(), r.seed))
        .collect();
    done.sort();
    done.dedup();
    // every cell finished; a runner may read a cell the other finished (then it is in both)
    assert_eq!(done.len(), 4, "{done:?}");
    assert!(
        !a.results.is_empty() && !b.results.is_empty(),
        "both ran cells"
    );
    // a finished grid: another shared pass runs nothing
    assert!(run_shared(&spec, &out, true).unwrap().results.is_empty());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_grid_runs_resumes_and_reports() {
    let out = tmp("tiny");
    let spec = tiny();
    // two shards, as two processes would run them
    let a = run(&spec, &out, (0, 2), true).unwrap().results;
    let b = run(&spec, &out, (1, 2), true).unwrap().results;
    assert_eq!(a.len() + b.len(), 4);
    for r in a.iter().chain(&b) {
        assert!(r.final_return.is_finite());
        assert_eq!(r.env_steps, 150);
        assert_eq!(
            r.dfm.keys().copied().collect::<Vec<_>>(),
            vec![5, 10, 20],
            "DFM at every horizon"
        );
        assert!(r.dfm.values().all(|d| d.is_finite() && *d >= 0.0));
    }
    // a second pass reads the finished cells back
    let again = run(&spec, &out, (0, 1), true).unwrap().results;
    assert_eq!(again.len(), 4);
    for r in &again {
        let first = a
            .iter()
            .chain(&b)
            .find(|x| x.method == r.method && x.seed == r.seed);
        assert_eq!(Some(r), first);
    }
    // another grid in the same directory is refused
    let mut other = tiny();
    other.steps = 300;
    assert!(run(&other, &out, (0, 1), true).is_err());
    assert!(run(&spec, &out, (2, 2), true).is_err());

    let bs = Bootstrap {
        reps: 200,
        seed: 0,
        ..Bootstrap::default()
    };
    let rep = report(&out, &bs).unwrap();
    assert_eq!(rep.done, (4, 4));
    let scores = ScoreSet::from_path(out.join("SCORES.json")).unwrap();
    assert_eq!(scores.len(), 2);
    let ng = scores.get("GIRL-NoGround").unwrap();
    assert_eq!((ng.num_runs(), ng.num_tasks()), (2, 1));
    // normalised with the measured random return and the reacher's best return 0
    let raw = ScoreSet::from_path(out.join("RAW_SCORES.json")).unwrap();
    let random =
        girl::grid::random_return("native/reacher", &EnvOptions::default(), 10, 99).unwrap();
    let want = (raw.get("GIRL-NoGround").unwrap().get(0, 0) - random) / (0.0 - random);
    assert!((ng.get(0, 0) - want).abs() < 1e-9);
    let dfm = ScoreSet::from_path(out.join("DFM.json")).unwrap();
    assert_eq!(dfm.get("Dreamer").unwrap().num_tasks(), 3);
    assert!(rep.markdown.contains("IQM") && rep.markdown.contains("DFM(20)"));
    assert!(
        out.join("report/dfm.svg").exists(),
        "the DFM-vs-horizon figure"
    );
    assert!(out.join("report/aggregates.json").exists());
    let _ = std::fs::remove_dir_all(&out);
}

/// A cell that fails is recorded with its error and the shard goes on to the next cell; the
/// failures are listed, and a later pass that succeeds clears the record.
#[test]
fn a_failed_cell_is_recorded_and_the_shard_goes_on() {
    let out = tmp("failing");
    let mut spec = tiny();
    spec.methods = vec![Preset::Dreamer];
    spec.seeds = vec![0];
    // an env id that does not exist fails at the cell's open, not at the spec
    spec.tasks = vec!["native/no-such-task".into(), "native/reacher".into()];
    let o = run(&spec, &out, (0, 1), true).unwrap();
    assert_eq!(o.results.len(), 1, "the shard went on past the failed cell");
    assert_eq!(o.failures.len(), 1);
    assert_eq!(o.failures[0].task, "native/no-such-task");
    assert!(
        o.failures[0].error.contains("no-such-task"),
        "{}",
        o.failures[0].error
    );
    let listed = girl::grid::failures(&spec, &out).unwrap();
    assert_eq!(listed, o.failures);
    let _ = std::fs::remove_dir_all(&out);
}

/// When `GIRL_GRID_SHARD=I/N` and `GIRL_GRID_OUT=DIR` are set, runs shard I of N of [`tiny`]
/// into DIR, as one process of a cluster's job array would; otherwise does nothing. The test
/// below starts this test binary once per shard.
#[test]
fn shard_worker() {
    let (Ok(shard), Ok(out)) = (
        std::env::var("GIRL_GRID_SHARD"),
        std::env::var("GIRL_GRID_OUT"),
    ) else {
        return;
    };
    let (i, n) = shard.split_once('/').unwrap();
    let o = run(
        &tiny(),
        std::path::Path::new(&out),
        (i.parse().unwrap(), n.parse().unwrap()),
        true,
    )
    .unwrap();
    assert!(o.failures.is_empty(), "{:?}", o.failures);
}

/// Shards run as separate processes at the same time (as `scripts/slurm/grid.sbatch`'s array
/// tasks do) write into one directory, and one report merges them.
#[test]
fn shards_in_separate_processes_merge_into_one_report() {
    let out = tmp("processes");
    let me = std::env::current_exe().unwrap();
    let children: Vec<_> = (0..2)
        .map(|i| {
            std::process::Command::new(&me)
                .args(["--exact", "shard_worker", "--test-threads", "1"])
                .env("GIRL_GRID_SHARD", format!("{i}/2"))
                .env("GIRL_GRID_OUT", &out)
                .env("CANDLE_NUM_THREADS", "1")
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let bs = Bootstrap {
        reps: 200,
        seed: 0,
        ..Bootstrap::default()
    };
    let rep = report(&out, &bs).unwrap();
    assert_eq!(rep.done, (4, 4), "both shards' cells are in the report");
    let scores = ScoreSet::from_path(out.join("SCORES.json")).unwrap();
    assert_eq!(scores.len(), 2);
    let _ = std::fs::remove_dir_all(&out);
}
