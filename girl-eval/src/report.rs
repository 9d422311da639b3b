//! Set-level results and their machine (JSON, CSV) and human (Markdown, plots) forms.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::bootstrap::{stream_of, Bootstrap, Interval};
use crate::curves::LearningCurves;
use crate::drift::{DfmCurves, PhaseCheck};
use crate::error::{EvalError, Result};
use crate::metrics::Aggregate;
use crate::plot::{self, AggregateFigure, BandFigure, PiFigure};
use crate::profile::{linspace, performance_profile, Profile, ProfileKind};
use crate::scores::ScoreSet;
use crate::wilcoxon::{wilcoxon_per_task, TaskTest};

/// Aggregate intervals of every method: `{"methods": {NAME: {"iqm": {"point", "lo", "hi"}, ...}}}`,
/// the output of `girl-eval aggregate`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AggregateReport {
    /// By method, by aggregate key.
    pub methods: BTreeMap<String, BTreeMap<String, Interval>>,
}

/// Computes `aggregates` with intervals for every method of `set` (each method on its own
/// resampling stream, a hash of its name; all aggregates of a method share resamples).
///
/// # Errors
/// Invalid bootstrap settings; BCa where it is not defined.
pub fn aggregate_set(
    set: &ScoreSet,
    aggregates: &[Aggregate],
    bootstrap: &Bootstrap,
) -> Result<AggregateReport> {
    let mut out = AggregateReport::default();
    for (name, m) in set.iter() {
        let cis = bootstrap
            .aggregates(m, aggregates, stream_of(name))
            .map_err(|e| e.in_method(name))?;
        out.methods.insert(
            name.to_string(),
            aggregates
                .iter()
                .map(|a| a.key().to_string())
                .zip(cis)
                .collect(),
        );
    }
    Ok(out)
}

fn fmt_ci(ci: &Interval) -> String {
    format!("{:.3} [{:.3}, {:.3}]", ci.point, ci.lo, ci.hi)
}

impl AggregateReport {
    /// CSV: `method,metric,point,lo,hi`.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("method,metric,point,lo,hi\n");
        for (m, metrics) in &self.methods {
            for (k, ci) in metrics {
                let _ = writeln!(s, "{},{k},{},{},{}", csv_field(m), ci.point, ci.lo, ci.hi);
            }
        }
        s
    }

    /// A Markdown table, one row per method, `point [lo, hi]` per aggregate in `order`.
    pub fn to_markdown(&self, order: &[Aggregate]) -> String {
        let mut s = String::from("| Method |");
        for a in order {
            let _ = write!(s, " {} |", a.label());
        }
        s.push_str("\n|---|");
        s.push_str(&"---|".repeat(order.len()));
        s.push('\n');
        for (m, metrics) in &self.methods {
            let _ = write!(s, "| {m} |");
            for a in order {
                let cell = metrics
                    .get(a.key())
                    .map(fmt_ci)
                    .unwrap_or_else(|| "–".into());
                let _ = write!(s, " {cell} |");
            }
            s.push('\n');
        }
        s
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The output of `girl-eval pi`: `{"pi": {"point", "lo", "hi"}}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PiReport {
    /// P(X > Y) with its interval.
    pub pi: Interval,
}

/// P(X > Y) for one ordered pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PiEntry {
    /// Method X.
    pub x: String,
    /// Method Y.
    pub y: String,
    /// P(X > Y) with its interval.
    pub pi: Interval,
}

/// P(X > Y) with intervals for pairs of methods: `reference` against every other method when
/// given, otherwise every unordered pair `x < y` by name (P(Y > X) = 1 − P(X > Y)).
///
/// # Errors
/// An unknown reference, differing tasks, invalid bootstrap settings.
pub fn pairwise_pi(
    set: &ScoreSet,
    bootstrap: &Bootstrap,
    reference: Option<&str>,
) -> Result<Vec<PiEntry>> {
    let names = set.method_names();
    let pairs: Vec<(String, String)> = match reference {
        Some(r) => {
            set.get(r)?;
            names
                .iter()
                .filter(|n| n.as_str() != r)
                .map(|n| (r.to_string(), n.clone()))
                .collect()
        }
        None => names
            .iter()
            .enumerate()
            .flat_map(|(i, x)| names[i + 1..].iter().map(move |y| (x.clone(), y.clone())))
            .collect(),
    };
    pairs
        .into_iter()
        .map(|(x, y)| {
            let pi = bootstrap.probability_of_improvement(set.get(&x)?, set.get(&y)?)?;
            Ok(PiEntry { x, y, pi })
        })
        .collect()
}

/// Per-task Wilcoxon tests of one pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairTests {
    /// Method X.
    pub x: String,
    /// Method Y.
    pub y: String,
    /// One test per task, Bonferroni-corrected across tasks.
    pub tasks: Vec<TaskTest>,
}

/// What [`write_report`] computes and draws.
#[derive(Clone, Debug)]
pub struct ReportOptions {
    /// Bootstrap settings of the aggregate and PI intervals.
    pub bootstrap: Bootstrap,
    /// Aggregates to report (default: IQM, median, mean, optimality gap with γ = 1).
    pub aggregates: Vec<Aggregate>,
    /// Resamples for the performance-profile bands (rliable's default: 2 000).
    pub profile_reps: usize,
    /// Profile thresholds; default: 101 points from min(0, lowest score) to max(1, highest).
    pub profile_taus: Option<Vec<f64>>,
    /// PI of this method against all others; default: every unordered pair.
    pub pi_reference: Option<String>,
    /// Family-wise level of the Bonferroni-corrected Wilcoxon tests.
    pub wilcoxon_alpha: f64,
    /// Learning curves to plot, if any.
    pub curves: Option<LearningCurves>,
    /// DFM curves to plot, if any.
    pub drift: Option<DfmCurves>,
    /// A phase-transition check to include, if any.
    pub phase: Option<PhaseCheck>,
    /// Whether to draw plots.
    pub plots: bool,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            bootstrap: Bootstrap::default(),
            aggregates: Aggregate::ALL.to_vec(),
            profile_reps: 2_000,
            profile_taus: None,
            pi_reference: None,
            wilcoxon_alpha: 0.05,
            curves: None,
            drift: None,
            phase: None,
            plots: true,
        }
    }
}

fn write(path: PathBuf, text: &str, written: &mut Vec<PathBuf>) -> Result<()> {
    std::fs::write(&path, text).map_err(|e| EvalError::io(&path, e))?;
    written.push(path);
    Ok(())
}

fn json<T: Serialize>(v: &T) -> Result<String> {
    Ok(serde_json::to_string_pretty(v)? + "\n")
}

/// Writes the full report for `set` into `dir` (created if missing) and returns the paths:
/// `aggregates.{json,csv}`, `pi.{json,csv}`, `wilcoxon.{json,csv}`, `profiles.json`,
/// `report.md`, plots `aggregates`, `pi`, `profiles` (and `curves`, `dfm` when given) as
/// `.svg` and `.png`, and `phase.json` when given.
///
/// # Errors
/// I/O, plotting, and every statistical error of the parts.
pub fn write_report(set: &ScoreSet, dir: &Path, opts: &ReportOptions) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| EvalError::io(dir, e))?;
    let mut written = Vec::new();
    let agg = aggregate_set(set, &opts.aggregates, &opts.bootstrap)?;
    write(dir.join("aggregates.json"), &json(&agg)?, &mut written)?;
    write(dir.join("aggregates.csv"), &agg.to_csv(), &mut written)?;

    let pis = pairwise_pi(set, &opts.bootstrap, opts.pi_reference.as_deref())?;
    write(dir.join("pi.json"), &json(&pis)?, &mut written)?;
    let mut csv = String::from("x,y,point,lo,hi\n");
    for e in &pis {
        let _ = writeln!(
            csv,
            "{},{},{},{},{}",
            csv_field(&e.x),
            csv_field(&e.y),
            e.pi.point,
            e.pi.lo,
            e.pi.hi
        );
    }
    write(dir.join("pi.csv"), &csv, &mut written)?;

    // Wilcoxon needs paired runs: skip pairs whose run counts differ.
    let mut tests = Vec::new();
    let mut skipped = Vec::new();
    for e in &pis {
        let (x, y) = (set.get(&e.x)?, set.get(&e.y)?);
        if x.num_runs() == y.num_runs() {
            tests.push(PairTests {
                x: e.x.clone(),
                y: e.y.clone(),
                tasks: wilcoxon_per_task(x, y, opts.wilcoxon_alpha)?,
            });
        } else {
            skipped.push(format!("{} vs {}", e.x, e.y));
        }
    }
    write(dir.join("wilcoxon.json"), &json(&tests)?, &mut written)?;
    let mut csv = String::from("x,y,task,statistic,p_value,p_bonferroni,significant,method\n");
    for p in &tests {
        for t in &p.tasks {
            let _ = writeln!(
                csv,
                "{},{},{},{},{},{},{},{:?}",
                csv_field(&p.x),
                csv_field(&p.y),
                csv_field(&t.task),
                t.statistic,
                t.p_value,
                t.p_bonferroni,
                t.significant,
                t.method
            );
        }
    }
    write(dir.join("wilcoxon.csv"), &csv, &mut written)?;

    let taus = opts.profile_taus.clone().unwrap_or_else(|| {
        let all = set.iter().flat_map(|(_, m)| m.values().iter().copied());
        let (lo, hi) = all.fold((0.0f64, 1.0f64), |(a, b), v| (a.min(v), b.max(v)));
        linspace(lo, hi, 101)
    });
    let profile_bs = Bootstrap {
        reps: opts.profile_reps,
        ..opts.bootstrap.clone()
    };
    let mut profiles: BTreeMap<String, Profile> = BTreeMap::new();
    for (name, m) in set.iter() {
        let p = performance_profile(m, &taus, ProfileKind::Runs, &profile_bs, stream_of(name))
            .map_err(|e| e.in_method(name))?;
        profiles.insert(name.to_string(), p);
    }
    write(dir.join("profiles.json"), &json(&profiles)?, &mut written)?;
    if let Some(phase) = &opts.phase {
        write(dir.join("phase.json"), &json(phase)?, &mut written)?;
    }
    if let Some(curves) = &opts.curves {
        write(dir.join("curves.json"), &json(curves)?, &mut written)?;
    }
    if let Some(drift) = &opts.drift {
        write(dir.join("dfm.json"), &json(drift)?, &mut written)?;
    }

    let mut md = String::from("# girl-eval report\n\n");
    let _ = writeln!(
        md,
        "{} stratified bootstrap resamples, {:.0} % {:?} intervals, seed {}.\n",
        opts.bootstrap.reps,
        100.0 * opts.bootstrap.confidence,
        opts.bootstrap.method,
        opts.bootstrap.seed
    );
    md.push_str("## Aggregates\n\n");
    md.push_str(&agg.to_markdown(&opts.aggregates));
    md.push_str("\n## Probability of improvement\n\n| X | Y | P(X > Y) |\n|---|---|---|\n");
    for e in &pis {
        let _ = writeln!(md, "| {} | {} | {} |", e.x, e.y, fmt_ci(&e.pi));
    }
    let _ = writeln!(
        md,
        "\n## Wilcoxon signed-rank tests (two-tailed, Bonferroni across tasks, α = {})\n",
        opts.wilcoxon_alpha
    );
    md.push_str("| X | Y | tasks | significant after Bonferroni |\n|---|---|---|---|\n");
    for p in &tests {
        let sig: Vec<_> = p
            .tasks
            .iter()
            .filter(|t| t.significant)
            .map(|t| t.task.as_str())
            .collect();
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            p.x,
            p.y,
            p.tasks.len(),
            if sig.is_empty() {
                "none".into()
            } else {
                sig.join(", ")
            }
        );
    }
    if !skipped.is_empty() {
        let _ = writeln!(
            md,
            "\nNot tested (different run counts, so runs cannot be paired): {}.",
            skipped.join("; ")
        );
    }
    if let Some(c) = &opts.phase {
        let _ = writeln!(
            md,
            "\n## Phase-transition check\n\nThreshold ε* = {:e}: predicted fail & failed {}, predicted fail & solved {}, \
             predicted solve & solved {}, predicted solve & failed {}; accuracy {:.2}.",
            c.threshold, c.true_fail, c.false_fail, c.true_solve, c.false_solve, c.accuracy
        );
    }
    write(dir.join("report.md"), &md, &mut written)?;

    if opts.plots {
        let methods = set.method_names();
        let fig = AggregateFigure {
            methods: methods.clone(),
            panels: opts
                .aggregates
                .iter()
                .map(|a| {
                    (
                        a.label().to_string(),
                        methods.iter().map(|m| agg.methods[m][a.key()]).collect(),
                    )
                })
                .collect(),
        };
        written.extend(plot::save_aggregates(&fig, &dir.join("aggregates"))?);
        let fig = PiFigure {
            pairs: pis
                .iter()
                .map(|e| (format!("{} > {}", e.x, e.y), e.pi))
                .collect(),
        };
        if !fig.pairs.is_empty() {
            written.extend(plot::save_pi(&fig, &dir.join("pi"))?);
        }
        let fig = BandFigure {
            title: "Performance profiles".into(),
            x_label: "Normalised score τ".into(),
            y_label: "Fraction of runs with score > τ".into(),
            series: profiles
                .iter()
                .map(|(n, p)| {
                    let pts = (0..p.taus.len())
                        .map(|i| (p.taus[i], p.values[i], p.lo[i], p.hi[i]))
                        .collect();
                    (n.clone(), pts)
                })
                .collect(),
            markers: Vec::new(),
        };
        written.extend(plot::save_bands(&fig, &dir.join("profiles"))?);
        if let Some(curves) = &opts.curves {
            let label = curves.aggregate.map_or("IQM", |a| a.label());
            let fig = BandFigure {
                title: "Learning curves".into(),
                x_label: "Environment steps".into(),
                y_label: format!("{label} normalised score"),
                series: curves
                    .methods
                    .iter()
                    .map(|(n, c)| {
                        (
                            n.clone(),
                            c.iter().map(|p| (p.step, p.point, p.lo, p.hi)).collect(),
                        )
                    })
                    .collect(),
                markers: Vec::new(),
            };
            written.extend(plot::save_bands(&fig, &dir.join("curves"))?);
        }
        if let Some(drift) = &opts.drift {
            let fig = BandFigure {
                title: "Drift-fidelity metric vs horizon".into(),
                x_label: "Horizon L".into(),
                y_label: "DFM(L)".into(),
                series: drift
                    .methods
                    .iter()
                    .map(|(n, c)| {
                        (
                            n.clone(),
                            c.iter()
                                .map(|b| (b.horizon as f64, b.mean, b.lo, b.hi))
                                .collect(),
                        )
                    })
                    .collect(),
                markers: Vec::new(),
            };
            written.extend(plot::save_bands(&fig, &dir.join("dfm"))?);
        }
    }
    Ok(written)
}
