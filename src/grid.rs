//! Experiment grids (sec:experiments): methods × tasks × seeds of trainer runs, each run's final
//! score and DFM curve, and the reports girl-eval makes of them — `SCORES.json`, tab:dmc_main-
//! and tab:ablations-style tables with bootstrap intervals, and the DFM-vs-horizon figure.
//!
//! A grid lives in one directory: `grid.json` (the [`GridSpec`]), `runs/METHOD/TASK/seed-S/`
//! (a trainer run each, resumable) with its `result.json` once finished, and the report files.
//! Running the same grid again skips finished cells and resumes unfinished ones; `shard` splits
//! the cells over processes (cell `i` goes to shard `i mod n`), which share nothing but the
//! directory.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use girl_envs::EnvOptions;
use girl_eval::drift::dfm_curves;
use girl_eval::normalize::{canonical_task, NormalizationTable, TaskReference};
use girl_eval::report::{aggregate_set, write_report, ReportOptions};
use girl_eval::{Aggregate, Bootstrap, Interval, ScoreMatrix, ScoreSet};
use girl_traits::Error as TraitsError;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::fsio::{atomic_write, read};
use crate::presets::{Preset, Size};
use crate::trainer::{RunConfig, Trainer};
use crate::{Error, Result};

/// What a grid runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Methods (presets), in table order; the first is the reference of the PI column.
    pub methods: Vec<Preset>,
    /// Env ids.
    pub tasks: Vec<String>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Model size.
    pub size: Size,
    /// Env steps per run.
    pub steps: u64,
    /// Random-action steps before learning (`None`: the size's default).
    pub prefill: Option<u64>,
    /// Env options for every task.
    pub env_options: EnvOptions,
    /// DINOv2 weights for the pixel-grounded presets.
    pub dinov2: Option<PathBuf>,
    /// Evaluation episodes per run at the end.
    pub eval_episodes: usize,
    /// Horizons L of the DFM curve, measured on held-out episodes at the end.
    pub dfm_horizons: Vec<usize>,
    /// Held-out episodes per run for the DFM curve.
    pub dfm_episodes: usize,
    /// `PATH=VALUE` overrides of every run's configuration ([`RunConfig::with_overrides`]).
    pub overrides: Vec<String>,
}

/// One run of a grid.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cell {
    /// The method.
    pub method: Preset,
    /// The env id.
    pub task: String,
    /// The seed.
    pub seed: u64,
}

/// What a finished run left: `runs/METHOD/TASK/seed-S/result.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// The method's table name (`GIRL`, `GIRL-NoGround`, …).
    pub method: String,
    /// The env id.
    pub task: String,
    /// The seed.
    pub seed: u64,
    /// Env steps trained.
    pub env_steps: u64,
    /// Wall-clock seconds of the call that finished the run (a resumed run counts only the
    /// last part).
    pub wall_s: f64,
    /// Mean return of the final evaluation episodes (policy mode).
    pub final_return: f64,
    /// Success rate of those episodes, for envs that report success.
    pub success_rate: Option<f64>,
    /// DFM(L) on held-out episodes, by L.
    pub dfm: BTreeMap<usize, f64>,
}

impl GridSpec {
    /// Rejects empty grids and nonsense settings.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: &str| -> Result<()> { Err(TraitsError::invalid("grid", why).into()) };
        if self.methods.is_empty() || self.tasks.is_empty() || self.seeds.is_empty() {
            return bad("needs at least one method, one task and one seed");
        }
        if self.eval_episodes == 0 || self.dfm_episodes == 0 {
            return bad("eval_episodes and dfm_episodes must be ≥ 1");
        }
        if self.dfm_horizons.is_empty() || self.dfm_horizons.contains(&0) {
            return bad("dfm_horizons must be non-empty horizons ≥ 1");
        }
        let mut names: Vec<&str> = self.methods.iter().map(|m| m.name()).collect();
        names.sort_unstable();
        names.dedup();
        if names.len() != self.methods.len() {
            return bad("a method is listed twice");
        }
        Ok(())
    }

    /// Every cell, seed-major (all methods and tasks of seed 0 first, so that a grid stopped
    /// early has complete seeds).
    pub fn cells(&self) -> Vec<Cell> {
        let mut out = Vec::new();
        for &seed in &self.seeds {
            for task in &self.tasks {
                for &method in &self.methods {
                    out.push(Cell {
                        method,
                        task: task.clone(),
                        seed,
                    });
                }
            }
        }
        out
    }

    /// A cell's run directory under `out`.
    pub fn run_dir(&self, out: &Path, cell: &Cell) -> PathBuf {
        out.join("runs")
            .join(cell.method.name())
            .join(cell.task.replace(['/', ':'], "_"))
            .join(format!("seed-{}", cell.seed))
    }

    /// A cell's run configuration: the preset at the grid's size, steps and prefill, the
    /// final evaluation only, DFM measured to the longest horizon, then the overrides.
    pub fn config(&self, cell: &Cell) -> Result<RunConfig> {
        let mut cfg = RunConfig::new(
            &cell.task,
            self.env_options.clone(),
            cell.method,
            self.size,
            cell.seed,
            self.dinov2.clone(),
        )?;
        cfg.steps = self.steps;
        if let Some(p) = self.prefill {
            cfg.prefill = p;
        }
        cfg.eval_every = 0;
        cfg.eval_episodes = self.eval_episodes;
        cfg.dfm_horizon = self.dfm_horizons.iter().copied().max().unwrap_or(1);
        cfg.with_overrides(&self.overrides)
    }

    /// Saves the spec as `out/grid.json`, or checks it against the one saved there: a grid
    /// directory holds one grid.
    pub fn save_or_check(&self, out: &Path) -> Result<()> {
        self.validate()?;
        let path = out.join("grid.json");
        if path.exists() {
            let saved: GridSpec = serde_json::from_slice(&read(&path)?)
                .map_err(|e| Error::corrupt(&path, e.to_string()))?;
            if &saved != self {
                return Err(Error::corrupt(
                    &path,
                    "a different grid lives here: use another --out, or the same settings",
                ));
            }
            return Ok(());
        }
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        let json = serde_json::to_vec_pretty(self).map_err(|e| TraitsError::external("grid", e))?;
        atomic_write(&path, &json)
    }

    /// Loads `out/grid.json`.
    pub fn load(out: &Path) -> Result<Self> {
        let path = out.join("grid.json");
        serde_json::from_slice(&read(&path)?).map_err(|e| Error::corrupt(&path, e.to_string()))
    }
}

fn result_path(run_dir: &Path) -> PathBuf {
    run_dir.join("result.json")
}

fn load_result(path: &Path) -> Result<CellResult> {
    serde_json::from_slice(&read(path)?).map_err(|e| Error::corrupt(path, e.to_string()))
}

/// Runs (or resumes) one cell and writes its `result.json` atomically; a finished cell is read
/// back instead.
pub fn run_cell(spec: &GridSpec, out: &Path, cell: &Cell, quiet: bool) -> Result<CellResult> {
    let dir = spec.run_dir(out, cell);
    let rpath = result_path(&dir);
    if rpath.exists() {
        return load_result(&rpath);
    }
    let started = Instant::now();
    let mut t = Trainer::open(&dir, spec.config(cell)?)?;
    if quiet {
        t = t.quiet();
    }
    let summary = t.run()?;
    let eval = if summary.last_eval.contains_key("eval_return") {
        summary.last_eval
    } else {
        t.evaluate(spec.eval_episodes)?
    };
    let dfm = t.dfm_curve(&spec.dfm_horizons, spec.dfm_episodes)?;
    let result = CellResult {
        method: cell.method.name().to_string(),
        task: cell.task.clone(),
        seed: cell.seed,
        env_steps: summary.env_steps,
        wall_s: started.elapsed().as_secs_f64(),
        final_return: eval["eval_return"],
        success_rate: eval.get("success_rate").copied(),
        dfm,
    };
    let json = serde_json::to_vec_pretty(&result).map_err(|e| TraitsError::external("grid", e))?;
    atomic_write(&rpath, &json)?;
    Ok(result)
}

/// Runs shard `shard.0` of `shard.1` of the grid (all of it for `(0, 1)`), cell by cell.
pub fn run(
    spec: &GridSpec,
    out: &Path,
    shard: (usize, usize),
    quiet: bool,
) -> Result<Vec<CellResult>> {
    let (i, n) = shard;
    if n == 0 || i >= n {
        return Err(TraitsError::invalid("shard", format!("{i}/{n}: need 0 ≤ i < n")).into());
    }
    spec.save_or_check(out)?;
    let cells: Vec<Cell> = spec
        .cells()
        .into_iter()
        .enumerate()
        .filter(|(k, _)| k % n == i)
        .map(|(_, c)| c)
        .collect();
    let mut results = Vec::with_capacity(cells.len());
    for (k, cell) in cells.iter().enumerate() {
        if !quiet {
            eprintln!(
                "[{}/{}] {} on {} seed {}",
                k + 1,
                cells.len(),
                cell.method.name(),
                cell.task,
                cell.seed
            );
        }
        results.push(run_cell(spec, out, cell, quiet)?);
    }
    Ok(results)
}

/// The mean return of uniform random actions over `episodes` episodes (reset seeds
/// `1000 + e`, action stream seeded by `seed`).
pub fn random_return(task: &str, opts: &EnvOptions, episodes: u64, seed: u64) -> Result<f64> {
    let mut env = girl_envs::make(task, opts)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut total = 0.0;
    for ep in 0..episodes {
        env.reset(Some(1000 + ep))?;
        loop {
            let a = env.action_space().sample(&mut rng);
            let s = env.step(&a)?;
            total += s.reward;
            if s.done() {
                break;
            }
        }
    }
    Ok(total / episodes.max(1) as f64)
}

/// The best return of a native task, from its reward's range (docs/girl-envs.md): the
/// episode length for rewards in [0, 1] per step, 0 for the reacher's negative distance.
fn native_reference(task: &str, opts: &EnvOptions) -> Result<Option<(f64, String)>> {
    if !task.starts_with("native/") {
        return Ok(None);
    }
    if task == "native/reacher" {
        return Ok(Some((
            0.0,
            "0: the reward −‖tip − target‖ − 0.01‖a‖² is ≤ 0 per step".into(),
        )));
    }
    let env = girl_envs::make(task, opts)?;
    let len = env.max_episode_steps().unwrap_or(1000);
    Ok(Some((
        len as f64,
        format!("{len}: rewards in [0, 1] per step over {len} steps"),
    )))
}

/// The name of a bridge task in the paper's normalisation table (`dmc/acrobot-swingup_sparse`
/// → `acrobot-sparse`, `mt10/push-v3` → `push`, `adroit/door` → `door`); `None` for others.
fn paper_name(task: &str) -> Option<String> {
    let (suite, name) = task.split_once('/')?;
    let name = canonical_task(name);
    match suite {
        "dmc" if name == "acrobot-swingup-sparse" => Some("acrobot-sparse".into()),
        "dmc" | "adroit" => Some(name),
        "mt10" => Some(name.trim_end_matches("-v3").to_string()),
        _ => None,
    }
}

/// A run's score: the success rate for Meta-World (the MT10 protocol), the final return
/// elsewhere.
pub fn score_of(r: &CellResult) -> f64 {
    if r.task.starts_with("mt10/") {
        r.success_rate.unwrap_or(f64::NAN)
    } else {
        r.final_return
    }
}

/// The normalisation of every task of the grid: the paper's table (DMC, Adroit, MT10) where it
/// has the task; for native tasks the measured random policy and the reward's best return; for
/// other tasks the measured random policy and the best final return seen in the grid (said so
/// in the table's sources).
pub fn normalisation(
    spec: &GridSpec,
    results: &[CellResult],
    random_episodes: u64,
) -> Result<NormalizationTable> {
    let paper = NormalizationTable::paper();
    let mut table = NormalizationTable::new();
    for task in &spec.tasks {
        // every Meta-World entry of the paper's table is the same success-rate scale (0 to
        // 1); MT10 tasks the table does not list (drawer-open, window-close, ...) get it too
        let entry = paper_name(task)
            .and_then(|n| paper.get(&n).ok())
            .or_else(|| {
                task.starts_with("mt10/")
                    .then(|| paper.get("reach").ok())
                    .flatten()
            });
        if let Some(r) = entry {
            table.insert(task, r.clone());
            continue;
        }
        let random = random_return(task, &spec.env_options, random_episodes, 99)?;
        let random_source = format!("measured: uniform random actions, {random_episodes} episodes");
        let (reference, reference_source) = match native_reference(task, &spec.env_options)? {
            Some(r) => r,
            None => {
                let best = results
                    .iter()
                    .filter(|r| &r.task == task)
                    .map(score_of)
                    .fold(f64::NEG_INFINITY, f64::max);
                if !best.is_finite() || best <= random {
                    return Err(TraitsError::invalid(
                        format!("normalisation of {task}"),
                        "no published reference and no run above the random policy",
                    )
                    .into());
                }
                (
                    best,
                    "the best final return in this grid (no published reference)".into(),
                )
            }
        };
        table.insert(
            task,
            TaskReference {
                suite: task.split('/').next().unwrap_or("").to_string(),
                random,
                reference,
                random_source,
                reference_source,
            },
        );
    }
    Ok(table)
}

/// What [`report`] wrote.
#[derive(Clone, Debug)]
pub struct GridReport {
    /// Cells with a result, of all cells.
    pub done: (usize, usize),
    /// `table.md`'s text.
    pub markdown: String,
    /// Every file written.
    pub files: Vec<PathBuf>,
}

fn fmt_ci(ci: &Interval) -> String {
    format!("{:.3} [{:.3}, {:.3}]", ci.point, ci.lo, ci.hi)
}

/// Reads every finished cell of the grid in `out` and writes, in `out`:
/// `SCORES.json` (normalised final scores ([`score_of`]), `{METHOD: {TASK: [per seed]}}`,
/// girl-eval's layout), `RAW_SCORES.json` (the scores before normalisation), `DFM.json` (`{METHOD: {L: [per seed, mean over
/// tasks]}}`), `normalisation.md`, `table.md` (per-task scores, IQM and DFM(L_max) with 95 %
/// stratified-bootstrap intervals, PI against the first method) and, under `report/`,
/// girl-eval's full report with the DFM-vs-horizon figure (`report/dfm.svg`). Seeds are used
/// only where a method finished every task for them.
pub fn report(out: &Path, bootstrap: &Bootstrap) -> Result<GridReport> {
    let spec = GridSpec::load(out)?;
    let cells = spec.cells();
    let mut results = Vec::new();
    for c in &cells {
        let p = result_path(&spec.run_dir(out, c));
        if p.exists() {
            results.push(load_result(&p)?);
        }
    }
    let done = (results.len(), cells.len());
    if results.is_empty() {
        return Err(TraitsError::invalid("grid report", "no cell has finished yet").into());
    }
    let norm = normalisation(&spec, &results, 10)?;
    let get = |m: Preset, task: &str, seed: u64| {
        results
            .iter()
            .find(|r| r.method == m.name() && r.task == task && r.seed == seed)
    };
    // per method: the seeds with every task finished
    let mut scores = ScoreSet::new();
    let mut raw = ScoreSet::new();
    let mut dfm = ScoreSet::new();
    let lmax = spec.dfm_horizons.iter().copied().max().unwrap_or(1);
    let mut dfm_lmax = ScoreSet::new();
    for &m in &spec.methods {
        let seeds: Vec<u64> = spec
            .seeds
            .iter()
            .copied()
            .filter(|&s| spec.tasks.iter().all(|t| get(m, t, s).is_some()))
            .collect();
        if seeds.is_empty() {
            continue;
        }
        let rows = |f: &dyn Fn(&CellResult) -> f64| -> Vec<(String, Vec<f64>)> {
            spec.tasks
                .iter()
                .map(|t| {
                    let v = seeds.iter().filter_map(|&s| get(m, t, s)).map(f).collect();
                    (t.clone(), v)
                })
                .collect()
        };
        raw.insert(m.name(), ScoreMatrix::new(rows(&score_of))?);
        let normed: Vec<(String, Vec<f64>)> = rows(&score_of)
            .into_iter()
            .map(|(t, v)| {
                let v = v
                    .into_iter()
                    .map(|x| norm.normalize(&t, x))
                    .collect::<girl_eval::Result<Vec<f64>>>()?;
                Ok((t, v))
            })
            .collect::<Result<_>>()?;
        scores.insert(m.name(), ScoreMatrix::new(normed)?);
        // DFM by horizon, each seed's value the mean over tasks
        let horizons: Vec<usize> = spec.dfm_horizons.clone();
        let by_l: Vec<(String, Vec<f64>)> = horizons
            .iter()
            .map(|&l| {
                let v = seeds
                    .iter()
                    .map(|&s| {
                        let per_task: Vec<f64> = spec
                            .tasks
                            .iter()
                            .filter_map(|t| get(m, t, s))
                            .filter_map(|r| dfm_at(&r.dfm, l))
                            .collect();
                        per_task.iter().sum::<f64>() / per_task.len().max(1) as f64
                    })
                    .collect();
                (l.to_string(), v)
            })
            .collect();
        dfm.insert(m.name(), ScoreMatrix::new(by_l)?);
        let at_lmax = rows(&|r| dfm_at(&r.dfm, lmax).unwrap_or(f64::NAN));
        if at_lmax.iter().all(|(_, v)| v.iter().all(|x| x.is_finite())) {
            dfm_lmax.insert(m.name(), ScoreMatrix::new(at_lmax)?);
        }
    }
    if scores.is_empty() {
        return Err(TraitsError::invalid(
            "grid report",
            "no method has finished every task for any seed yet",
        )
        .into());
    }
    let mut files = Vec::new();
    let mut put = |name: &str, text: String| -> Result<()> {
        let p = out.join(name);
        atomic_write(&p, text.as_bytes())?;
        files.push(p);
        Ok(())
    };
    put(
        "SCORES.json",
        serde_json::to_string_pretty(&scores.to_json()).unwrap_or_default() + "\n",
    )?;
    put(
        "RAW_SCORES.json",
        serde_json::to_string_pretty(&raw.to_json()).unwrap_or_default() + "\n",
    )?;
    put(
        "DFM.json",
        serde_json::to_string_pretty(&dfm.to_json()).unwrap_or_default() + "\n",
    )?;
    put("normalisation.md", norm.to_markdown())?;
    let markdown = tables(&spec, &scores, &raw, &dfm_lmax, lmax, bootstrap, done)?;
    put("table.md", markdown.clone())?;
    let curves = dfm_curves(&dfm, bootstrap)?;
    let opts = ReportOptions {
        bootstrap: bootstrap.clone(),
        drift: Some(curves),
        ..ReportOptions::default()
    };
    files.extend(write_report(&scores, &out.join("report"), &opts)?);
    Ok(GridReport {
        done,
        markdown,
        files,
    })
}

/// DFM(L) from a run's curve: the value at L, or at the longest measured horizon below it
/// (short episodes cap L).
fn dfm_at(curve: &BTreeMap<usize, f64>, l: usize) -> Option<f64> {
    curve.range(..=l).next_back().map(|(_, v)| *v)
}

fn tables(
    spec: &GridSpec,
    scores: &ScoreSet,
    raw: &ScoreSet,
    dfm_lmax: &ScoreSet,
    lmax: usize,
    bootstrap: &Bootstrap,
    done: (usize, usize),
) -> Result<String> {
    let names = scores.method_names();
    let ordered: Vec<&str> = spec
        .methods
        .iter()
        .map(|m| m.name())
        .filter(|n| names.iter().any(|x| x == n))
        .collect();
    let agg = aggregate_set(scores, &[Aggregate::Iqm, Aggregate::Mean], bootstrap)?;
    let dfm_agg = aggregate_set(dfm_lmax, &[Aggregate::Mean], bootstrap)?;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Grid: {} methods × {} tasks × {} seeds ({} of {} runs finished)\n",
        spec.methods.len(),
        spec.tasks.len(),
        spec.seeds.len(),
        done.0,
        done.1
    );
    let _ = writeln!(
        s,
        "{} env steps per run, size {:?}; scores normalised as in `normalisation.md`; \
         intervals: 95 % stratified bootstrap ({} resamples).\n",
        spec.steps, spec.size, bootstrap.reps
    );
    // per-task table (tab:dmc_main style)
    let _ = write!(
        s,
        "## Final normalised score per task (mean over seeds; raw return in brackets)\n\n| task |"
    );
    for n in &ordered {
        let _ = write!(s, " {n} |");
    }
    let _ = write!(s, "\n|---|");
    for _ in &ordered {
        let _ = write!(s, "---|");
    }
    s.push('\n');
    for (t, task) in spec.tasks.iter().enumerate() {
        let _ = write!(s, "| {task} |");
        for n in &ordered {
            let m = scores.get(n)?;
            let r = raw.get(n)?;
            let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
            let _ = write!(s, " {:.3} ({:.1}) |", mean(m.task(t)), mean(r.task(t)));
        }
        s.push('\n');
    }
    let seeds_used = |n: &str| scores.get(n).map(|m| m.num_runs()).unwrap_or(0);
    // aggregate table (tab:ablations style)
    let _ = writeln!(
        s,
        "\n## Aggregates\n\n| method | seeds | IQM | mean | DFM({lmax}) (mean over tasks) | P(first > method) |\n|---|---|---|---|---|---|"
    );
    let first = ordered.first().copied();
    for n in &ordered {
        let pi = match first {
            Some(f) if f != *n => {
                let (x, y) = (scores.get(f)?, scores.get(n)?);
                match bootstrap.probability_of_improvement(x, y) {
                    Ok(p) => fmt_ci(&p),
                    Err(e) => format!("n/a ({e})"),
                }
            }
            _ => "—".into(),
        };
        let a = &agg.methods[*n];
        let d = dfm_agg
            .methods
            .get(*n)
            .and_then(|d| d.get("mean"))
            .map_or_else(|| "n/a".into(), fmt_ci);
        let _ = writeln!(
            s,
            "| {n} | {} | {} | {} | {d} | {pi} |",
            seeds_used(n),
            fmt_ci(&a["iqm"]),
            fmt_ci(&a["mean"]),
        );
    }
    Ok(s)
}

/// Observations, as a flag.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ObsFlag {
    /// State vectors.
    State,
    /// Frames.
    Pixels,
    /// Both.
    Both,
}

impl From<ObsFlag> for girl_envs::ObsMode {
    fn from(o: ObsFlag) -> Self {
        match o {
            ObsFlag::State => Self::State,
            ObsFlag::Pixels => Self::Pixels,
            ObsFlag::Both => Self::StatePixels,
        }
    }
}

/// What an example's grid is when its flags are left out.
#[derive(Clone, Debug)]
pub struct GridDefaults {
    /// Methods.
    pub methods: Vec<Preset>,
    /// Tasks.
    pub tasks: Vec<String>,
    /// Observations.
    pub obs: ObsFlag,
    /// Env steps per run at the small size.
    pub steps: u64,
    /// Env steps per run with `--paper` (the paper's budget for the suite: 3·10⁶ for DMC and
    /// Adroit).
    pub paper_steps: u64,
    /// Output directory.
    pub out: PathBuf,
}

/// The flags of the grid examples (`ablations`, `dmc`, `adroit`).
#[derive(Clone, Debug, clap::Parser)]
pub struct GridArgs {
    /// Methods, comma-separated (default: the example's).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub methods: Vec<Preset>,
    /// Env ids, comma-separated (default: the example's).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Seeds 0..N (default 2; 10 with --paper).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// The paper's scale: paper sizes, the paper's env steps per run (3·10⁶ for DMC and
    /// Adroit), 10 seeds, 5·10⁴ bootstrap resamples.
    #[arg(long)]
    pub paper: bool,
    /// Env steps per run (default: the example's; the paper's budget with --paper).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Random-action steps before learning (default: the size's).
    #[arg(long)]
    pub prefill: Option<u64>,
    /// Observations (default: the example's).
    #[arg(long, value_enum)]
    pub obs: Option<ObsFlag>,
    /// DINOv2 weights (Hugging Face layout, config.json beside) for the pixel-grounded methods.
    #[arg(long)]
    pub dinov2_weights: Option<PathBuf>,
    /// Final evaluation episodes per run.
    #[arg(long, default_value_t = 5)]
    pub eval_episodes: usize,
    /// DFM horizons L, comma-separated (default 10,25,50,100; 50,…,1000 with --paper).
    #[arg(long, value_delimiter = ',')]
    pub dfm_horizons: Vec<usize>,
    /// Held-out episodes per run for the DFM curve.
    #[arg(long, default_value_t = 2)]
    pub dfm_episodes: usize,
    /// Override every run's configuration: PATH=VALUE (as `girl train --set`). Repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
    /// Run only shard I of N (`I/N`, cells k with k mod N = I): start one process per shard
    /// on the same --out, then `--report-only`.
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// Only (re)write the report from the finished runs.
    #[arg(long)]
    pub report_only: bool,
    /// Bootstrap resamples of the report's intervals (default 10⁴; the paper's 5·10⁴ with
    /// --paper).
    #[arg(long)]
    pub bootstrap_reps: Option<usize>,
    /// The grid's directory (default: the example's).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Hide the progress bars.
    #[arg(long)]
    pub quiet: bool,
}

impl GridArgs {
    /// The flags of this process, with `about` as the `--help` text's first line.
    pub fn parse_with_about(about: &'static str) -> Self {
        use clap::{CommandFactory, FromArgMatches};
        let matches = Self::command().about(about).get_matches();
        Self::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
    }

    /// Exits with 2 and the setup commands when the example `name` (which needs the gymnasium
    /// bridge) was built without the `gymnasium` feature.
    pub fn require_bridge(name: &str, suite: &str, extra: &str) {
        if !cfg!(feature = "gymnasium") {
            eprintln!(
                "{suite} runs through the gymnasium bridge. Set it up and build with it:\n\n    \
                 bash scripts/setup-python.sh\n    \
                 VIRTUAL_ENV=$PWD/.venv MUJOCO_GL=egl cargo run --release --features gymnasium --example {name}{extra}"
            );
            std::process::exit(2);
        }
    }

    /// The grid these flags describe over `d`.
    pub fn spec(&self, d: &GridDefaults) -> Result<GridSpec> {
        let paper = self.paper;
        let spec = GridSpec {
            methods: if self.methods.is_empty() {
                d.methods.clone()
            } else {
                self.methods.clone()
            },
            tasks: if self.tasks.is_empty() {
                d.tasks.clone()
            } else {
                self.tasks.clone()
            },
            seeds: (0..self.seeds.unwrap_or(if paper { 10 } else { 2 })).collect(),
            size: if paper { Size::Paper } else { Size::Small },
            steps: self
                .steps
                .unwrap_or(if paper { d.paper_steps } else { d.steps }),
            prefill: self.prefill,
            env_options: EnvOptions {
                obs: self.obs.unwrap_or(d.obs).into(),
                ..EnvOptions::default()
            },
            dinov2: self.dinov2_weights.clone(),
            eval_episodes: self.eval_episodes,
            dfm_horizons: if !self.dfm_horizons.is_empty() {
                self.dfm_horizons.clone()
            } else if paper {
                vec![50, 100, 250, 500, 750, 1000]
            } else {
                vec![10, 25, 50, 100]
            },
            dfm_episodes: self.dfm_episodes,
            overrides: self.set.clone(),
        };
        spec.validate()?;
        Ok(spec)
    }

    /// `(I, N)` from `--shard I/N`.
    pub fn shard(&self) -> Result<(usize, usize)> {
        let bad = || -> Error {
            TraitsError::invalid(
                "--shard",
                format!("`{}`: expected I/N with 0 ≤ I < N", self.shard),
            )
            .into()
        };
        let (i, n) = self.shard.split_once('/').ok_or_else(bad)?;
        let (i, n) = (
            i.trim().parse::<usize>().map_err(|_| bad())?,
            n.trim().parse::<usize>().map_err(|_| bad())?,
        );
        if n == 0 || i >= n {
            return Err(bad());
        }
        Ok((i, n))
    }

    /// Runs the grid (this process's shard, unless `--report-only`) and writes the report;
    /// prints the tables to stdout and the files to stderr.
    pub fn main(&self, d: &GridDefaults) -> Result<GridReport> {
        let spec = self.spec(d)?;
        let out = self.out.clone().unwrap_or_else(|| d.out.clone());
        if !self.report_only {
            run(&spec, &out, self.shard()?, self.quiet)?;
        } else {
            spec.save_or_check(&out)?;
        }
        let bootstrap = Bootstrap {
            reps: self
                .bootstrap_reps
                .unwrap_or(if self.paper { 50_000 } else { 10_000 }),
            seed: 0,
            ..Bootstrap::default()
        };
        let r = report(&out, &bootstrap)?;
        println!("{}", r.markdown);
        for f in &r.files {
            eprintln!("wrote {}", f.display());
        }
        Ok(r)
    }
}

#[cfg(test)]
mod tests;
