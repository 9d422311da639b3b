//! Mixtures of K diagonal Gaussians: density, sampling, and entropy by Monte Carlo and by the
//! pairwise-distance bounds of Kolchinsky & Tracey (2017).
//!
//! For a mixture `p = Σ_i c_i p_i` and a pairwise distance `D`, Kolchinsky & Tracey define
//! `Ĥ_D = Σ_i c_i H(p_i) − Σ_i c_i ln Σ_j c_j exp(−D(p_i ‖ p_j))`.
//! With the Bhattacharyya distance `Ĥ_BD ≤ H(p)`; with the KL divergence `H(p) ≤ Ĥ_KL`.
//! Both are exact when all members coincide, and `Ĥ_KL ≤ Σ c_i H(p_i) + H(c)`.

use candle_core::{DType, Tensor};

use crate::{DiagGaussian, Error, Noise, Result};

/// A finite mixture of diagonal Gaussians whose members are stacked along dim 0: `[K, ..., D]`.
#[derive(Clone, Debug)]
pub struct GaussianMixture {
    members: DiagGaussian,
    log_weights: Vec<f64>,
}

/// A Monte Carlo estimate: the mean of the draws and its standard error, both `[...]`.
#[derive(Clone, Debug)]
pub struct McEstimate {
    /// The sample mean.
    pub mean: Tensor,
    /// The standard error of the mean (sample std / √S).
    pub std_err: Tensor,
}

/// Which pairwise distance a Kolchinsky–Tracey estimate uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PairwiseDistance {
    /// Bhattacharyya distance: the estimate is a lower bound on the entropy.
    Bhattacharyya,
    /// KL divergence: the estimate is an upper bound on the entropy.
    Kl,
}

impl GaussianMixture {
    /// A uniform mixture of the members stacked along dim 0 of `members` (`[K, ..., D]`).
    pub fn uniform(members: DiagGaussian) -> Result<Self> {
        if members.batch_dims().is_empty() {
            return Err(Error::shape(
                "mixture members",
                "[K, ..., D]",
                members.mean().dims(),
            ));
        }
        let k = members.batch_dims()[0];
        if k == 0 {
            return Err(Error::invalid("mixture", "K must be at least 1"));
        }
        let lw = -(k as f64).ln();
        Ok(Self {
            members,
            log_weights: vec![lw; k],
        })
    }

    /// A mixture with the given weights (non-negative, summing to one within 1e-9).
    pub fn weighted(members: DiagGaussian, weights: &[f64]) -> Result<Self> {
        let mut m = Self::uniform(members)?;
        if weights.len() != m.k() {
            return Err(Error::shape("mixture weights", m.k(), weights.len()));
        }
        let sum: f64 = weights.iter().sum();
        if weights.iter().any(|w| !w.is_finite() || *w < 0.0) || (sum - 1.0).abs() > 1e-9 {
            return Err(Error::invalid(
                "mixture weights",
                format!("{weights:?} is not a distribution"),
            ));
        }
        m.log_weights = weights.iter().map(|w| w.ln()).collect();
        Ok(m)
    }

    /// The number of members K.
    pub fn k(&self) -> usize {
        self.log_weights.len()
    }

    /// The stacked members `[K, ..., D]`.
    pub fn members(&self) -> &DiagGaussian {
        &self.members
    }

    /// The mixture weights.
    pub fn weights(&self) -> Vec<f64> {
        self.log_weights.iter().map(|w| w.exp()).collect()
    }

    /// Log-weights shaped `[K, 1, ..., 1]` to broadcast against a tensor of rank `rank` whose
    /// dim `axis` is the member dim.
    fn log_weight_tensor(&self, rank: usize, axis: usize, like: &Tensor) -> Result<Tensor> {
        let mut shape = vec![1usize; rank];
        shape[axis] = self.k();
        let t = Tensor::from_vec(self.log_weights.clone(), shape, like.device())?;
        Ok(t.to_dtype(like.dtype())?)
    }

    /// `ln p(x)` for `x` of shape `[S, ..., D]` (S draws per batch position) or `[..., D]`.
    pub fn log_prob(&self, x: &Tensor) -> Result<Tensor> {
        let member_rank = self.members.mean().rank();
        let (x, squeeze) = if x.rank() == member_rank - 1 {
            (x.unsqueeze(0)?, true)
        } else if x.rank() == member_rank {
            (x.clone(), false)
        } else {
            return Err(Error::shape(
                "mixture log_prob input",
                "[S, ..., D] or [..., D]",
                x.dims(),
            ));
        };
        // x: [S, 1, ..., D] against members [1, K, ..., D] → per-member log-probs [S, K, ...].
        let lp = self.members.unsqueeze(0)?.log_prob(&x.unsqueeze(1)?)?;
        let lw = self.log_weight_tensor(lp.rank(), 1, &lp)?;
        let out = lp.broadcast_add(&lw)?.log_sum_exp(1)?;
        Ok(if squeeze { out.squeeze(0)? } else { out })
    }

    /// `S` draws from the mixture: `[S, ..., D]` (member chosen per draw and position).
    pub fn sample(&self, samples: usize, noise: &mut Noise) -> Result<Tensor> {
        let mean = self.members.mean();
        let mut dims = vec![samples];
        dims.extend_from_slice(mean.dims());
        let eps = noise.randn(dims.as_slice(), mean.dtype(), mean.device())?;
        // every member's draw, [S, K, ..., D]
        let all = eps
            .broadcast_mul(&self.members.std().unsqueeze(0)?)?
            .broadcast_add(&mean.unsqueeze(0)?)?;
        // member choice per (draw, position) by inverse CDF on the weights
        let mut choice_dims = dims.clone();
        *choice_dims.last_mut().expect("rank ≥ 2") = 1;
        let positions: usize = choice_dims.iter().product::<usize>() / self.k();
        let weights = self.weights();
        let mut onehot = vec![0f64; choice_dims.iter().product()];
        let per_member = positions / samples; // positions per draw and member
        for s in 0..samples {
            for p in 0..per_member {
                let u: f64 = rand::Rng::random(noise.rng());
                let mut acc = 0.0;
                let mut pick = self.k() - 1;
                for (i, w) in weights.iter().enumerate() {
                    acc += w;
                    if u < acc {
                        pick = i;
                        break;
                    }
                }
                onehot[(s * self.k() + pick) * per_member + p] = 1.0;
            }
        }
        let mask = Tensor::from_vec(onehot, choice_dims, mean.device())?.to_dtype(mean.dtype())?;
        Ok(all.broadcast_mul(&mask)?.sum(1)?)
    }

    /// `Σ_i c_i H(p_i)`, `[...]`.
    pub fn mean_member_entropy(&self) -> Result<Tensor> {
        let h = self.members.entropy()?; // [K, ...]
        self.weighted_sum_over_members(&h)
    }

    fn weighted_sum_over_members(&self, x: &Tensor) -> Result<Tensor> {
        let w = self.log_weight_tensor(x.rank(), 0, x)?.exp()?;
        Ok(x.broadcast_mul(&w)?.sum(0)?)
    }

    /// The pairwise distances `D(p_i ‖ p_j)`, `[K, K, ...]`.
    pub fn pairwise(&self, distance: PairwiseDistance) -> Result<Tensor> {
        let a = self.members.unsqueeze(1)?; // i: [K, 1, ..., D]
        let b = self.members.unsqueeze(0)?; // j: [1, K, ..., D]
        match distance {
            PairwiseDistance::Bhattacharyya => a.bhattacharyya(&b),
            PairwiseDistance::Kl => a.kl(&b),
        }
    }

    /// `−Σ_i c_i ln Σ_j c_j exp(−D_ij)`: the mixture's entropy in excess of its mean member
    /// entropy according to the pairwise estimate, `[...]`; `≥ 0`, `0` for identical members,
    /// and `≤ H(c)` (`ln K` for uniform weights).
    pub fn pairwise_excess(&self, distance: PairwiseDistance) -> Result<Tensor> {
        let d = self.pairwise(distance)?; // [K, K, ...]
        let lw_j = self.log_weight_tensor(d.rank(), 1, &d)?;
        let inner = lw_j.broadcast_sub(&d)?.log_sum_exp(1)?; // [K, ...]
        Ok(self.weighted_sum_over_members(&inner)?.neg()?)
    }

    /// Kolchinsky & Tracey's entropy estimate with the given distance, `[...]`.
    pub fn entropy_pairwise(&self, distance: PairwiseDistance) -> Result<Tensor> {
        Ok((self.mean_member_entropy()? + self.pairwise_excess(distance)?)?)
    }

    /// The Bhattacharyya-based lower bound on the entropy.
    pub fn entropy_lower_bound(&self) -> Result<Tensor> {
        self.entropy_pairwise(PairwiseDistance::Bhattacharyya)
    }

    /// The KL-based upper bound on the entropy.
    pub fn entropy_upper_bound(&self) -> Result<Tensor> {
        self.entropy_pairwise(PairwiseDistance::Kl)
    }

    /// The entropy `−E[ln p(x)]` by Monte Carlo with `samples` draws from `noise`.
    pub fn entropy_mc(&self, samples: usize, noise: &mut Noise) -> Result<McEstimate> {
        if samples < 2 {
            return Err(Error::invalid("Monte Carlo samples", "need at least 2"));
        }
        let x = self.sample(samples, noise)?;
        let nlp = self.log_prob(&x)?.neg()?; // [S, ...]
        mc_estimate(&nlp)
    }
}

/// Mean and standard error over dim 0 of a tensor of draws `[S, ...]`.
pub fn mc_estimate(draws: &Tensor) -> Result<McEstimate> {
    let s = draws.dim(0)?;
    if s < 2 {
        return Err(Error::invalid("Monte Carlo samples", "need at least 2"));
    }
    let draws = if draws.dtype() == DType::F64 {
        draws.clone()
    } else {
        draws.to_dtype(DType::F32)?
    };
    let mean = draws.mean(0)?;
    let centred = draws.broadcast_sub(&mean.unsqueeze(0)?)?;
    let var = (centred.sqr()?.sum(0)? / (s as f64 - 1.0))?;
    let std_err = (var.sqrt()? / (s as f64).sqrt())?;
    Ok(McEstimate { mean, std_err })
}
