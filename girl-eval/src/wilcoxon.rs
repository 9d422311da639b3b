//! Two-tailed Wilcoxon signed-rank tests, as `scipy.stats.wilcoxon(x, y)` with its defaults
//! (`zero_method="wilcox"`, `correction=False`, `method="auto"`), and Bonferroni correction
//! across tasks.
//!
//! scipy's `auto` picks: the exact null distribution when `n ≤ 50` and there are no ties and
//! no zero differences; an exact permutation test over all `2ⁿ` sign flips when there are ties
//! or zeros and `n ≤ 13`; otherwise the normal approximation with the tie correction of the
//! variance and no continuity correction. `n` counts all pairs, zeros included.

use serde::{Deserialize, Serialize};

use crate::error::{EvalError, Result};
use crate::normal;
use crate::scores::ScoreMatrix;

/// How the p-value was computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WilcoxonMethod {
    /// The exact null distribution of the signed-rank statistic.
    Exact,
    /// An exact permutation test over all sign flips (ties or zeros, n ≤ 13).
    Permutation,
    /// The normal approximation.
    Asymptotic,
}

/// The result of one test.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WilcoxonResult {
    /// `min(R⁺, R⁻)`, scipy's two-sided statistic.
    pub statistic: f64,
    /// The two-sided p-value.
    pub p_value: f64,
    /// How `p_value` was computed.
    pub method: WilcoxonMethod,
}

/// Average ranks (1-based) of `v`, and the sizes of its tie groups.
fn average_ranks(v: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut ranks = vec![0.0; v.len()];
    let mut ties = Vec::new();
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let r = (i + j) as f64 / 2.0 + 1.0;
        for &o in &order[i..=j] {
            ranks[o] = r;
        }
        ties.push(j - i + 1);
        i = j + 1;
    }
    (ranks, ties)
}

/// The two-sided Wilcoxon signed-rank test of the paired samples `x` and `y`.
///
/// ```
/// use girl_eval::wilcoxon::wilcoxon_signed_rank;
/// let x = [1.83, 0.50, 1.62, 2.48, 1.68, 1.88, 1.55, 3.06, 1.30];
/// let y = [0.878, 0.647, 0.598, 2.05, 1.06, 1.29, 1.06, 3.14, 1.29];
/// let r = wilcoxon_signed_rank(&x, &y).unwrap();
/// assert_eq!(r.statistic, 5.0);
/// assert!((r.p_value - 0.0390625).abs() < 1e-12); // scipy.stats.wilcoxon(x, y).pvalue
/// ```
///
/// # Errors
/// [`EvalError::LengthMismatch`], [`EvalError::NonFinite`], or an empty sample.
pub fn wilcoxon_signed_rank(x: &[f64], y: &[f64]) -> Result<WilcoxonResult> {
    if x.len() != y.len() {
        return Err(EvalError::LengthMismatch {
            x: x.len(),
            y: y.len(),
        });
    }
    if x.is_empty() {
        return Err(EvalError::InvalidParameter(
            "the Wilcoxon test needs at least one pair".into(),
        ));
    }
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).collect();
    if let Some((run, &value)) = d.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(EvalError::NonFinite {
            task: "(paired difference)".into(),
            run,
            value,
        });
    }
    let n = d.len();
    let nonzero: Vec<f64> = d.iter().copied().filter(|&v| v != 0.0).collect();
    let n_zero = n - nonzero.len();
    let count = nonzero.len();
    let abs: Vec<f64> = nonzero.iter().map(|v| v.abs()).collect();
    let (ranks, ties) = average_ranks(&abs);
    let r_plus: f64 = nonzero
        .iter()
        .zip(&ranks)
        .filter(|(v, _)| **v > 0.0)
        .map(|(_, r)| r)
        .sum();
    let r_minus: f64 = nonzero
        .iter()
        .zip(&ranks)
        .filter(|(v, _)| **v < 0.0)
        .map(|(_, r)| r)
        .sum();
    let statistic = r_plus.min(r_minus);
    let has_ties = ties.iter().any(|&t| t > 1);

    let (p_value, method) = if n <= 50 && !has_ties && n_zero == 0 {
        (exact_p(r_plus, count), WilcoxonMethod::Exact)
    } else if n <= 13 {
        (
            permutation_p(&nonzero, &ranks, r_plus, n_zero),
            WilcoxonMethod::Permutation,
        )
    } else {
        let c = count as f64;
        let mn = c * (c + 1.0) * 0.25;
        let tie_correct: f64 = ties.iter().map(|&t| (t * t * t - t) as f64).sum();
        let se = ((c * (c + 1.0) * (2.0 * c + 1.0) - tie_correct / 2.0) / 24.0).sqrt();
        let p = if se == 0.0 {
            1.0
        } else {
            let z = (r_plus - mn) / se;
            (2.0 * normal::sf(z.abs())).min(1.0)
        };
        (p, WilcoxonMethod::Asymptotic)
    };
    Ok(WilcoxonResult {
        statistic,
        p_value,
        method,
    })
}

/// Exact two-sided p-value: `2 · min(P(T ≥ ⌊r⌋), P(T ≤ ⌈r⌉))`, clipped to 1, with the exact
/// null distribution of `T = R⁺` for `n` untied non-zero differences (integer counts).
fn exact_p(r_plus: f64, n: usize) -> f64 {
    let max = n * (n + 1) / 2;
    let mut counts = vec![0u64; max + 1];
    counts[0] = 1;
    for k in 1..=n {
        for s in (k..=max).rev() {
            counts[s] += counts[s - k];
        }
    }
    let total = 2f64.powi(n as i32);
    let floor = r_plus.floor() as usize;
    let ceil = (r_plus.ceil() as usize).min(max);
    let sf: u64 = counts[floor.min(max + 1)..].iter().sum();
    let cdf: u64 = counts[..=ceil].iter().sum();
    (2.0 * sf.min(cdf) as f64 / total).min(1.0)
}

/// Exact permutation p-value over all `2ⁿ` sign flips of the differences (zeros flip too but
/// never count), as `scipy.stats.permutation_test(..., permutation_type="samples")`.
fn permutation_p(nonzero: &[f64], ranks: &[f64], observed: f64, n_zero: usize) -> f64 {
    let m = nonzero.len();
    // Each zero doubles every outcome; shares are unchanged, so enumerate the non-zeros only.
    let _ = n_zero;
    let total = 1u64 << m;
    let gamma = (observed * 1e-14).abs();
    let (mut less, mut greater) = (0u64, 0u64);
    for mask in 0..total {
        let t: f64 = (0..m)
            .filter(|i| mask >> i & 1 == 1)
            .map(|i| ranks[i])
            .sum();
        if t <= observed + gamma {
            less += 1;
        }
        if t >= observed - gamma {
            greater += 1;
        }
    }
    (2.0 * less.min(greater) as f64 / total as f64).min(1.0)
}

/// Bonferroni-adjusted p-values: `min(1, p · m)` for `m` comparisons.
pub fn bonferroni(p_values: &[f64]) -> Vec<f64> {
    let m = p_values.len() as f64;
    p_values.iter().map(|p| (p * m).min(1.0)).collect()
}

/// One task's paired test between two methods.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskTest {
    /// The task.
    pub task: String,
    /// `min(R⁺, R⁻)`.
    pub statistic: f64,
    /// The unadjusted two-sided p-value.
    pub p_value: f64,
    /// The Bonferroni-adjusted p-value (× number of tasks, at most 1).
    pub p_bonferroni: f64,
    /// Whether `p_bonferroni < alpha`.
    pub significant: bool,
    /// How the p-value was computed.
    pub method: WilcoxonMethod,
}

/// Per-task Wilcoxon signed-rank tests of `x` against `y` (run `i` of `x` paired with run `i`
/// of `y`, i.e. seeds matched by index), Bonferroni-corrected across the tasks.
///
/// # Errors
/// Different tasks or run counts.
pub fn wilcoxon_per_task(x: &ScoreMatrix, y: &ScoreMatrix, alpha: f64) -> Result<Vec<TaskTest>> {
    x.check_same_tasks(y)?;
    let results = (0..x.num_tasks())
        .map(|t| wilcoxon_signed_rank(x.task(t), y.task(t)))
        .collect::<Result<Vec<_>>>()?;
    let adjusted = bonferroni(&results.iter().map(|r| r.p_value).collect::<Vec<_>>());
    Ok(results
        .iter()
        .zip(adjusted)
        .zip(x.task_names())
        .map(|((r, p_adj), task)| TaskTest {
            task: task.clone(),
            statistic: r.statistic,
            p_value: r.p_value,
            p_bonferroni: p_adj,
            significant: p_adj < alpha,
            method: r.method,
        })
        .collect())
}
