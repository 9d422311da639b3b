//! Point estimates, exactly as rliable's `metrics.py` defines them.
//!
//! | here | rliable |
//! |---|---|
//! | [`Aggregate::Iqm`] | `aggregate_iqm`: `scipy.stats.trim_mean(scores, 0.25, axis=None)` over all runs and tasks |
//! | [`Aggregate::Median`] | `aggregate_median`: median over tasks of the per-task mean over runs |
//! | [`Aggregate::Mean`] | `aggregate_mean`: mean over tasks of the per-task mean over runs |
//! | [`Aggregate::OptimalityGap`] | `aggregate_optimality_gap`: `γ − mean(min(scores, γ))` over all runs and tasks |
//! | [`probability_of_improvement`] | `probability_of_improvement`: per-task Mann–Whitney `U / (n_x n_y)`, ties ½, averaged over tasks |
//!
//! The IQM is scipy's trimmed mean: with `N` scores it drops `⌊N/4⌋` from each end and
//! averages the `N − 2⌊N/4⌋` left. The paper's eq:iqm, `(4/N) Σ_{i=⌊N/4⌋+1}^{⌊3N/4⌋} x_i`,
//! agrees with it only when `4 | N`; we follow scipy (and so rliable).

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::scores::ScoreMatrix;

/// An aggregate metric over a runs × tasks score matrix.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Aggregate {
    /// Interquartile mean: the 25 % trimmed mean over all runs and tasks.
    Iqm,
    /// Median over tasks of the per-task mean score.
    Median,
    /// Mean over tasks of the per-task mean score.
    Mean,
    /// `γ − mean(min(x, γ))` over all runs and tasks (lower is better).
    OptimalityGap {
        /// The threshold γ above which scores count as optimal (rliable's default: 1).
        gamma: f64,
    },
}

impl Aggregate {
    /// The four aggregates rliable reports, with γ = 1: IQM, median, mean, optimality gap.
    pub const ALL: [Aggregate; 4] = [
        Aggregate::Iqm,
        Aggregate::Median,
        Aggregate::Mean,
        Aggregate::OptimalityGap { gamma: 1.0 },
    ];

    /// The key used in JSON output and tables: `iqm`, `median`, `mean`, `optimality_gap`.
    pub fn key(&self) -> &'static str {
        match self {
            Aggregate::Iqm => "iqm",
            Aggregate::Median => "median",
            Aggregate::Mean => "mean",
            Aggregate::OptimalityGap { .. } => "optimality_gap",
        }
    }

    /// A human-readable label for plots and tables.
    pub fn label(&self) -> &'static str {
        match self {
            Aggregate::Iqm => "IQM",
            Aggregate::Median => "Median",
            Aggregate::Mean => "Mean",
            Aggregate::OptimalityGap { .. } => "Optimality Gap",
        }
    }

    /// The aggregate of `scores`.
    ///
    /// ```
    /// use girl_eval::{Aggregate, ScoreMatrix};
    /// // rliable's own test: IQM of [0, 1, 2, 3] (trim one from each end) is 1.5.
    /// let m = ScoreMatrix::from_rows(&[vec![0.0, 1.0], vec![2.0, 3.0]]).unwrap();
    /// assert_eq!(Aggregate::Iqm.compute(&m), 1.5);
    /// assert_eq!(Aggregate::Median.compute(&m), 1.5);
    /// assert_eq!(Aggregate::OptimalityGap { gamma: 1.0 }.compute(&m), 1.0 - 0.75);
    /// ```
    pub fn compute(&self, scores: &ScoreMatrix) -> f64 {
        self.compute_with(scores, &mut Vec::new())
    }

    /// As [`Aggregate::compute`], with a scratch buffer reused between calls.
    pub(crate) fn compute_with(&self, scores: &ScoreMatrix, scratch: &mut Vec<f64>) -> f64 {
        match *self {
            Aggregate::Iqm => {
                scratch.clear();
                scratch.extend_from_slice(scores.values());
                trim_mean_in_place(scratch, 0.25)
            }
            Aggregate::Median => {
                scratch.clear();
                scratch.extend((0..scores.num_tasks()).map(|t| mean_of(scores.task(t))));
                median_in_place(scratch)
            }
            Aggregate::Mean => {
                let n = scores.num_tasks() as f64;
                (0..scores.num_tasks())
                    .map(|t| mean_of(scores.task(t)))
                    .sum::<f64>()
                    / n
            }
            Aggregate::OptimalityGap { gamma } => {
                let v = scores.values();
                gamma - v.iter().map(|&x| x.min(gamma)).sum::<f64>() / v.len() as f64
            }
        }
    }
}

/// The arithmetic mean of a non-empty slice.
pub fn mean_of(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The median of a non-empty slice (the mean of the two middle values for even lengths, as
/// `numpy.median`).
pub fn median(values: &[f64]) -> f64 {
    median_in_place(&mut values.to_vec())
}

fn median_in_place(buf: &mut [f64]) -> f64 {
    let n = buf.len();
    assert!(n > 0, "median of an empty slice");
    let (_, &mut hi, _) = buf.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        hi
    } else {
        let lo = buf[..n / 2]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        (lo + hi) / 2.0
    }
}

/// `scipy.stats.trim_mean(values, proportion)`: drops `⌊proportion · n⌋` values from each end
/// and averages the rest.
///
/// ```
/// assert_eq!(girl_eval::metrics::trim_mean(&[1.0, 2.0, 3.0, 5.0], 0.25), 2.5);
/// // 5 values: ⌊5/4⌋ = 1 trimmed from each end.
/// assert_eq!(girl_eval::metrics::trim_mean(&[9.0, 1.0, 2.0, 3.0, -7.0], 0.25), 2.0);
/// ```
///
/// # Panics
/// For an empty slice or a proportion outside `[0, 0.5)` that leaves nothing.
pub fn trim_mean(values: &[f64], proportion: f64) -> f64 {
    trim_mean_in_place(&mut values.to_vec(), proportion)
}

/// [`trim_mean`] that reorders `buf` instead of copying it.
pub(crate) fn trim_mean_in_place(buf: &mut [f64], proportion: f64) -> f64 {
    let n = buf.len();
    let low = (proportion * n as f64) as usize;
    let high = n - low.min(n);
    assert!(
        low < high,
        "trim_mean: proportion {proportion} leaves no values of {n}"
    );
    if low > 0 {
        buf.select_nth_unstable_by(low, f64::total_cmp);
    }
    let rest = &mut buf[low..];
    let keep = high - low;
    if keep < rest.len() {
        rest.select_nth_unstable_by(keep - 1, f64::total_cmp);
    }
    rest[..keep].iter().sum::<f64>() / keep as f64
}

/// The interquartile mean of a flat list of scores (the 25 % trimmed mean).
pub fn iqm(values: &[f64]) -> f64 {
    trim_mean(values, 0.25)
}

/// P(X > Y) on one task, as rliable computes it: `0.5` when the two run lists are identical
/// (`np.array_equal`), else the Mann–Whitney `U` of `x` divided by `n_x · n_y`, i.e. the share
/// of pairs with `x > y` plus half the share of ties.
///
/// ```
/// use girl_eval::metrics::task_probability_of_improvement as pi;
/// assert_eq!(pi(&[1.0, 2.0, 3.0], &[2.0, 3.0, 4.0]), 2.0 / 9.0);
/// assert_eq!(pi(&[1.0, 1.0], &[1.0, 1.0]), 0.5);
/// ```
pub fn task_probability_of_improvement(x: &[f64], y: &[f64]) -> f64 {
    if x == y {
        return 0.5;
    }
    let mut twice_u = 0u64;
    for &a in x {
        for &b in y {
            twice_u += if a > b {
                2
            } else if a == b {
                1
            } else {
                0
            };
        }
    }
    twice_u as f64 / (2.0 * (x.len() * y.len()) as f64)
}

/// Probability of improvement of `x` over `y` (eq:pi): the per-task P(X > Y), averaged over
/// tasks. `x` and `y` need the same tasks in the same order; their run counts may differ.
///
/// ```
/// use girl_eval::{metrics::probability_of_improvement, ScoreMatrix};
/// // One pair with x > y (3 > 2) and two ties (2 = 2, 3 = 3) among 9 pairs: (1 + 2/2) / 9.
/// let x = ScoreMatrix::new([("t", vec![1.0, 2.0, 3.0])]).unwrap();
/// let y = ScoreMatrix::new([("t", vec![2.0, 3.0, 4.0])]).unwrap();
/// assert_eq!(probability_of_improvement(&x, &y).unwrap(), 2.0 / 9.0);
/// assert_eq!(probability_of_improvement(&x, &x).unwrap(), 0.5);
/// ```
///
/// # Errors
/// [`crate::EvalError::TaskMismatch`] when the task lists differ.
pub fn probability_of_improvement(x: &ScoreMatrix, y: &ScoreMatrix) -> Result<f64> {
    x.check_same_tasks(y)?;
    Ok(pi_unchecked(x, y))
}

pub(crate) fn pi_unchecked(x: &ScoreMatrix, y: &ScoreMatrix) -> f64 {
    let m = x.num_tasks();
    (0..m)
        .map(|t| task_probability_of_improvement(x.task(t), y.task(t)))
        .sum::<f64>()
        / m as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trim_mean_matches_scipy_small_cases() {
        // scipy.stats.trim_mean([...], 0.25) by hand.
        assert_eq!(trim_mean(&[4.0], 0.25), 4.0);
        assert_eq!(trim_mean(&[4.0, 2.0], 0.25), 3.0);
        assert_eq!(trim_mean(&[3.0, 1.0, 2.0], 0.25), 2.0);
        assert_eq!(
            trim_mean(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0], 0.25),
            3.5
        );
        assert_eq!(
            trim_mean(&[7.0, 0.0, 6.0, 1.0, 5.0, 2.0, 4.0, 3.0, 8.0], 0.25),
            4.0
        );
    }

    #[test]
    fn median_even_and_odd() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
    }

    #[test]
    fn pi_ties_count_half() {
        assert_eq!(task_probability_of_improvement(&[1.0], &[1.0, 2.0]), 0.25);
        assert_eq!(
            task_probability_of_improvement(&[2.0, 1.0], &[1.0, 2.0]),
            0.5
        );
    }
}
