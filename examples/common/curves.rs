//! The learning-curve suite's curves (`examples/learning_curves.rs`): every run's periodic
//! evaluations, read from the grid's `metrics.jsonl` files and the peers' `curve.json`, the
//! published points, and `curves/`: CURVES.json, SCORES.json, table.md and the figures.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use girl::grid::{task_dir, Cell, GridSpec};
use girl_eval::metrics::mean_of;
use girl_eval::plot::{save_bands, BandFigure, BandPoint};
use girl_eval::{Aggregate, Bootstrap, Interval, ScoreMatrix, ScoreSet};

/// The fewest seeds per method for a claim "X beats Y" (with fewer, a bootstrap interval over
/// seeds is degenerate or nearly so).
pub const MIN_CLAIM_SEEDS: usize = 3;

/// What the curves are drawn with.
#[derive(Clone, Debug)]
pub struct CurveOptions {
    /// Env steps between evaluations.
    pub eval_every: u64,
    /// Peer methods whose runs lie in `OUT/peers/METHOD/TASK/seed-S/curve.json`.
    pub peers: Vec<String>,
    /// The intervals' bootstrap.
    pub bootstrap: Bootstrap,
}

/// One run's evaluations so far.
#[derive(Clone, Debug)]
pub struct RunCurve {
    /// The method's table name.
    pub method: String,
    /// The env id.
    pub task: String,
    /// The seed.
    pub seed: u64,
    /// `(evaluation step, mean greedy return)`, in step order.
    pub evals: Vec<(u64, f64)>,
    /// Env steps trained so far.
    pub env_steps: u64,
    /// Wall-clock seconds over every session of the run.
    pub wall_s: f64,
    /// Whether the run finished (`result.json`).
    pub finished: bool,
    /// The final policy's evaluation on more held-out episodes, where the run has one
    /// (`final-eval.json`, from `bash scripts/learning-curves.sh --final-evals`).
    pub final_eval: Option<FinalEval>,
    /// The learner's metrics of [`LEARNER_METRICS`] from the train lines: metric → bin start
    /// (a tenth of the evaluation interval) → the bin's mean (empty for peers).
    pub learner: BTreeMap<&'static str, BTreeMap<u64, f64>>,
}

/// A finished run's final policy on the first `episodes` held-out episode seeds of the
/// protocol (`final-eval.json`: `girl eval`'s JSON, or `scripts/sac_eval.py`'s in the same
/// layout).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FinalEval {
    /// Episodes played (the `return_task0_ep<E>` entries).
    pub episodes: usize,
    /// Their mean return (`eval_return`).
    pub mean: f64,
}

/// Reads `dir/final-eval.json` of a finished run: `None` where the run has none.
///
/// # Errors
/// A file that is not JSON, or has no finite `eval_return` or no per-episode returns.
pub fn read_final_eval(dir: &Path) -> Result<Option<FinalEval>> {
    let p = dir.join("final-eval.json");
    if !dir.join("result.json").exists() || !p.exists() {
        return Ok(None);
    }
    let v: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?,
    )
    .with_context(|| format!("parsing {}", p.display()))?;
    let mean = v["eval_return"]
        .as_f64()
        .filter(|m| m.is_finite())
        .with_context(|| format!("{}: no finite `eval_return`", p.display()))?;
    let episodes = v.as_object().map_or(0, |o| {
        o.keys()
            .filter(|k| k.starts_with("return_task0_ep"))
            .count()
    });
    if episodes == 0 {
        bail!(
            "{}: no per-episode returns (`return_task0_ep<E>`)",
            p.display()
        );
    }
    Ok(Some(FinalEval { episodes, mean }))
}

/// Where a peer's run lives.
pub fn peer_dir(out: &Path, peer: &str, task: &str, seed: u64) -> PathBuf {
    out.join("peers")
        .join(peer)
        .join(task_dir(task))
        .join(format!("seed-{seed}"))
}

/// Every run's evaluations so far: the grid's from `metrics.jsonl` (lines of kind `eval`), the
/// peers' from their `curve.json`.
pub fn collect(opts: &CurveOptions, spec: &GridSpec, out: &Path) -> Result<Vec<RunCurve>> {
    let mut runs = Vec::new();
    for cell in spec.cells() {
        if let Some(r) = grid_curve(spec, out, &cell, opts.eval_every)? {
            runs.push(r);
        }
    }
    for peer in &opts.peers {
        for task in &spec.tasks {
            for &seed in &spec.seeds {
                let dir = peer_dir(out, peer, task, seed);
                let p = dir.join("curve.json");
                if !p.exists() {
                    continue;
                }
                let v: serde_json::Value = serde_json::from_slice(
                    &std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?,
                )
                .with_context(|| format!("parsing {}", p.display()))?;
                let evals = v["evals"]
                    .as_array()
                    .with_context(|| format!("{}: no `evals` list", p.display()))?
                    .iter()
                    .filter_map(|e| Some((e["env_step"].as_u64()?, e["mean"].as_f64()?)))
                    .collect();
                runs.push(RunCurve {
                    method: peer.clone(),
                    task: task.clone(),
                    seed,
                    evals,
                    env_steps: v["env_steps"].as_u64().unwrap_or(0),
                    wall_s: v["wall_s"].as_f64().unwrap_or(0.0),
                    finished: dir.join("result.json").exists(),
                    final_eval: read_final_eval(&dir)?,
                    learner: BTreeMap::new(),
                });
            }
        }
    }
    Ok(runs)
}

fn grid_curve(spec: &GridSpec, out: &Path, cell: &Cell, every: u64) -> Result<Option<RunCurve>> {
    let dir = spec.run_dir(out, cell);
    let p = dir.join("metrics.jsonl");
    if !p.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let (mut evals, mut env_steps) = (BTreeMap::new(), 0u64);
    let (mut wall, mut last_wall) = (0.0f64, 0.0f64);
    let bin = (every / 10).max(1);
    // metric -> bin -> (sum, count)
    let mut sums: BTreeMap<&'static str, BTreeMap<u64, (f64, f64)>> = BTreeMap::new();
    for line in text.lines() {
        // a line cut by a crash mid-write is skipped (the run resumes before it)
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        let m = &v["metrics"];
        let step = m["env_step"].as_f64().unwrap_or(0.0) as u64;
        env_steps = env_steps.max(step);
        if let Some(w) = m["wall_s"].as_f64() {
            // each session's clock starts at 0
            if w < last_wall {
                wall += last_wall;
            }
            last_wall = w;
        }
        if v["kind"] == "train" {
            let at = step / bin * bin;
            for (key, _) in LEARNER_METRICS {
                let x = if key == "value_error" {
                    match (m["imag_value"].as_f64(), m["imag_return"].as_f64()) {
                        (Some(a), Some(b)) => Some(a - b),
                        _ => None,
                    }
                } else {
                    m[key].as_f64()
                };
                if let Some(x) = x.filter(|x| x.is_finite()) {
                    let e = sums.entry(key).or_default().entry(at).or_default();
                    *e = (e.0 + x, e.1 + 1.0);
                }
            }
        }
        if v["kind"] == "eval" {
            if let Some(r) = m["eval_return"].as_f64() {
                // episodes end past the scheduled step where they do not divide it
                let at = if step >= spec.steps {
                    spec.steps
                } else {
                    step / every * every
                };
                evals.insert(at, r);
            }
        }
    }
    Ok(Some(RunCurve {
        method: cell.method.name().to_string(),
        task: cell.task.clone(),
        seed: cell.seed,
        evals: evals.into_iter().collect(),
        env_steps,
        wall_s: wall + last_wall,
        finished: dir.join("result.json").exists(),
        final_eval: read_final_eval(&dir)?,
        learner: sums
            .into_iter()
            .map(|(k, bins)| {
                (
                    k,
                    bins.into_iter().map(|(at, (s, n))| (at, s / n)).collect(),
                )
            })
            .collect(),
    }))
}

/// Published curves: task → method → step → per-seed returns.
pub type Published = BTreeMap<String, BTreeMap<String, BTreeMap<u64, Vec<f64>>>>;

pub fn read_published(path: &Path, tasks: &[String]) -> Result<Published> {
    let mut out = Published::new();
    let Ok(text) = std::fs::read_to_string(path) else {
        eprintln!(
            "no published curves at {} (run from the repository root, or pass --published)",
            path.display()
        );
        return Ok(out);
    };
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let [method, task, _seed, step, reward] = f[..] else {
            bail!("{}:{}: expected 5 fields", path.display(), i + 1);
        };
        if !tasks.iter().any(|t| t == task) {
            continue;
        }
        let step: u64 = step
            .parse()
            .with_context(|| format!("{}:{}: step", path.display(), i + 1))?;
        let reward: f64 = reward
            .parse()
            .with_context(|| format!("{}:{}: reward", path.display(), i + 1))?;
        out.entry(task.to_string())
            .or_default()
            .entry(method.to_string())
            .or_default()
            .entry(step)
            .or_default()
            .push(reward);
    }
    Ok(out)
}

/// DMC returns ÷ 1000 (a DMC episode's most), others as they are.
pub fn normalise(task: &str, ret: f64) -> f64 {
    if task.starts_with("dmc/") {
        ret / 1000.0
    } else {
        ret
    }
}

/// method → task → step → (seed, return).
type Table = BTreeMap<String, BTreeMap<String, BTreeMap<u64, Vec<(u64, f64)>>>>;

fn methods_in_order(spec: &GridSpec, runs: &[RunCurve]) -> Vec<String> {
    let mut names: Vec<String> = spec.methods.iter().map(|m| m.name().to_string()).collect();
    for r in runs {
        if !names.contains(&r.method) {
            names.push(r.method.clone());
        }
    }
    names.retain(|n| runs.iter().any(|r| &r.method == n));
    names
}

/// The seeds of `method` with an evaluation at `step` on every task, and their scores.
fn matrix_at(
    table: &Table,
    method: &str,
    tasks: &[String],
    step: u64,
    norm: bool,
) -> Option<ScoreMatrix> {
    let per_task = table.get(method)?;
    let mut seeds: Option<Vec<u64>> = None;
    for t in tasks {
        let have: Vec<u64> = per_task.get(t)?.get(&step)?.iter().map(|p| p.0).collect();
        seeds = Some(match seeds {
            None => have,
            Some(s) => s.into_iter().filter(|x| have.contains(x)).collect(),
        });
    }
    let seeds = seeds.filter(|s| !s.is_empty())?;
    let rows = tasks.iter().map(|t| {
        let pts = &per_task[t][&step];
        let v = seeds
            .iter()
            .map(|s| {
                let r = pts.iter().find(|p| p.0 == *s).map_or(f64::NAN, |p| p.1);
                if norm {
                    normalise(t, r)
                } else {
                    r
                }
            })
            .collect();
        (t.clone(), v)
    });
    ScoreMatrix::new(rows).ok()
}

fn fmt_ci(ci: &Interval) -> String {
    format!("{:.1} [{:.1}, {:.1}]", ci.point, ci.lo, ci.hi)
}

pub fn write_curves(
    opts: &CurveOptions,
    spec: &GridSpec,
    out: &Path,
    runs: &[RunCurve],
    published: &Published,
) -> Result<Vec<PathBuf>> {
    let dir = out.join("curves");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let boot = opts.bootstrap.clone();
    let mut table = Table::new();
    for r in runs {
        for &(step, ret) in &r.evals {
            table
                .entry(r.method.clone())
                .or_default()
                .entry(r.task.clone())
                .or_default()
                .entry(step)
                .or_default()
                .push((r.seed, ret));
        }
    }
    let methods = methods_in_order(spec, runs);
    let mut files = Vec::new();
    let put = |name: &str, text: &str| -> Result<PathBuf> {
        let p = dir.join(name);
        girl::fsio::atomic_write(&p, text.as_bytes())?;
        Ok(p)
    };
    // CURVES.json, girl-eval's layout: seeds in seed order
    let mut json = serde_json::Map::new();
    for (m, tasks) in &table {
        let mut steps: BTreeMap<u64, serde_json::Map<String, serde_json::Value>> = BTreeMap::new();
        for (t, by_step) in tasks {
            for (step, pts) in by_step {
                let mut pts = pts.clone();
                pts.sort_by_key(|p| p.0);
                let v: Vec<f64> = pts.iter().map(|p| p.1).collect();
                steps
                    .entry(*step)
                    .or_default()
                    .insert(t.clone(), serde_json::json!(v));
            }
        }
        let steps: serde_json::Map<String, serde_json::Value> = steps
            .into_iter()
            .map(|(s, v)| (s.to_string(), serde_json::Value::Object(v)))
            .collect();
        json.insert(m.clone(), serde_json::Value::Object(steps));
    }
    files.push(put(
        "CURVES.json",
        &(serde_json::to_string_pretty(&json)? + "\n"),
    )?);

    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Learning curves: {} × {} tasks × {} seeds, {} env steps, greedy evaluation every {} steps ({} episodes)\n",
        methods.join(", "),
        spec.tasks.len(),
        spec.seeds.len(),
        spec.steps,
        opts.eval_every,
        spec.eval_episodes
    );
    let _ = writeln!(
        md,
        "Mean return over seeds with its 95 % bootstrap interval (over seeds, {} resamples) and the seed count; published points are means over their three seeds.\n",
        boot.reps
    );
    let mut stream = 0u64;
    let mut next = || {
        stream += 1;
        stream
    };
    // per task
    for task in &spec.tasks {
        let mut series = Vec::new();
        let steps: std::collections::BTreeSet<u64> = methods
            .iter()
            .filter_map(|m| table.get(m)?.get(task))
            .flat_map(|s| s.keys().copied())
            .collect();
        let _ = writeln!(md, "## {task}\n");
        let _ = writeln!(md, "| step | {} |", methods.join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(methods.len()));
        let mut cells: BTreeMap<(u64, String), String> = BTreeMap::new();
        for m in &methods {
            let mut pts: Vec<BandPoint> = Vec::new();
            if let Some(by_step) = table.get(m).and_then(|t| t.get(task)) {
                for (&step, v) in by_step {
                    let vals: Vec<f64> = v.iter().map(|p| p.1).collect();
                    let sm = ScoreMatrix::new([(task.clone(), vals.clone())])?;
                    let ci = boot.aggregates(&sm, &[Aggregate::Mean], next())?[0];
                    pts.push((step as f64, ci.point, ci.lo, ci.hi));
                    cells.insert(
                        (step, m.clone()),
                        format!("{} ({})", fmt_ci(&ci), vals.len()),
                    );
                }
            }
            series.push((m.clone(), pts));
        }
        for step in &steps {
            let row: Vec<String> = methods
                .iter()
                .map(|m| {
                    cells
                        .get(&(*step, m.clone()))
                        .cloned()
                        .unwrap_or("–".into())
                })
                .collect();
            let _ = writeln!(md, "| {step} | {} |", row.join(" | "));
        }
        let mut markers = Vec::new();
        let in_range = |s: &u64| *s >= opts.eval_every && *s <= spec.steps;
        if let Some(p) = published
            .get(task)
            .filter(|p| p.values().any(|b| b.keys().any(in_range)))
        {
            let _ = writeln!(
                md,
                "\nPublished (TD-MPC2 repository, `docs/results/published/`):\n"
            );
            let _ = writeln!(md, "| method | step | mean | seeds |");
            let _ = writeln!(md, "|---|---|---|---|");
            for (pm, by_step) in p {
                let pts: Vec<(f64, f64)> = by_step
                    .iter()
                    .filter(|(s, _)| in_range(s))
                    .map(|(s, v)| (*s as f64, mean_of(v)))
                    .collect();
                for (s, v) in by_step.iter().filter(|(s, _)| in_range(s)) {
                    let vs: Vec<String> = v.iter().map(|x| format!("{x:.1}")).collect();
                    let _ = writeln!(
                        md,
                        "| {pm} | {s} | {:.1} | {} |",
                        mean_of(v),
                        vs.join(" / ")
                    );
                }
                markers.push((format!("{pm} (published)"), pts));
            }
        }
        let _ = writeln!(md);
        let fig = BandFigure {
            title: format!("{task}: greedy return"),
            x_label: "env steps".into(),
            y_label: "return".into(),
            series,
            markers,
        };
        files.extend(save_bands(
            &fig,
            &dir.join(format!("curve-{}", task_dir(task))),
        )?);
    }

    // the aggregate curve: IQM of normalised scores over tasks × seeds
    let all_steps: std::collections::BTreeSet<u64> = table
        .values()
        .flat_map(|t| t.values())
        .flat_map(|s| s.keys().copied())
        .collect();
    let mut series = Vec::new();
    for m in &methods {
        let mut pts = Vec::new();
        for &step in &all_steps {
            if let Some(sm) = matrix_at(&table, m, &spec.tasks, step, true) {
                let ci = boot.aggregates(&sm, &[Aggregate::Iqm], next())?[0];
                pts.push((step as f64, ci.point, ci.lo, ci.hi));
            }
        }
        series.push((m.clone(), pts));
    }
    let fig = BandFigure {
        title: "IQM over tasks and seeds (DMC return ÷ 1000)".into(),
        x_label: "env steps".into(),
        y_label: "IQM normalised return".into(),
        series,
        markers: Vec::new(),
    };
    files.extend(save_bands(&fig, &dir.join("curve-iqm"))?);

    // the last step every method reached on every task
    let common = all_steps.iter().rev().copied().find(|&s| {
        methods
            .iter()
            .all(|m| matrix_at(&table, m, &spec.tasks, s, true).is_some())
    });
    let mut scores = ScoreSet::new();
    if let Some(step) = common {
        for m in &methods {
            if let Some(sm) = matrix_at(&table, m, &spec.tasks, step, true) {
                scores.insert(m.clone(), sm);
            }
        }
        let _ = writeln!(
            md,
            "## At {step} env steps (the last evaluation every method reached on every task)\n"
        );
        let _ = writeln!(md, "| method | seeds | IQM | mean |");
        let _ = writeln!(md, "|---|---|---|---|");
        for m in &methods {
            let Ok(sm) = scores.get(m) else { continue };
            let ci = boot.aggregates(sm, &[Aggregate::Iqm, Aggregate::Mean], next())?;
            let _ = writeln!(
                md,
                "| {m} | {} | {:.3} [{:.3}, {:.3}] | {:.3} [{:.3}, {:.3}] |",
                sm.num_runs(),
                ci[0].point,
                ci[0].lo,
                ci[0].hi,
                ci[1].point,
                ci[1].lo,
                ci[1].hi
            );
        }
        let _ = writeln!(md);
        if let Some(first) = methods.first() {
            let _ = writeln!(
                md,
                "Probability of improvement P({first} > X), 95 % stratified-bootstrap interval; \"claim\" where the interval's lower end is above 0.5 and both methods have at least {MIN_CLAIM_SEEDS} seeds.\n"
            );
            let _ = writeln!(md, "| X | tasks | PI | claim |");
            let _ = writeln!(md, "|---|---|---|---|");
            for other in methods.iter().skip(1) {
                let (Ok(x), Ok(y)) = (scores.get(first), scores.get(other)) else {
                    continue;
                };
                let mut rows = Vec::new();
                for t in &spec.tasks {
                    let one = |s: &ScoreMatrix| {
                        let i = s.task_names().iter().position(|n| n == t)?;
                        ScoreMatrix::new([(t.clone(), s.task(i).to_vec())]).ok()
                    };
                    if let (Some(a), Some(b)) = (one(x), one(y)) {
                        rows.push((t.clone(), boot.probability_of_improvement(&a, &b)?));
                    }
                }
                rows.push(("all".into(), boot.probability_of_improvement(x, y)?));
                let enough = x.num_runs().min(y.num_runs()) >= MIN_CLAIM_SEEDS;
                for (t, ci) in rows {
                    pi_row(&mut md, other, &t, &ci, enough);
                }
            }
            let _ = writeln!(md);
        }
        let _ = writeln!(md, "### Targets\n");
        for (t, p) in published {
            if let (Some(girl), Some(d3)) = (
                table
                    .get("GIRL")
                    .and_then(|x| x.get(t))
                    .and_then(|x| x.get(&step)),
                p.get("DreamerV3").and_then(|x| x.get(&step)),
            ) {
                let g = mean_of(&girl.iter().map(|p| p.1).collect::<Vec<_>>());
                let _ = writeln!(
                    md,
                    "- {t} at {step}: GIRL {g:.1} vs DreamerV3 published {:.1}: {}",
                    mean_of(d3),
                    if g >= mean_of(d3) { "met" } else { "not met" }
                );
            }
        }
        if let (Some(g), Some(s)) = (table.get("GIRL"), table.get("SAC")) {
            for t in &spec.tasks {
                let (Some(g), Some(s)) = (g.get(t), s.get(t)) else {
                    continue;
                };
                let behind: Vec<u64> = g
                    .iter()
                    .filter(|(step, _)| **step >= 2 * opts.eval_every)
                    .filter_map(|(step, v)| {
                        let sv = s.get(step)?;
                        let gm = mean_of(&v.iter().map(|p| p.1).collect::<Vec<_>>());
                        let sm = mean_of(&sv.iter().map(|p| p.1).collect::<Vec<_>>());
                        (gm <= sm).then_some(*step)
                    })
                    .collect();
                let _ = writeln!(
                    md,
                    "- {t}: GIRL above SAC at every evaluation from {}: {}",
                    2 * opts.eval_every,
                    if behind.is_empty() {
                        "met".to_string()
                    } else {
                        format!("not met at {behind:?}")
                    }
                );
            }
        }
        let _ = writeln!(md);
    }
    write_final_evals(&mut md, &boot, &mut next, spec, &methods, runs)?;
    files.push(put(
        "SCORES.json",
        &(serde_json::to_string_pretty(&scores.to_json())? + "\n"),
    )?);
    let _ = writeln!(md, "## Runs\n");
    let _ = writeln!(
        md,
        "| method | task | seed | env steps | finished | wall (s, all sessions) | env steps/s |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    let mut sorted: Vec<&RunCurve> = runs.iter().collect();
    sorted.sort_by(|a, b| (&a.method, &a.task, a.seed).cmp(&(&b.method, &b.task, b.seed)));
    for r in sorted {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} / {} | {} | {:.0} | {:.1} |",
            r.method,
            r.task,
            r.seed,
            r.env_steps,
            spec.steps,
            if r.finished { "yes" } else { "no" },
            r.wall_s,
            r.env_steps as f64 / r.wall_s.max(1e-9)
        );
    }
    files.push(put("table.md", &md)?);
    files.extend(write_learner(spec, runs, &dir.join("learner"))?);
    print!("{md}");
    Ok(files)
}

/// One row of a PI table: P(first > `other`) on `tasks` and whether it is a claim (`enough`
/// seeds and the interval's lower end above 0.5).
fn pi_row(md: &mut String, other: &str, tasks: &str, ci: &Interval, enough: bool) {
    let claim = match (enough, ci.lo > 0.5) {
        (false, _) => "too few seeds",
        (true, true) => "yes",
        (true, false) => "no",
    };
    let _ = writeln!(
        md,
        "| {other} | {tasks} | {:.2} [{:.2}, {:.2}] | {claim} |",
        ci.point, ci.lo, ci.hi
    );
}

/// The section on the finished runs' final policies over more episodes ([`FinalEval`]): per
/// task each method's mean over the seeds that have one, with its interval over seeds, and
/// P(first method > X) per task and over the tasks (on the seeds with one on every task).
/// Nothing where no run has one.
fn write_final_evals(
    md: &mut String,
    boot: &Bootstrap,
    next: &mut impl FnMut() -> u64,
    spec: &GridSpec,
    methods: &[String],
    runs: &[RunCurve],
) -> Result<()> {
    let mut finals = Table::new();
    let mut episodes = std::collections::BTreeSet::new();
    for r in runs {
        if let Some(f) = r.final_eval {
            episodes.insert(f.episodes);
            finals
                .entry(r.method.clone())
                .or_default()
                .entry(r.task.clone())
                .or_default()
                .entry(spec.steps)
                .or_default()
                .push((r.seed, f.mean));
        }
    }
    if finals.is_empty() {
        return Ok(());
    }
    let n: Vec<String> = episodes.iter().map(ToString::to_string).collect();
    let _ = writeln!(
        md,
        "## Final policies over {} held-out episodes (`final-eval.json`)
",
        n.join(" / ")
    );
    let _ = writeln!(
        md,
        "Each finished run's last policy on the first held-out episode seeds of the protocol (the first {} are its last evaluation above): mean return over the seeds that have one, 95 % bootstrap interval over seeds, the seed count.\n",
        spec.eval_episodes
    );
    let _ = writeln!(md, "| task | {} |", methods.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(methods.len()));
    let one = |m: &str, t: &str, norm: bool| -> Option<ScoreMatrix> {
        let pts = finals.get(m)?.get(t)?.get(&spec.steps)?;
        let mut pts = pts.clone();
        pts.sort_by_key(|p| p.0);
        let v = pts
            .iter()
            .map(|p| if norm { normalise(t, p.1) } else { p.1 })
            .collect();
        ScoreMatrix::new([(t.to_string(), v)]).ok()
    };
    for t in &spec.tasks {
        let mut row = Vec::new();
        for m in methods {
            row.push(match one(m, t, false) {
                Some(sm) => {
                    let ci = boot.aggregates(&sm, &[Aggregate::Mean], next())?[0];
                    format!("{} ({})", fmt_ci(&ci), sm.num_runs())
                }
                None => "–".into(),
            });
        }
        let _ = writeln!(md, "| {t} | {} |", row.join(" | "));
    }
    let _ = writeln!(md);
    let Some(first) = methods.first() else {
        return Ok(());
    };
    let _ = writeln!(
        md,
        "P({first} > X) on the final policies; \"claim\" as above (lower end above 0.5, at least {MIN_CLAIM_SEEDS} seeds each).\n"
    );
    let _ = writeln!(md, "| X | tasks | PI | claim |");
    let _ = writeln!(md, "|---|---|---|---|");
    for other in methods.iter().skip(1) {
        let mut rows = Vec::new();
        for t in &spec.tasks {
            if let (Some(a), Some(b)) = (one(first, t, true), one(other, t, true)) {
                let enough = a.num_runs().min(b.num_runs()) >= MIN_CLAIM_SEEDS;
                rows.push((t.clone(), boot.probability_of_improvement(&a, &b)?, enough));
            }
        }
        if let (Some(a), Some(b)) = (
            matrix_at(&finals, first, &spec.tasks, spec.steps, true),
            matrix_at(&finals, other, &spec.tasks, spec.steps, true),
        ) {
            let enough = a.num_runs().min(b.num_runs()) >= MIN_CLAIM_SEEDS;
            rows.push((
                "all".into(),
                boot.probability_of_improvement(&a, &b)?,
                enough,
            ));
        }
        for (t, ci, enough) in rows {
            pi_row(md, other, &t, &ci, enough);
        }
    }
    let _ = writeln!(md);
    Ok(())
}

/// The training metrics drawn per task in `curves/learner/` (the learner's side of a curve):
/// `(metrics.jsonl key, axis label)`; `value_error` is `imag_value − imag_return`.
pub const LEARNER_METRICS: [(&str, &str); 9] = [
    ("wm_total", "world-model loss"),
    ("wm_reward", "reward loss"),
    ("imag_entropy", "actor entropy (imagined)"),
    ("critic_loss", "critic loss"),
    ("value_error", "value − λ-return (imagined)"),
    ("return_scale", "return-normalisation scale"),
    ("beta", "β (trust region)"),
    ("delta", "δ (trust region, above the free nats)"),
    ("drift", "drift Δ"),
];

/// Per task and metric of [`LEARNER_METRICS`]: each method's mean over seeds in bins of a tenth
/// of the evaluation interval, with the seeds' range as the band, from what [`collect`] read of
/// the grid runs' `metrics.jsonl` (train lines). Metrics a method does not log are left out.
pub fn write_learner(spec: &GridSpec, runs: &[RunCurve], dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = Vec::new();
    for task in &spec.tasks {
        // metric -> method -> bin -> per-seed means
        let mut by: BTreeMap<&str, BTreeMap<String, BTreeMap<u64, Vec<f64>>>> = BTreeMap::new();
        for r in runs.iter().filter(|r| &r.task == task) {
            for (key, bins) in &r.learner {
                let dst = by
                    .entry(key)
                    .or_default()
                    .entry(r.method.clone())
                    .or_default();
                for (&at, &v) in bins {
                    dst.entry(at).or_default().push(v);
                }
            }
        }
        for (key, label) in LEARNER_METRICS {
            let Some(methods) = by.get(key) else { continue };
            // in the grid's method order, the colours of the return curves
            let series = spec
                .methods
                .iter()
                .filter_map(|m| methods.get_key_value(m.name()))
                .map(|(m, bins)| {
                    let pts = bins
                        .iter()
                        .map(|(at, v)| {
                            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
                            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                            (*at as f64, mean_of(v), lo, hi)
                        })
                        .collect();
                    (m.clone(), pts)
                })
                .collect();
            let fig = BandFigure {
                title: format!("{task}: {label} (mean over seeds, their range)"),
                x_label: "env steps".into(),
                y_label: label.into(),
                series,
                markers: Vec::new(),
            };
            files.extend(save_bands(
                &fig,
                &dir.join(format!("{}-{key}", task_dir(task))),
            )?);
        }
    }
    Ok(files)
}
