//! `cargo bench -p girl-eval`: 50 000 stratified bootstrap resamples of the IQM for 7 methods
//! × 18 tasks × 10 runs, timed in girl-eval and, on the same data in the same run, in rliable
//! (through `scripts/rliable_fixtures.py bench`).
//!
//! rliable runs when a Python with rliable is found: `$GIRL_EVAL_PYTHON`, else the workspace's
//! `.venv/bin/python`. Without one the bench says so and times girl-eval alone.
//! `GIRL_EVAL_BENCH_REPS` overrides the number of resamples.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use girl_eval::report::aggregate_set;
use girl_eval::{Aggregate, Bootstrap, ScoreMatrix, ScoreSet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const METHODS: usize = 7;
const TASKS: usize = 18;
const RUNS: usize = 10;

fn data() -> ScoreSet {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut set = ScoreSet::new();
    for m in 0..METHODS {
        let skill = 0.3 + 0.08 * m as f64;
        let tasks = (0..TASKS).map(|t| {
            let runs = (0..RUNS)
                .map(|_| skill + 0.2 * (rng.random::<f64>() - 0.5) + 0.01 * t as f64)
                .collect();
            (format!("task{t:02}"), runs)
        });
        set.insert(format!("method{m}"), ScoreMatrix::new(tasks).unwrap());
    }
    set
}

fn python() -> Option<PathBuf> {
    let candidates: Vec<PathBuf> = match std::env::var_os("GIRL_EVAL_PYTHON") {
        Some(p) => vec![p.into()],
        None => vec![PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python")],
    };
    candidates.into_iter().find(|p| {
        Command::new(p)
            .args(["-c", "import rliable.library"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    })
}

fn main() {
    let reps: usize = std::env::var("GIRL_EVAL_BENCH_REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50_000);
    let set = data();
    let bs = Bootstrap {
        reps,
        seed: 0,
        ..Bootstrap::default()
    };
    println!(
        "girl-eval stratified IQM bootstrap: {METHODS} methods × {TASKS} tasks × {RUNS} runs, {reps} resamples, {} threads",
        rayon::current_num_threads()
    );
    // Warm-up, then the best of 5.
    let report = aggregate_set(&set, &[Aggregate::Iqm], &bs).unwrap();
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        let r = aggregate_set(&set, &[Aggregate::Iqm], &bs).unwrap();
        best = best.min(t.elapsed().as_secs_f64());
        assert_eq!(r, report);
    }
    println!("girl-eval: {best:.3} s (best of 5)");

    let Some(py) = python() else {
        println!(
            "rliable: not run — no Python with rliable found (set GIRL_EVAL_PYTHON, or make .venv with \
             girl-eval/scripts/requirements.txt)"
        );
        return;
    };
    let dir = std::env::temp_dir().join(format!("girl-eval-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("scores.json");
    std::fs::write(&input, set.to_json().to_string()).unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scripts/rliable_fixtures.py");
    let out = Command::new(&py)
        .arg(&script)
        .args(["bench", "--input"])
        .arg(&input)
        .args(["--reps", &reps.to_string()])
        .output()
        .expect("running the rliable bench");
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        println!("rliable: failed: {}", String::from_utf8_lossy(&out.stderr));
        return;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("rliable bench output");
    let rl = v["seconds"].as_f64().unwrap();
    println!(
        "rliable {}: {rl:.3} s ({})",
        v["versions"]["rliable"],
        py.display()
    );
    println!("speed-up: {:.1}× (target ≥ 20×)", rl / best);
    for (name, ours) in &report.methods {
        let ci = ours["iqm"];
        let theirs = &v["iqm"][name];
        println!(
            "  {name}: IQM {:.6} [{:.4}, {:.4}]   rliable {:.6} [{:.4}, {:.4}]",
            ci.point, ci.lo, ci.hi, theirs[0], theirs[1], theirs[2]
        );
    }
}
