//! Performance profiles (rliable's `create_performance_profile`): the share of scores above
//! each threshold τ, with stratified-bootstrap percentile bands.

use serde::{Deserialize, Serialize};

use crate::bootstrap::{percentile_sorted, Bootstrap};
use crate::error::{EvalError, Result};
use crate::scores::ScoreMatrix;

/// Which distribution a profile describes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProfileKind {
    /// The run-score distribution: the share of all (run, task) scores `> τ` (rliable's
    /// default, `use_score_distribution=True`).
    #[default]
    Runs,
    /// The average-score distribution: the share of per-task mean scores `> τ`.
    TaskMeans,
}

/// A performance profile with its pointwise confidence band.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    /// The thresholds τ.
    pub taus: Vec<f64>,
    /// The profile on the original scores at each τ.
    pub values: Vec<f64>,
    /// Lower band at each τ.
    pub lo: Vec<f64>,
    /// Upper band at each τ.
    pub hi: Vec<f64>,
}

/// `n` evenly spaced points from `start` to `end` inclusive (`numpy.linspace`).
pub fn linspace(start: f64, end: f64, n: usize) -> Vec<f64> {
    match n {
        0 => vec![],
        1 => vec![start],
        _ => (0..n)
            .map(|i| start + (end - start) * i as f64 / (n - 1) as f64)
            .collect(),
    }
}

fn profile_values(
    m: &ScoreMatrix,
    taus: &[f64],
    kind: ProfileKind,
    scratch: &mut Vec<f64>,
    out: &mut [f64],
) {
    scratch.clear();
    match kind {
        ProfileKind::Runs => scratch.extend_from_slice(m.values()),
        ProfileKind::TaskMeans => {
            scratch.extend((0..m.num_tasks()).map(|t| crate::metrics::mean_of(m.task(t))))
        }
    }
    scratch.sort_unstable_by(f64::total_cmp);
    let n = scratch.len() as f64;
    for (o, &tau) in out.iter_mut().zip(taus) {
        // Count of values > τ: everything after the last value ≤ τ.
        let at_most = scratch.partition_point(|&v| v <= tau);
        *o = (scratch.len() - at_most) as f64 / n;
    }
}

/// The performance profile of `scores` at thresholds `taus`, with percentile bands from
/// `bootstrap` (its `method` is ignored: bands are always percentile bands, rliable's
/// default; rliable's default `reps` for profiles is 2 000). `stream` separates methods.
///
/// ```
/// use girl_eval::{profile::{performance_profile, ProfileKind}, Bootstrap, ScoreMatrix};
/// let m = ScoreMatrix::from_rows(&[vec![0.2, 0.8], vec![0.4, 1.0]]).unwrap();
/// let bs = Bootstrap { reps: 200, ..Bootstrap::default() };
/// let p = performance_profile(&m, &[0.0, 0.5, 1.0], ProfileKind::Runs, &bs, 0).unwrap();
/// assert_eq!(p.values, vec![1.0, 0.5, 0.0]);
/// ```
///
/// # Errors
/// Invalid bootstrap settings; a NaN threshold.
pub fn performance_profile(
    scores: &ScoreMatrix,
    taus: &[f64],
    kind: ProfileKind,
    bootstrap: &Bootstrap,
    stream: u64,
) -> Result<Profile> {
    bootstrap.validate()?;
    if taus.iter().any(|t| t.is_nan()) {
        return Err(EvalError::InvalidParameter(
            "a profile threshold is NaN".into(),
        ));
    }
    let k = taus.len();
    let mut values = vec![0.0; k];
    profile_values(scores, taus, kind, &mut Vec::new(), &mut values);
    let reps = bootstrap.replicates(scores, stream, k, |m, scratch, out| {
        profile_values(m, taus, kind, scratch, out)
    })?;
    let alpha = (1.0 - bootstrap.confidence) / 2.0;
    let (mut lo, mut hi) = (Vec::with_capacity(k), Vec::with_capacity(k));
    for j in 0..k {
        let mut col = reps.column(j);
        col.sort_unstable_by(f64::total_cmp);
        lo.push(percentile_sorted(&col, alpha));
        hi.push(percentile_sorted(&col, 1.0 - alpha));
    }
    Ok(Profile {
        taus: taus.to_vec(),
        values,
        lo,
        hi,
    })
}
