//! prop:surrogate (the I-ELBO as a regret surrogate) as stated, and the two inequalities that do
//! hold in its place.
//!
//! The proposition bounds `E_ρ[IPM(P, P̂)]` by `sqrt(σ²/2) · sqrt(E_ρ[KL(P ‖ P̂)])` for Gaussian
//! transitions with isotropic noise `σ²`, citing Pinsker. For the class `||f||∞ <= 1` of def:ipm,
//! Pinsker gives `IPM = 2·TV <= sqrt(2·KL)` with no σ: the stated constant fails for small σ
//! (equal-variance Gaussians with `|Δμ| ≪ σ < 1.59` already break it). A σ-dependent constant
//! belongs to the 1-Lipschitz class, whose IPM is W1: Talagrand's transport inequality for a
//! Gaussian reference gives `W1 <= W2 <= sqrt(2 σ²_max · KL)`, with `sqrt(2σ²)`, not `sqrt(σ²/2)`.
//!
//! Each function takes weights `ρ` over the pairs `(P(·|s,a), P̂(·|s,a))`; pass `&[1.0]` and one
//! pair for a single comparison. Jensen's inequality moves the square root outside the expectation.

use super::metrics::check_distribution;
use super::{
    gaussian_tv, ipm_unit_ball, kl_diag_gaussian, kl_divergence, w2_diag_gaussian, Comparison,
    DiagGaussian, Result, TheoryError,
};

/// Pinsker for discrete rows: `IPM(p, q) = 2·TV(p, q) <= sqrt(2·KL(p ‖ q))`.
pub fn pinsker(p: &[f64], q: &[f64]) -> Result<Comparison> {
    Ok(Comparison::at_most(
        ipm_unit_ball(p, q)?,
        (2.0 * kl_divergence(p, q)?).sqrt(),
    ))
}

/// Talagrand's transport inequality for the Gaussian reference `q`:
/// `W2(p, q) <= sqrt(2 σ²_max(q) · KL(p ‖ q))`, an equality for isotropic Gaussians with equal
/// variances.
pub fn talagrand(p: &DiagGaussian, q: &DiagGaussian) -> Result<Comparison> {
    let rhs = (2.0 * q.max_variance() * kl_diag_gaussian(p, q)?).sqrt();
    Ok(Comparison::at_most(w2_diag_gaussian(p, q)?, rhs))
}

fn check_weights(weights: &[f64], pairs: &[(DiagGaussian, DiagGaussian)]) -> Result<()> {
    if weights.len() != pairs.len() {
        return Err(TheoryError::Shape {
            what: "weights",
            expected: (pairs.len(), 1),
            found: (weights.len(), 1),
        });
    }
    check_distribution("weights", 0, weights)
}

/// `(E_ρ[2·TV], E_ρ[KL])` over the pairs.
fn expected_ipm_and_kl(
    weights: &[f64],
    pairs: &[(DiagGaussian, DiagGaussian)],
) -> Result<(f64, f64)> {
    check_weights(weights, pairs)?;
    let (mut ipm, mut kl) = (0.0, 0.0);
    for (w, (p, q)) in weights.iter().zip(pairs) {
        ipm += w * 2.0 * gaussian_tv(p, q)?;
        kl += w * kl_diag_gaussian(p, q)?;
    }
    Ok((ipm, kl))
}

/// prop:surrogate exactly as stated:
/// `E_ρ[IPM(P, P̂)] <= sqrt(σ²/2) · sqrt(E_ρ[KL(P ‖ P̂)])`, with IPM over `||f||∞ <= 1`
/// (`= 2·TV`). **False in general** (small σ).
///
/// All Gaussians must be isotropic with one shared variance `σ²`, as the proposition assumes;
/// otherwise [`TheoryError::Premise`].
pub fn surrogate_as_stated(
    weights: &[f64],
    pairs: &[(DiagGaussian, DiagGaussian)],
) -> Result<Comparison> {
    let sigma2 = shared_isotropic_variance(pairs)?;
    let (ipm, kl) = expected_ipm_and_kl(weights, pairs)?;
    Ok(Comparison::at_most(ipm, (0.5 * sigma2).sqrt() * kl.sqrt()))
}

/// The Pinsker form that replaces prop:surrogate for `||f||∞ <= 1`:
/// `E_ρ[IPM] = E_ρ[2·TV] <= sqrt(2 · E_ρ[KL])`. Needs pairs whose TV has a closed form (see
/// [`gaussian_tv`]: equal covariances, or one dimension).
pub fn surrogate_pinsker(
    weights: &[f64],
    pairs: &[(DiagGaussian, DiagGaussian)],
) -> Result<Comparison> {
    let (ipm, kl) = expected_ipm_and_kl(weights, pairs)?;
    Ok(Comparison::at_most(ipm, (2.0 * kl).sqrt()))
}

/// The Lipschitz-class form with a σ-dependent constant:
/// `E_ρ[W1] <= E_ρ[W2] <= sqrt(2 σ²_max · E_ρ[KL(P ‖ P̂)])`, `σ²_max` the largest variance of any
/// reference Gaussian `P̂`. The left side returned is `E_ρ[W2]`.
pub fn surrogate_talagrand(
    weights: &[f64],
    pairs: &[(DiagGaussian, DiagGaussian)],
) -> Result<Comparison> {
    check_weights(weights, pairs)?;
    let (mut w2, mut kl, mut sigma2_max) = (0.0, 0.0, 0.0_f64);
    for (w, (p, q)) in weights.iter().zip(pairs) {
        w2 += w * w2_diag_gaussian(p, q)?;
        kl += w * kl_diag_gaussian(p, q)?;
        sigma2_max = sigma2_max.max(q.max_variance());
    }
    Ok(Comparison::at_most(w2, (2.0 * sigma2_max * kl).sqrt()))
}

/// The single variance shared by every coordinate of every Gaussian in `pairs`.
fn shared_isotropic_variance(pairs: &[(DiagGaussian, DiagGaussian)]) -> Result<f64> {
    const PREMISE: TheoryError = TheoryError::Premise {
        statement: "prop:surrogate",
        reason: "all Gaussians must be isotropic with one shared variance",
    };
    let first = pairs.first().ok_or(PREMISE)?.0.variance()[0];
    let all_equal = pairs
        .iter()
        .flat_map(|(p, q)| p.variance().iter().chain(q.variance()))
        .all(|&v| v == first);
    if all_equal {
        Ok(first)
    } else {
        Err(PREMISE)
    }
}
