//! The grid's report: the finished cells' scores and DFM curves through girl-eval —
//! `SCORES.json`, `RAW_SCORES.json`, `DFM.json`, the tables with bootstrap intervals and the
//! DFM-vs-horizon figure.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use girl_eval::drift::dfm_curves;
use girl_eval::report::{aggregate_set, write_report, ReportOptions};
use girl_eval::{Aggregate, Bootstrap, Interval, ScoreMatrix, ScoreSet};
use girl_traits::Error as TraitsError;

use super::{load_result, normalisation, result_path, score_of, CellResult, GridSpec};
use crate::fsio::atomic_write;
use crate::presets::Preset;
use crate::Result;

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
                    .map(|x| norm.normalise(&t, x))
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
