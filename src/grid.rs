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
use std::path::{Path, PathBuf};
use std::time::Instant;

use girl_envs::EnvOptions;
use girl_eval::normalise::{canonical_task, NormalisationTable, TaskReference};
use girl_traits::Error as TraitsError;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::fsio::{read_json, write_json};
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
            .join(task_dir(&cell.task))
            .join(format!("seed-{}", cell.seed))
    }

    /// Whether some method has finished every task of some seed under `out`: the seeds
    /// [`report`] aggregates (before that it has nothing to report).
    pub fn has_complete_seed(&self, out: &Path) -> bool {
        self.methods.iter().any(|&method| {
            self.seeds.iter().any(|&seed| {
                self.tasks.iter().all(|task| {
                    let cell = Cell {
                        method,
                        task: task.clone(),
                        seed,
                    };
                    self.run_dir(out, &cell).join("result.json").exists()
                })
            })
        })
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
    /// directory holds one grid's settings. Its axes (methods, tasks, seeds) may change: a cell's
    /// run directory and configuration depend only on the cell and the settings, so a grid
    /// grown by a seed or narrowed to some tasks resumes every run it keeps (each run's own
    /// `config.json` is still checked when it opens). Then `grid.json` is rewritten and a note
    /// names the change; any other difference is refused, naming the settings that differ.
    pub fn save_or_check(&self, out: &Path) -> Result<()> {
        self.validate()?;
        let path = out.join("grid.json");
        if path.exists() {
            let saved: GridSpec = read_json(&path)?;
            if &saved == self {
                return Ok(());
            }
            let settings = self.settings_differing_from(&saved);
            if !settings.is_empty() {
                return Err(Error::corrupt(
                    &path,
                    format!(
                        "a grid with other settings lives here ({} differ): use another --out, \
                         or the same settings",
                        settings.join(", ")
                    ),
                ));
            }
            eprintln!(
                "note: {} changes the grid's {}; the runs of the cells it keeps resume",
                path.display(),
                self.axes_differing_from(&saved).join(", ")
            );
            return write_json(&path, self);
        }
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        write_json(&path, self)
    }

    /// The settings (every field but the axes) on which `self` and `other` differ.
    fn settings_differing_from(&self, other: &GridSpec) -> Vec<&'static str> {
        // destructured whole, so that a new field must be placed on one side or the other
        let GridSpec {
            methods: _,
            tasks: _,
            seeds: _,
            size,
            steps,
            prefill,
            env_options,
            dinov2,
            eval_episodes,
            dfm_horizons,
            dfm_episodes,
            overrides,
        } = other;
        [
            ("size", self.size == *size),
            ("steps", self.steps == *steps),
            ("prefill", self.prefill == *prefill),
            ("env_options", self.env_options == *env_options),
            ("dinov2", self.dinov2 == *dinov2),
            ("eval_episodes", self.eval_episodes == *eval_episodes),
            ("dfm_horizons", self.dfm_horizons == *dfm_horizons),
            ("dfm_episodes", self.dfm_episodes == *dfm_episodes),
            ("overrides", self.overrides == *overrides),
        ]
        .into_iter()
        .filter_map(|(name, same)| (!same).then_some(name))
        .collect()
    }

    /// The axes on which `self` and `other` differ, each as `name [old] → [new]`.
    fn axes_differing_from(&self, other: &GridSpec) -> Vec<String> {
        fn names<T: std::fmt::Display>(xs: impl IntoIterator<Item = T>) -> String {
            xs.into_iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        }
        let mut out = Vec::new();
        if self.methods != other.methods {
            out.push(format!(
                "methods [{}] → [{}]",
                names(other.methods.iter().map(|m| m.name())),
                names(self.methods.iter().map(|m| m.name()))
            ));
        }
        if self.tasks != other.tasks {
            out.push(format!(
                "tasks [{}] → [{}]",
                names(&other.tasks),
                names(&self.tasks)
            ));
        }
        if self.seeds != other.seeds {
            out.push(format!(
                "seeds [{}] → [{}]",
                names(&other.seeds),
                names(&self.seeds)
            ));
        }
        out
    }

    /// Loads `out/grid.json`.
    pub fn load(out: &Path) -> Result<Self> {
        read_json(&out.join("grid.json"))
    }
}

fn result_path(run_dir: &Path) -> PathBuf {
    run_dir.join("result.json")
}

fn load_result(path: &Path) -> Result<CellResult> {
    read_json(path)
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
    let t = Trainer::open(&dir, spec.config(cell)?)?;
    finish_cell(spec, cell, t, &rpath, started, quiet)
}

/// Trains the cell that `t` holds open (and locked) to its end, evaluates it and writes
/// `rpath`. A cell that another runner finished between [`run_cell`]'s first look and the lock
/// that [`Trainer::open`] took keeps that runner's result: the check is repeated under the lock,
/// since a second pass would overwrite the first one's wall time with its own few seconds.
fn finish_cell(
    spec: &GridSpec,
    cell: &Cell,
    mut t: Trainer,
    rpath: &Path,
    started: Instant,
    quiet: bool,
) -> Result<CellResult> {
    if rpath.exists() {
        return load_result(rpath);
    }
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
    write_json(rpath, &result)?;
    Ok(result)
}

/// A cell that failed: its error, as `failed.json` in its run directory records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellFailure {
    /// The method (preset name).
    pub method: String,
    /// The task id.
    pub task: String,
    /// The seed.
    pub seed: u64,
    /// The error, as displayed.
    pub error: String,
}

/// A task id as a folder name (`dmc/cheetah-run` → `dmc_cheetah-run`), as run directories and
/// the figures of a task name it.
pub fn task_dir(task: &str) -> String {
    task.replace(['/', ':'], "_")
}

/// Whether item `k` of a fixed deal belongs to shard `shard.0` of `shard.1` (round robin): the
/// grid's cells, then whatever a caller deals after them (peer runs), continuing the count.
pub fn in_shard(k: usize, shard: (usize, usize)) -> bool {
    k % shard.1 == shard.0
}

/// What a shard ran: the finished cells and the failed ones.
#[derive(Clone, Debug, Default)]
pub struct ShardOutcome {
    /// Every finished cell of the shard (run now or read back).
    pub results: Vec<CellResult>,
    /// The cells that failed, in order; the shard went on past each.
    pub failures: Vec<CellFailure>,
}

fn failure_path(run_dir: &Path) -> PathBuf {
    run_dir.join("failed.json")
}

/// The failures recorded under `out` for `spec`'s cells.
pub fn failures(spec: &GridSpec, out: &Path) -> Result<Vec<CellFailure>> {
    let mut v = Vec::new();
    for c in spec.cells() {
        let p = failure_path(&spec.run_dir(out, &c));
        if p.exists() {
            v.push(read_json(&p)?);
        }
    }
    Ok(v)
}

/// Runs shard `shard.0` of `shard.1` of the grid (all of it for `(0, 1)`), cell by cell. A cell
/// that fails is recorded as failed (`failed.json` in its run directory, with the error) and
/// the shard goes on to the next; running the shard again retries it. A cell whose directory
/// another process holds ([`Error::Locked`]: an overlapping shard) stops the shard at once, and
/// so does a stop request ([`Error::Interrupted`], after the cell's checkpoint).
pub fn run(
    spec: &GridSpec,
    out: &Path,
    shard: (usize, usize),
    quiet: bool,
) -> Result<ShardOutcome> {
    let (i, n) = shard;
    if n == 0 || i >= n {
        return Err(TraitsError::invalid("shard", format!("{i}/{n}: need 0 ≤ i < n")).into());
    }
    let cells: Vec<Cell> = spec
        .cells()
        .into_iter()
        .enumerate()
        .filter(|&(k, _)| in_shard(k, (i, n)))
        .map(|(_, c)| c)
        .collect();
    run_cells(spec, out, &cells, quiet, false)
}

/// Runs every cell of the grid that no other process holds, in [`GridSpec::cells`] order:
/// start as many processes as cores on the same `out` and they share the grid out between them
/// as they go (each takes the next cell that is neither finished nor locked), so uneven cells
/// (a slower method) do not leave a core idle as a fixed deal would. A cell that fails is
/// recorded as in [`run`] and not tried again by this call; a stop request ends it.
pub fn run_shared(spec: &GridSpec, out: &Path, quiet: bool) -> Result<ShardOutcome> {
    run_shared_where(spec, out, quiet, |_| true)
}

/// [`run_shared`] over the cells `keep` accepts (one seed at a time, say, so that a caller can
/// run something else per seed between them).
pub fn run_shared_where(
    spec: &GridSpec,
    out: &Path,
    quiet: bool,
    keep: impl Fn(&Cell) -> bool,
) -> Result<ShardOutcome> {
    let cells: Vec<Cell> = spec.cells().into_iter().filter(|c| keep(c)).collect();
    run_cells(spec, out, &cells, quiet, true)
}

fn run_cells(
    spec: &GridSpec,
    out: &Path,
    cells: &[Cell],
    quiet: bool,
    shared: bool,
) -> Result<ShardOutcome> {
    spec.save_or_check(out)?;
    let started = std::time::SystemTime::now();
    let mut outcome = ShardOutcome::default();
    for (k, cell) in cells.iter().enumerate() {
        let dir = spec.run_dir(out, cell);
        let fpath = failure_path(&dir);
        if shared {
            if result_path(&dir).exists() {
                continue;
            }
            // failed in this pass (by another process of it): not retried until the next
            let failed_now = std::fs::metadata(&fpath)
                .and_then(|m| m.modified())
                .is_ok_and(|t| t >= started);
            if failed_now {
                continue;
            }
        }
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
        match run_cell(spec, out, cell, quiet) {
            Ok(r) => {
                if fpath.exists() {
                    crate::fsio::remove(&fpath);
                }
                outcome.results.push(r);
            }
            // another process runs this cell: shared runs take the next one
            Err(Error::Locked { .. }) if shared => continue,
            // another shard holds the cell, or a stop was requested: the shard ends here
            Err(e @ (Error::Locked { .. } | Error::Interrupted { .. })) => return Err(e),
            Err(e) => {
                eprintln!(
                    "cell {} on {} seed {} failed: {e}",
                    cell.method.name(),
                    cell.task,
                    cell.seed
                );
                let f = CellFailure {
                    method: cell.method.name().to_string(),
                    task: cell.task.clone(),
                    seed: cell.seed,
                    error: e.to_string(),
                };
                write_json(&fpath, &f)?;
                outcome.failures.push(f);
            }
        }
    }
    Ok(outcome)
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
/// in the table's sources). Such a task with no finished run yet is left out of the table (no
/// score of it can be normalised yet, and a partly finished grid still reports); one whose runs
/// all finished at or below the random policy is an error.
pub fn normalisation(
    spec: &GridSpec,
    results: &[CellResult],
    random_episodes: u64,
) -> Result<NormalisationTable> {
    let paper = NormalisationTable::paper();
    let mut table = NormalisationTable::new();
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
        let needs_runs = !task.starts_with("native/");
        if needs_runs && !results.iter().any(|r| &r.task == task) {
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

mod report;

pub use report::{report, GridReport};

#[cfg(test)]
mod tests;
