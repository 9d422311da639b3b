//! Stratified bootstrap confidence intervals, as rliable's `StratifiedBootstrap` (runs are
//! resampled with replacement within each task, tasks are kept) and
//! `StratifiedIndependentBootstrap` (for two-sample statistics such as the probability of
//! improvement: each method's runs are resampled independently within each task), with
//! arch's percentile and BCa intervals.
//!
//! Resamples are drawn in fixed blocks of [`BLOCK`] replicates; block `b` of a statistic
//! uses its own ChaCha8 stream derived from `(seed, stream, b)`, so results are identical for
//! any number of threads. The blocks run in parallel on rayon's pool.

use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{EvalError, Result};
use crate::metrics::{pi_unchecked, Aggregate};
use crate::normal;
use crate::scores::ScoreMatrix;

/// Replicates per RNG block (the unit of parallel work).
pub const BLOCK: usize = 512;

/// How an interval is read off the bootstrap distribution.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntervalMethod {
    /// The `α/2` and `1 − α/2` percentiles of the replicates (rliable's default).
    #[default]
    Percentile,
    /// Bias-corrected and accelerated (Efron 1987), as arch computes it: bias from the share
    /// of replicates strictly below the point estimate, acceleration from the leave-one-run-out
    /// jackknife (one run dropped on every task).
    Bca,
}

impl FromStr for IntervalMethod {
    type Err = EvalError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "percentile" => Ok(IntervalMethod::Percentile),
            "bca" => Ok(IntervalMethod::Bca),
            other => Err(EvalError::InvalidParameter(format!(
                "interval method `{other}` (expected `percentile` or `bca`)"
            ))),
        }
    }
}

/// A point estimate with its confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The statistic on the original data.
    pub point: f64,
    /// Lower end of the interval.
    pub lo: f64,
    /// Upper end of the interval.
    pub hi: f64,
}

/// Settings of a stratified bootstrap.
///
/// ```
/// use girl_eval::{Aggregate, Bootstrap, ScoreMatrix};
/// let m = ScoreMatrix::from_rows(&[vec![0.1, 0.5, 0.9], vec![0.2, 0.4, 0.8], vec![0.3, 0.7, 1.0]]).unwrap();
/// let bs = Bootstrap { reps: 2_000, ..Bootstrap::default() };
/// let ci = bs.aggregate(&m, Aggregate::Iqm).unwrap();
/// assert!(ci.lo <= ci.point && ci.point <= ci.hi);
/// assert_eq!(ci, bs.aggregate(&m, Aggregate::Iqm).unwrap()); // seeded
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bootstrap {
    /// Number of bootstrap resamples (default 50 000, as the paper).
    pub reps: usize,
    /// Coverage of the two-sided interval, in (0, 1) (default 0.95).
    pub confidence: f64,
    /// Percentile or BCa.
    pub method: IntervalMethod,
    /// Seed of the resampling streams.
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Self {
            reps: 50_000,
            confidence: 0.95,
            method: IntervalMethod::Percentile,
            seed: 0,
        }
    }
}

/// Bootstrap replicates of a `k`-valued statistic: `reps × k`, replicate by replicate.
#[derive(Clone, Debug)]
pub struct Replicates {
    k: usize,
    data: Vec<f64>,
}

impl Replicates {
    /// Number of replicates.
    pub fn reps(&self) -> usize {
        self.data.len() / self.k.max(1)
    }

    /// Number of values per replicate.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Component `j` of every replicate.
    pub fn column(&self, j: usize) -> Vec<f64> {
        self.data.iter().skip(j).step_by(self.k).copied().collect()
    }
}

impl Bootstrap {
    /// Checks `reps ≥ 1` and `0 < confidence < 1`.
    ///
    /// # Errors
    /// [`EvalError::InvalidParameter`].
    pub fn validate(&self) -> Result<()> {
        if self.reps == 0 {
            return Err(EvalError::InvalidParameter(
                "reps must be at least 1".into(),
            ));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(EvalError::InvalidParameter(format!(
                "confidence must be strictly between 0 and 1, got {}",
                self.confidence
            )));
        }
        Ok(())
    }

    /// The interval of one aggregate of one method (stream 0).
    ///
    /// # Errors
    /// Invalid settings; BCa where it is not defined.
    pub fn aggregate(&self, scores: &ScoreMatrix, aggregate: Aggregate) -> Result<Interval> {
        Ok(self.aggregates(scores, &[aggregate], 0)?[0])
    }

    /// Intervals of several aggregates of one method from the same resamples (common random
    /// numbers). `stream` tells methods apart: pass a different value per method (the
    /// set-level functions use a hash of the method's name) so their resamples are independent.
    ///
    /// # Errors
    /// Invalid settings; BCa where it is not defined.
    pub fn aggregates(
        &self,
        scores: &ScoreMatrix,
        aggregates: &[Aggregate],
        stream: u64,
    ) -> Result<Vec<Interval>> {
        self.validate()?;
        let k = aggregates.len();
        let stat = |m: &ScoreMatrix, scratch: &mut Vec<f64>, out: &mut [f64]| {
            for (o, a) in out.iter_mut().zip(aggregates) {
                *o = a.compute_with(m, scratch);
            }
        };
        let mut base = vec![0.0; k];
        stat(scores, &mut Vec::new(), &mut base);
        let reps = replicates(scores, self.reps, self.seed, stream, k, stat)?;
        let jackknife = |j: usize| -> Vec<f64> {
            (0..scores.num_runs())
                .map(|r| aggregates[j].compute(&scores.without_run(r)))
                .collect()
        };
        (0..k)
            .map(|j| {
                self.interval_from(base[j], reps.column(j), || jackknife(j), scores.num_runs())
            })
            .collect()
    }

    /// The interval of any scalar statistic of one method (stream `stream`).
    ///
    /// # Errors
    /// Invalid settings; BCa where it is not defined.
    pub fn interval<F>(&self, scores: &ScoreMatrix, stream: u64, stat: F) -> Result<Interval>
    where
        F: Fn(&ScoreMatrix) -> f64 + Sync,
    {
        self.validate()?;
        let base = stat(scores);
        let reps = replicates(scores, self.reps, self.seed, stream, 1, |m, _, out| {
            out[0] = stat(m)
        })?;
        let jk = || {
            (0..scores.num_runs())
                .map(|r| stat(&scores.without_run(r)))
                .collect()
        };
        self.interval_from(base, reps.column(0), jk, scores.num_runs())
    }

    /// The probability of improvement of `x` over `y` with its interval, from rliable's
    /// `StratifiedIndependentBootstrap` (each method's runs resampled independently per task).
    /// BCa needs equal run counts (as arch) and drops run `i` from both for the jackknife.
    ///
    /// # Errors
    /// Different tasks; invalid settings; BCa where it is not defined.
    pub fn probability_of_improvement(&self, x: &ScoreMatrix, y: &ScoreMatrix) -> Result<Interval> {
        self.validate()?;
        x.check_same_tasks(y)?;
        if self.method == IntervalMethod::Bca && x.num_runs() != y.num_runs() {
            return Err(EvalError::Bca(format!(
                "the two methods have {} and {} runs; BCa needs equal run counts (as arch)",
                x.num_runs(),
                y.num_runs()
            )));
        }
        let base = pi_unchecked(x, y);
        let reps = replicates_pair(x, y, self.reps, self.seed, 0, pi_unchecked);
        let jk = || {
            (0..x.num_runs())
                .map(|r| pi_unchecked(&x.without_run(r), &y.without_run(r)))
                .collect()
        };
        self.interval_from(base, reps, jk, x.num_runs())
    }

    /// Bootstrap replicates of the probability of improvement of `x` over `y` (the resamples
    /// [`Bootstrap::probability_of_improvement`] uses).
    ///
    /// # Errors
    /// Different tasks.
    pub fn pi_replicates(&self, x: &ScoreMatrix, y: &ScoreMatrix) -> Result<Vec<f64>> {
        x.check_same_tasks(y)?;
        Ok(replicates_pair(x, y, self.reps, self.seed, 0, pi_unchecked))
    }

    /// Bootstrap replicates of a `k`-valued statistic of one method, for callers that need the
    /// whole distribution (performance profiles, custom intervals).
    ///
    /// # Errors
    /// `reps × k` values that cannot be allocated.
    pub fn replicates<F>(
        &self,
        scores: &ScoreMatrix,
        stream: u64,
        k: usize,
        stat: F,
    ) -> Result<Replicates>
    where
        F: Fn(&ScoreMatrix, &mut Vec<f64>, &mut [f64]) + Sync,
    {
        replicates(scores, self.reps, self.seed, stream, k, stat)
    }

    /// The interval from replicates `values` of a statistic with point estimate `base`;
    /// `jackknife` is called only for BCa.
    pub(crate) fn interval_from(
        &self,
        base: f64,
        mut values: Vec<f64>,
        jackknife: impl FnOnce() -> Vec<f64>,
        runs: usize,
    ) -> Result<Interval> {
        if !base.is_finite() || values.iter().any(|v| !v.is_finite()) {
            return Err(EvalError::InvalidParameter(format!(
                "the statistic is not finite (point estimate {base}) on finite scores: \
                 they overflow it (rescale them, e.g. normalise)"
            )));
        }
        let alpha = (1.0 - self.confidence) / 2.0;
        let (p_lo, p_hi) = match self.method {
            IntervalMethod::Percentile => (alpha, 1.0 - alpha),
            IntervalMethod::Bca => {
                if runs < 2 {
                    return Err(EvalError::Bca("the jackknife needs at least 2 runs".into()));
                }
                let b = bca_bias(base, &values)?;
                let a = bca_acceleration(&jackknife())?;
                bca_levels(b, a, self.confidence)
            }
        };
        values.sort_unstable_by(f64::total_cmp);
        Ok(Interval {
            point: base,
            lo: percentile_sorted(&values, p_lo),
            hi: percentile_sorted(&values, p_hi),
        })
    }
}

/// arch's `_bca_bias`: Φ⁻¹ of the share of replicates strictly below the point estimate.
///
/// Replicates equal to the estimate up to rounding (relative 1e-12) do not count as below.
/// arch compares bit patterns, so for statistics with atoms (tied scores, PI, medians) its
/// share depends on numpy's summation order; ours depends only on the values.
///
/// # Errors
/// [`EvalError::Bca`] when that share is 0 or 1.
pub fn bca_bias(base: f64, values: &[f64]) -> Result<f64> {
    let below = base - 1e-12 * base.abs();
    let p = values.iter().filter(|&&v| v < below).count() as f64 / values.len() as f64;
    if p <= 0.0 || p >= 1.0 {
        return Err(EvalError::Bca(format!(
            "the share of replicates below the estimate is {p}, so the bias cannot be corrected"
        )));
    }
    Ok(normal::ppf(p))
}

/// arch's `_get_acceleration`: `Σu³ / (6 (Σu²)^{3/2})` with `u = mean(jk) − jk`.
///
/// # Errors
/// [`EvalError::Bca`] when the jackknife variance is zero or too small.
pub fn bca_acceleration(jackknife: &[f64]) -> Result<f64> {
    let mean = jackknife.iter().sum::<f64>() / jackknife.len() as f64;
    let (mut s2, mut s3) = (0.0, 0.0);
    for &j in jackknife {
        let u = mean - j;
        s2 += u * u;
        s3 += u * u * u;
    }
    let denom = 6.0 * s2.powf(1.5);
    if denom == 0.0 || denom < s3.abs() * f64::EPSILON {
        return Err(EvalError::Bca(format!(
            "jackknife variance estimate {denom} is too small"
        )));
    }
    Ok(s3 / denom)
}

/// The BCa percentile levels `Φ(b + (b + z)/(1 − a(b + z)))` at `z = Φ⁻¹(α/2), Φ⁻¹(1 − α/2)`.
pub fn bca_levels(bias: f64, acceleration: f64, confidence: f64) -> (f64, f64) {
    let alpha = (1.0 - confidence) / 2.0;
    let level = |p: f64| {
        let z = normal::ppf(p);
        normal::cdf(bias + (bias + z) / (1.0 - acceleration * (bias + z)))
    };
    (level(alpha), level(1.0 - alpha))
}

/// `numpy.percentile(values, 100 p)` with linear interpolation, on sorted values.
pub fn percentile_sorted(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    let h = (n - 1) as f64 * p.clamp(0.0, 1.0);
    let i = h.floor() as usize;
    if i + 1 >= n {
        return sorted[n - 1];
    }
    let t = h - i as f64;
    let (a, b) = (sorted[i], sorted[i + 1]);
    // numpy's _lerp: stable at both ends.
    if t >= 0.5 {
        b - (b - a) * (1.0 - t)
    } else {
        a + (b - a) * t
    }
}

/// The RNG of block `block` of stream `stream`.
fn block_rng(seed: u64, stream: u64, block: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(seed ^ splitmix64(stream)));
    rng.set_stream(block as u64);
    rng
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A stable stream id for a name (FNV-1a), so a method's resamples do not depend on which
/// other methods are in the set.
pub fn stream_of(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Draws one stratified resample of `src` into `dst` (same shape).
#[inline]
fn resample_into(src: &ScoreMatrix, dst: &mut ScoreMatrix, rng: &mut ChaCha8Rng) {
    let n = src.num_runs();
    let from = src.values();
    let to = dst.values_mut();
    if n == 1 {
        to.copy_from_slice(from);
        return;
    }
    for (src_task, dst_task) in from.chunks_exact(n).zip(to.chunks_exact_mut(n)) {
        for d in dst_task.iter_mut() {
            *d = src_task[rng.random_range(0..n)];
        }
    }
}

fn replicates<F>(
    scores: &ScoreMatrix,
    reps: usize,
    seed: u64,
    stream: u64,
    k: usize,
    stat: F,
) -> Result<Replicates>
where
    F: Fn(&ScoreMatrix, &mut Vec<f64>, &mut [f64]) + Sync,
{
    let len = reps.checked_mul(k).ok_or_else(|| {
        EvalError::InvalidParameter(format!(
            "{reps} resamples × {k} statistics do not fit in memory"
        ))
    })?;
    let mut data = vec![0.0; len];
    if k > 0 {
        data.par_chunks_mut(BLOCK * k).enumerate().for_each_init(
            || (scores.clone(), Vec::new()),
            |(buf, scratch), (block, chunk)| {
                let mut rng = block_rng(seed, stream, block);
                for out in chunk.chunks_exact_mut(k) {
                    resample_into(scores, buf, &mut rng);
                    stat(buf, scratch, out);
                }
            },
        );
    }
    Ok(Replicates { k, data })
}

fn replicates_pair<F>(
    x: &ScoreMatrix,
    y: &ScoreMatrix,
    reps: usize,
    seed: u64,
    stream: u64,
    stat: F,
) -> Vec<f64>
where
    F: Fn(&ScoreMatrix, &ScoreMatrix) -> f64 + Sync,
{
    let mut data = vec![0.0; reps];
    data.par_chunks_mut(BLOCK).enumerate().for_each_init(
        || (x.clone(), y.clone()),
        |(bx, by), (block, chunk)| {
            let mut rng = block_rng(seed, stream, block);
            for out in chunk.iter_mut() {
                resample_into(x, bx, &mut rng);
                resample_into(y, by, &mut rng);
                *out = stat(bx, by);
            }
        },
    );
    data
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Finite scores whose aggregate overflows, and a resample count whose buffer cannot be
    /// sized, are errors, not infinite intervals or a wrapped allocation.
    #[test]
    fn non_finite_aggregates_and_oversized_resamples_are_errors() {
        let m = ScoreMatrix::from_rows(&[vec![1.7e308, 1.7e308], vec![1.7e308, 1.7e308]]).unwrap();
        let e = Bootstrap::default()
            .aggregate(&m, Aggregate::Mean)
            .unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
        let ok = ScoreMatrix::from_rows(&[vec![0.1, 0.2], vec![0.3, 0.4]]).unwrap();
        let huge = Bootstrap {
            reps: usize::MAX / 2,
            ..Bootstrap::default()
        };
        let e = huge.replicates(&ok, 0, 3, |_, _, _| {}).unwrap_err();
        assert!(e.to_string().contains("do not fit"), "{e}");
    }

    #[test]
    fn percentile_matches_numpy_linear() {
        let v = [1.0, 2.0, 3.0, 4.0, 10.0];
        // numpy.percentile(v, [2.5, 50, 97.5]) = [1.1, 3.0, 9.4]
        assert!((percentile_sorted(&v, 0.025) - 1.1).abs() < 1e-12);
        assert_eq!(percentile_sorted(&v, 0.5), 3.0);
        assert!((percentile_sorted(&v, 0.975) - 9.4).abs() < 1e-12);
    }

    #[test]
    fn replicates_do_not_depend_on_thread_count() {
        let m = ScoreMatrix::from_rows(&[vec![0.1, 0.5], vec![0.2, 0.9], vec![0.7, 0.3]]).unwrap();
        let bs = Bootstrap {
            reps: 3 * BLOCK + 7,
            ..Bootstrap::default()
        };
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let a = one.install(|| bs.aggregate(&m, Aggregate::Iqm).unwrap());
        let b = bs.aggregate(&m, Aggregate::Iqm).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn bca_rejects_constant_scores() {
        let m = ScoreMatrix::from_rows(&[vec![1.0, 1.0], vec![1.0, 1.0]]).unwrap();
        let bs = Bootstrap {
            reps: 100,
            method: IntervalMethod::Bca,
            ..Bootstrap::default()
        };
        assert!(matches!(
            bs.aggregate(&m, Aggregate::Mean),
            Err(EvalError::Bca(_))
        ));
    }
}
