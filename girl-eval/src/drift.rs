//! The drift metric across horizons: DFM(L) curves over seeds with bootstrap bands (eq:dfm is
//! computed by `girl-rssm`; this module aggregates its values), and the phase-transition check
//! of sec:phase_analysis.
//!
//! The paper's threshold `ε* = (1 − γ)² R_thresh / (2γ)` is about `1.256e-6` at γ = 0.995 and
//! R_thresh = 0.1, not the `2.5e-5` printed there; [`phase_threshold`] computes it and
//! [`phase_transition_check`] takes the threshold as a parameter.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::bootstrap::{stream_of, Bootstrap};
use crate::error::{EvalError, Result};
use crate::metrics::mean_of;
use crate::scores::{ScoreMatrix, ScoreSet};

/// The mean DFM over seeds at one horizon, with its bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DfmBand {
    /// The horizon L.
    pub horizon: u64,
    /// Mean DFM(L) over seeds.
    pub mean: f64,
    /// Lower end of the interval.
    pub lo: f64,
    /// Upper end of the interval.
    pub hi: f64,
}

/// DFM curves of several methods.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DfmCurves {
    /// Bands by method, in increasing horizon.
    pub methods: BTreeMap<String, Vec<DfmBand>>,
}

/// The DFM curve of one method: `per_seed[s][h]` is seed `s`'s DFM at `horizons[h]`.
///
/// Seeds are resampled with replacement at each horizon (rliable's convention for curves;
/// the pointwise bands are the same as when whole seed curves are resampled together).
///
/// ```
/// use girl_eval::{drift::dfm_curve, Bootstrap};
/// let per_seed = vec![vec![0.1, 0.4], vec![0.2, 0.5], vec![0.3, 0.9]];
/// let bs = Bootstrap { reps: 500, ..Bootstrap::default() };
/// let curve = dfm_curve(&[250, 1000], &per_seed, &bs, 0).unwrap();
/// assert!((curve[0].mean - 0.2).abs() < 1e-12 && curve[1].horizon == 1000);
/// ```
///
/// # Errors
/// No seeds, rows of the wrong length, non-finite values, invalid bootstrap settings.
pub fn dfm_curve(
    horizons: &[u64],
    per_seed: &[Vec<f64>],
    bootstrap: &Bootstrap,
    stream: u64,
) -> Result<Vec<DfmBand>> {
    if per_seed.iter().any(|s| s.len() != horizons.len()) {
        return Err(EvalError::InvalidParameter(format!(
            "every seed needs one DFM value per horizon ({})",
            horizons.len()
        )));
    }
    let m = ScoreMatrix::new(
        horizons
            .iter()
            .enumerate()
            .map(|(h, l)| (format!("L={l}"), per_seed.iter().map(|s| s[h]).collect())),
    )?;
    dfm_curve_of_matrix(horizons, &m, bootstrap, stream)
}

fn dfm_curve_of_matrix(
    horizons: &[u64],
    m: &ScoreMatrix,
    bootstrap: &Bootstrap,
    stream: u64,
) -> Result<Vec<DfmBand>> {
    bootstrap.validate()?;
    let k = m.num_tasks();
    let reps = bootstrap.replicates(m, stream, k, |r, _, out| {
        for (t, o) in out.iter_mut().enumerate() {
            *o = mean_of(r.task(t));
        }
    })?;
    (0..k)
        .map(|h| {
            let base = mean_of(m.task(h));
            let jk = || {
                let col = m.task(h);
                (0..col.len())
                    .map(|i| (col.iter().sum::<f64>() - col[i]) / (col.len() - 1) as f64)
                    .collect()
            };
            let ci = bootstrap.interval_from(base, reps.column(h), jk, m.num_runs())?;
            Ok(DfmBand {
                horizon: horizons[h],
                mean: base,
                lo: ci.lo,
                hi: ci.hi,
            })
        })
        .collect()
}

/// DFM curves from a set whose task names are horizons (`{"METHOD": {"250": [seed values],
/// "500": [...]}}`, the `SCORES.json` layout with L in place of the task).
///
/// # Errors
/// A task name that is not an integer horizon; as [`dfm_curve`].
pub fn dfm_curves(set: &ScoreSet, bootstrap: &Bootstrap) -> Result<DfmCurves> {
    let mut out = DfmCurves::default();
    for (name, m) in set.iter() {
        let mut horizons = Vec::with_capacity(m.num_tasks());
        for t in m.task_names() {
            let l: u64 = t.trim().trim_start_matches("L=").parse().map_err(|_| {
                EvalError::InvalidParameter(format!("`{t}` is not a horizon (an integer L)"))
                    .in_method(name)
            })?;
            horizons.push(l);
        }
        let mut order: Vec<usize> = (0..horizons.len()).collect();
        order.sort_by_key(|&i| horizons[i]);
        let sorted = ScoreMatrix::new(
            order
                .iter()
                .map(|&i| (m.task_names()[i].clone(), m.task(i).to_vec())),
        )?;
        let hs: Vec<u64> = order.iter().map(|&i| horizons[i]).collect();
        let curve = dfm_curve_of_matrix(&hs, &sorted, bootstrap, stream_of(name))
            .map_err(|e| e.in_method(name))?;
        out.methods.insert(name.to_string(), curve);
    }
    Ok(out)
}

/// `ε* = (1 − γ)² R_thresh / (2γ)` (eq:phase_threshold).
///
/// ```
/// let eps = girl_eval::drift::phase_threshold(0.995, 0.1);
/// assert!((eps - 1.256281407e-6).abs() < 1e-14); // not 2.5e-5 as printed in the paper
/// ```
pub fn phase_threshold(gamma: f64, r_thresh: f64) -> f64 {
    (1.0 - gamma).powi(2) * r_thresh / (2.0 * gamma)
}

/// One seed's DFM at L = 250 and whether it solved the task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedOutcome {
    /// The seed's label.
    pub seed: String,
    /// ε₂₅₀: DFM at horizon 250.
    pub dfm: f64,
    /// Whether the seed solved the task (T_solve within the budget).
    pub solved: bool,
}

/// The confusion counts of predicting failure from `DFM > threshold`. "Fail" is the positive
/// class: `true_fail` = predicted fail and failed, `false_fail` = predicted fail but solved,
/// `true_solve` = predicted solve and solved, `false_solve` = predicted solve but failed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseCheck {
    /// The threshold ε* used.
    pub threshold: f64,
    /// Predicted fail, failed.
    pub true_fail: usize,
    /// Predicted fail, solved.
    pub false_fail: usize,
    /// Predicted solve, solved.
    pub true_solve: usize,
    /// Predicted solve, failed.
    pub false_solve: usize,
    /// Share of seeds predicted correctly.
    pub accuracy: f64,
    /// Labels of the misclassified seeds.
    pub misclassified: Vec<String>,
}

/// Predicts each seed fails iff its DFM exceeds `threshold` (eq:phase_threshold) and counts
/// hits and misses.
///
/// ```
/// use girl_eval::drift::{phase_transition_check, SeedOutcome};
/// let seeds = vec![
///     SeedOutcome { seed: "0".into(), dfm: 1e-7, solved: true },
///     SeedOutcome { seed: "1".into(), dfm: 3e-6, solved: false },
///     SeedOutcome { seed: "2".into(), dfm: 2e-6, solved: true },
/// ];
/// let c = phase_transition_check(&seeds, 1.256e-6).unwrap();
/// assert_eq!((c.true_fail, c.false_fail, c.true_solve, c.false_solve), (1, 1, 1, 0));
/// assert_eq!(c.misclassified, vec!["2".to_string()]);
/// ```
///
/// # Errors
/// No seeds, a non-finite DFM or threshold.
pub fn phase_transition_check(seeds: &[SeedOutcome], threshold: f64) -> Result<PhaseCheck> {
    if seeds.is_empty() {
        return Err(EvalError::InvalidParameter(
            "the phase check needs at least one seed".into(),
        ));
    }
    if !threshold.is_finite() {
        return Err(EvalError::InvalidParameter(format!(
            "threshold {threshold} is not finite"
        )));
    }
    let mut c = PhaseCheck {
        threshold,
        true_fail: 0,
        false_fail: 0,
        true_solve: 0,
        false_solve: 0,
        accuracy: 0.0,
        misclassified: Vec::new(),
    };
    for (run, s) in seeds.iter().enumerate() {
        if !s.dfm.is_finite() {
            return Err(EvalError::NonFinite {
                task: format!("seed {}", s.seed),
                run,
                value: s.dfm,
            });
        }
        let predict_fail = s.dfm > threshold;
        match (predict_fail, s.solved) {
            (true, false) => c.true_fail += 1,
            (true, true) => c.false_fail += 1,
            (false, true) => c.true_solve += 1,
            (false, false) => c.false_solve += 1,
        }
        if predict_fail == s.solved {
            c.misclassified.push(s.seed.clone());
        }
    }
    c.accuracy = (c.true_fail + c.true_solve) as f64 / seeds.len() as f64;
    Ok(c)
}
