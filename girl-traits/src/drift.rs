//! The trust region's three signals: the drift Δ_t (eq:drift), the ensemble's expected
//! information gain EIG_t (eq:eig) and the relative performance loss RPL_t (eq:rpl).
//!
//! **Which prior enters Δ_t with K members.** GIRL uses the mean of the members' KLs,
//! `Δ_t = (1/K) Σ_k KL(q ‖ p_k)`. Every member is then trained towards the posterior (the
//! mixture KL would let members specialise and still score well), it has a closed form, and by
//! convexity of KL in its second argument it upper-bounds `KL(q ‖ (1/K) Σ_k p_k)`: keeping it
//! under δ keeps the mixture's drift under δ too. With K = 1 it is eq:drift exactly.

use serde::{Deserialize, Serialize};

use crate::{ensure_finite, mixture::mc_estimate, DiagGaussian, Error, GaussianMixture, Noise};
use crate::{PairwiseDistance, Result};
use candle_core::Tensor;

/// How EIG (a mixture entropy minus the mean member entropy) is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EigEstimator {
    /// Kolchinsky–Tracey with the Bhattacharyya distance: a lower bound on EIG, closed form,
    /// differentiable. The default.
    #[default]
    Bhattacharyya,
    /// Kolchinsky–Tracey with the KL divergence: an upper bound on EIG.
    PairwiseKl,
    /// Monte Carlo over draws from the mixture (seeded through [`Noise`]).
    MonteCarlo {
        /// Draws per position.
        samples: usize,
    },
}

/// How RPL (the KL from the posterior to the ensemble mixture) is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RplEstimator {
    /// The variational upper bound `−ln Σ_k c_k exp(−KL(q ‖ p_k))` (exact for K = 1, tighter
    /// than `Σ_k c_k KL(q ‖ p_k)`); closed form. The default.
    #[default]
    Variational,
    /// Monte Carlo `E_q[ln q(z) − ln p(z)]` (seeded through [`Noise`]).
    MonteCarlo {
        /// Draws per position.
        samples: usize,
    },
}

fn check_pair(posterior: &DiagGaussian, members: &DiagGaussian) -> Result<()> {
    let pd = posterior.mean().dims();
    let md = members.mean().dims();
    if md.len() != pd.len() + 1 || &md[1..] != pd {
        return Err(Error::shape(
            "prior members (with the posterior's shape after K)",
            format!("[K, {pd:?}]"),
            md,
        ));
    }
    Ok(())
}

/// Δ_t per position: the mean over members of `KL(q ‖ p_k)`, `[...]` for a posterior `[..., D]`
/// and members `[K, ..., D]`.
pub fn drift(posterior: &DiagGaussian, members: &DiagGaussian) -> Result<Tensor> {
    check_pair(posterior, members)?;
    let kl = posterior.unsqueeze(0)?.kl(members)?; // [K, ...]
    Ok(kl.mean(0)?)
}

/// EIG_t per position for members `[K, ..., D]` under a uniform mixture.
pub fn eig(members: &DiagGaussian, estimator: EigEstimator, noise: &mut Noise) -> Result<Tensor> {
    let mix = GaussianMixture::uniform(members.clone())?;
    match estimator {
        EigEstimator::Bhattacharyya => mix.pairwise_excess(PairwiseDistance::Bhattacharyya),
        EigEstimator::PairwiseKl => mix.pairwise_excess(PairwiseDistance::Kl),
        EigEstimator::MonteCarlo { samples } => {
            let h = mix.entropy_mc(samples, noise)?.mean;
            Ok((h - mix.mean_member_entropy()?)?)
        }
    }
}

/// RPL_t per position: `KL(q ‖ (1/K) Σ_k p_k)` for a posterior `[..., D]` and members `[K, ..., D]`.
pub fn rpl(
    posterior: &DiagGaussian,
    members: &DiagGaussian,
    estimator: RplEstimator,
    noise: &mut Noise,
) -> Result<Tensor> {
    check_pair(posterior, members)?;
    let mix = GaussianMixture::uniform(members.clone())?;
    match estimator {
        RplEstimator::Variational => {
            let k = mix.k() as f64;
            let kl = posterior.unsqueeze(0)?.kl(members)?; // [K, ...]
            Ok((kl.neg()?.log_sum_exp(0)? - k.ln())?.neg()?)
        }
        RplEstimator::MonteCarlo { samples } => Ok(rpl_mc(posterior, &mix, samples, noise)?.mean),
    }
}

/// RPL by Monte Carlo, with its standard error.
pub fn rpl_mc(
    posterior: &DiagGaussian,
    mix: &GaussianMixture,
    samples: usize,
    noise: &mut Noise,
) -> Result<crate::McEstimate> {
    let mut dims = vec![samples];
    dims.extend_from_slice(posterior.mean().dims());
    let eps = noise.randn(
        dims.as_slice(),
        posterior.mean().dtype(),
        posterior.mean().device(),
    )?;
    let z = eps
        .broadcast_mul(&posterior.std().unsqueeze(0)?)?
        .broadcast_add(&posterior.mean().unsqueeze(0)?)?;
    let log_q = posterior.unsqueeze(0)?.log_prob(&z)?;
    let log_p = mix.log_prob(&z)?;
    mc_estimate(&(log_q - log_p)?)
}

/// The batch statistics a trust region reads: mean Δ, EIG and RPL over a batch, and the
/// environment step at which the batch was trained on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DriftStats {
    /// `E[Δ_t]` over the batch.
    pub drift: f64,
    /// Mean EIG_t over the batch.
    pub eig: f64,
    /// Mean RPL_t over the batch.
    pub rpl: f64,
    /// Environment steps taken so far (drives the δ0 warm start).
    pub env_step: u64,
}

impl DriftStats {
    /// Rejects NaN or infinite statistics (and negative drift) with a typed error.
    pub fn validate(&self) -> Result<()> {
        ensure_finite("drift E[Δ]", self.drift)?;
        ensure_finite("EIG", self.eig)?;
        ensure_finite("RPL", self.rpl)?;
        if self.drift < 0.0 {
            return Err(Error::invalid(
                "drift E[Δ]",
                format!("{} is negative; a KL cannot be", self.drift),
            ));
        }
        Ok(())
    }

    /// Means of per-position Δ, EIG and RPL tensors, as statistics.
    pub fn from_tensors(drift: &Tensor, eig: &Tensor, rpl: &Tensor, env_step: u64) -> Result<Self> {
        let mean = |t: &Tensor| -> Result<f64> {
            Ok(t.flatten_all()?
                .to_dtype(candle_core::DType::F64)?
                .mean_all()?
                .to_scalar::<f64>()?)
        };
        let stats = Self {
            drift: mean(drift)?,
            eig: mean(eig)?,
            rpl: mean(rpl)?,
            env_step,
        };
        Ok(stats)
    }
}
