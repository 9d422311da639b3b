//! Distances between distributions: discrete rows and Gaussians.
//!
//! For discrete distributions on a finite set, the IPM of def:ipm over the class
//! `{f : ||f||∞ <= 1}` is attained at `f = sign(p - q)`, so it equals `Σ|p - q| = 2·TV`.
//! For Gaussians the closed forms of KL, TV (shared covariance or one dimension), W1 (one dimension)
//! and W2 (diagonal covariances) are given.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

use super::{Result, TheoryError};

/// Tolerance on the sum of a probability vector.
pub(crate) const SUM_TOL: f64 = 1e-9;

/// Checks that `p` is finite, non-negative and sums to one within [`SUM_TOL`].
pub(crate) fn check_distribution(what: &'static str, row: usize, p: &[f64]) -> Result<()> {
    let mut sum = 0.0;
    for (index, &x) in p.iter().enumerate() {
        if !x.is_finite() {
            return Err(TheoryError::NonFinite { what, index });
        }
        if x < 0.0 {
            return Err(TheoryError::NegativeProbability {
                what,
                index,
                value: x,
            });
        }
        sum += x;
    }
    if (sum - 1.0).abs() > SUM_TOL {
        return Err(TheoryError::NotStochastic { what, row, sum });
    }
    Ok(())
}

fn check_pair(p: &[f64], q: &[f64]) -> Result<()> {
    if p.len() != q.len() {
        return Err(TheoryError::Shape {
            what: "q",
            expected: (p.len(), 1),
            found: (q.len(), 1),
        });
    }
    check_distribution("p", 0, p)?;
    check_distribution("q", 0, q)
}

/// Total variation `½ Σ|p - q|` between two probability vectors.
pub fn total_variation(p: &[f64], q: &[f64]) -> Result<f64> {
    Ok(0.5 * ipm_unit_ball(p, q)?)
}

/// The IPM of def:ipm over `{f : ||f||∞ <= 1}` between two probability vectors: `Σ|p - q|`.
///
/// ```
/// use girl_trust::theory::{ipm_unit_ball, total_variation};
///
/// let (p, q) = ([0.5, 0.5], [0.9, 0.1]);
/// assert!((ipm_unit_ball(&p, &q)? - 0.8).abs() < 1e-15);
/// assert!((ipm_unit_ball(&p, &q)? - 2.0 * total_variation(&p, &q)?).abs() < 1e-15);
/// # Ok::<(), girl_trust::theory::TheoryError>(())
/// ```
pub fn ipm_unit_ball(p: &[f64], q: &[f64]) -> Result<f64> {
    check_pair(p, q)?;
    Ok(p.iter().zip(q).map(|(a, b)| (a - b).abs()).sum())
}

/// `Σ|p - q|` without validation, for rows already checked by their owner.
pub(crate) fn l1_unchecked(p: &[f64], q: &[f64]) -> f64 {
    p.iter().zip(q).map(|(a, b)| (a - b).abs()).sum()
}

/// Discrete KL divergence `KL(p ‖ q) = Σ p ln(p/q)`, infinite where `q = 0 < p`.
pub fn kl_divergence(p: &[f64], q: &[f64]) -> Result<f64> {
    check_pair(p, q)?;
    let mut kl = 0.0;
    for (&a, &b) in p.iter().zip(q) {
        if a == 0.0 {
            continue;
        }
        if b == 0.0 {
            return Ok(f64::INFINITY);
        }
        kl += a * (a / b).ln();
    }
    // Rounding can leave a tiny negative value for p ≈ q.
    Ok(kl.max(0.0))
}

/// A Gaussian with diagonal covariance `N(mean, diag(variance))`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiagGaussian {
    mean: Vec<f64>,
    variance: Vec<f64>,
}

impl DiagGaussian {
    /// A diagonal Gaussian; means must be finite and variances finite and positive.
    pub fn new(mean: Vec<f64>, variance: Vec<f64>) -> Result<Self> {
        if mean.is_empty() || mean.len() != variance.len() {
            return Err(TheoryError::Shape {
                what: "variance",
                expected: (mean.len().max(1), 1),
                found: (variance.len(), 1),
            });
        }
        if let Some(index) = mean.iter().position(|m| !m.is_finite()) {
            return Err(TheoryError::NonFinite {
                what: "mean",
                index,
            });
        }
        if let Some(&value) = variance.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(TheoryError::InvalidParameter {
                what: "variance",
                requirement: "finite and positive",
                value,
            });
        }
        Ok(Self { mean, variance })
    }

    /// An isotropic Gaussian `N(mean, variance · I)`.
    pub fn isotropic(mean: Vec<f64>, variance: f64) -> Result<Self> {
        let dim = mean.len();
        Self::new(mean, vec![variance; dim])
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Mean vector.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Diagonal of the covariance.
    pub fn variance(&self) -> &[f64] {
        &self.variance
    }

    /// Largest variance, the constant of Talagrand's inequality when this Gaussian is the
    /// reference measure.
    pub fn max_variance(&self) -> f64 {
        self.variance.iter().copied().fold(0.0, f64::max)
    }

    fn check_same_dim(&self, other: &Self) -> Result<()> {
        if self.dim() == other.dim() {
            Ok(())
        } else {
            Err(TheoryError::Shape {
                what: "gaussian",
                expected: (self.dim(), 1),
                found: (other.dim(), 1),
            })
        }
    }
}

/// `KL(p ‖ q)` between diagonal Gaussians:
/// `½ Σ_i [v_p/v_q + (μ_q - μ_p)²/v_q - 1 + ln(v_q/v_p)]`.
pub fn kl_diag_gaussian(p: &DiagGaussian, q: &DiagGaussian) -> Result<f64> {
    p.check_same_dim(q)?;
    let kl: f64 = (0..p.dim())
        .map(|i| {
            let (vp, vq) = (p.variance[i], q.variance[i]);
            let d = q.mean[i] - p.mean[i];
            0.5 * (vp / vq + d * d / vq - 1.0 + (vq / vp).ln())
        })
        .sum();
    Ok(kl.max(0.0))
}

/// 2-Wasserstein distance between diagonal Gaussians: `sqrt(||μ_p - μ_q||² + ||σ_p - σ_q||²)`.
pub fn w2_diag_gaussian(p: &DiagGaussian, q: &DiagGaussian) -> Result<f64> {
    p.check_same_dim(q)?;
    let sq: f64 = (0..p.dim())
        .map(|i| {
            let dm = p.mean[i] - q.mean[i];
            let ds = p.variance[i].sqrt() - q.variance[i].sqrt();
            dm * dm + ds * ds
        })
        .sum();
    Ok(sq.sqrt())
}

fn check_scalar_gaussian(mean: f64, var: f64) -> Result<()> {
    DiagGaussian::new(vec![mean], vec![var]).map(|_| ())
}

/// Standard normal CDF through `libm::erf`.
fn normal_cdf(z: f64) -> f64 {
    0.5 * (1.0 + libm::erf(z * FRAC_1_SQRT_2))
}

/// Total variation between `N(mean_p, var_p)` and `N(mean_q, var_q)` in closed form.
///
/// The densities cross at the roots `x₁ <= x₂` of a quadratic (one root for equal variances), and
/// `TV = |[F_p(x₂) - F_p(x₁)] - [F_q(x₂) - F_q(x₁)]|` with `F` the normal CDF.
pub fn gaussian_tv_1d(mean_p: f64, var_p: f64, mean_q: f64, var_q: f64) -> Result<f64> {
    check_scalar_gaussian(mean_p, var_p)?;
    check_scalar_gaussian(mean_q, var_q)?;
    let (sp, sq) = (var_p.sqrt(), var_q.sqrt());
    let cdf_p = |x: f64| normal_cdf((x - mean_p) / sp);
    let cdf_q = |x: f64| normal_cdf((x - mean_q) / sq);
    // log p(x) = log q(x)  <=>  a x² + b x + c = 0.
    let a = 0.5 / var_p - 0.5 / var_q;
    let b = mean_q / var_q - mean_p / var_p;
    let c = 0.5 * mean_p * mean_p / var_p - 0.5 * mean_q * mean_q / var_q - (sq / sp).ln();
    let tv = if a == 0.0 {
        if b == 0.0 {
            return Ok(0.0);
        }
        let x = -c / b;
        (cdf_p(x) - cdf_q(x)).abs()
    } else {
        // Two real roots always exist for unequal variances; the stable quadratic formula keeps
        // the near-equal-variance case (a ≈ 0, one root far away) accurate.
        let disc = (b * b - 4.0 * a * c).max(0.0);
        let t = -0.5 * (b + b.signum() * disc.sqrt());
        let (r1, r2) = if t == 0.0 {
            let r = (-c / a).max(0.0).sqrt();
            (-r, r)
        } else {
            (t / a, c / t)
        };
        let (x1, x2) = (r1.min(r2), r1.max(r2));
        ((cdf_p(x2) - cdf_p(x1)) - (cdf_q(x2) - cdf_q(x1))).abs()
    };
    Ok(tv.clamp(0.0, 1.0))
}

/// Total variation between two Gaussians where a closed form exists: equal covariances (any
/// dimension; `TV = erf(Δ_M / (2√2))` with `Δ_M` the Mahalanobis distance of the means) or one
/// dimension (see [`gaussian_tv_1d`]). Other cases return [`TheoryError::Unsupported`].
pub fn gaussian_tv(p: &DiagGaussian, q: &DiagGaussian) -> Result<f64> {
    p.check_same_dim(q)?;
    if p.variance == q.variance {
        let maha_sq: f64 = (0..p.dim())
            .map(|i| (p.mean[i] - q.mean[i]).powi(2) / p.variance[i])
            .sum();
        return Ok(libm::erf(0.5 * maha_sq.sqrt() * FRAC_1_SQRT_2));
    }
    if p.dim() == 1 {
        return gaussian_tv_1d(p.mean[0], p.variance[0], q.mean[0], q.variance[0]);
    }
    Err(TheoryError::Unsupported(
        "total variation between Gaussians with different covariances in more than one dimension",
    ))
}

/// 1-Wasserstein distance between `N(mean_p, var_p)` and `N(mean_q, var_q)` in closed form.
///
/// In one dimension the monotone coupling is optimal, so `W1 = E|Δ + (σ_p - σ_q) Z|` for a standard
/// normal `Z`, the mean of a folded normal: `b √(2/π) exp(-Δ²/2b²) + Δ erf(Δ/(√2 b))` with
/// `Δ = μ_p - μ_q`, `b = |σ_p - σ_q|`.
pub fn w1_gaussian_1d(mean_p: f64, var_p: f64, mean_q: f64, var_q: f64) -> Result<f64> {
    check_scalar_gaussian(mean_p, var_p)?;
    check_scalar_gaussian(mean_q, var_q)?;
    let delta = (mean_p - mean_q).abs();
    let b = (var_p.sqrt() - var_q.sqrt()).abs();
    if b == 0.0 {
        return Ok(delta);
    }
    let folded = b * (2.0 / PI).sqrt() * (-0.5 * (delta / b).powi(2)).exp()
        + delta * libm::erf(delta / b * FRAC_1_SQRT_2);
    Ok(folded)
}
