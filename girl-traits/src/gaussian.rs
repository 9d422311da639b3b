//! Diagonal Gaussians over candle tensors.
//!
//! A [`DiagGaussian`] holds a mean and a standard deviation of the same shape `[..., D]`; every
//! density quantity (log-prob, entropy, KL) is summed over the last dimension, so a batch of
//! `[B, T, D]` Gaussians gives `[B, T]` values. All operations are differentiable.

use std::f64::consts::PI;

use candle_core::{Tensor, D};

use crate::{Error, Noise, Result};

/// `ln(2π)`.
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// A Gaussian with diagonal covariance, batched over all but the last dimension.
///
/// ```
/// use candle_core::{Device, Tensor};
/// use girl_traits::DiagGaussian;
/// let p = DiagGaussian::new(
///     Tensor::new(&[[0.0f64, 1.0]], &Device::Cpu)?,
///     Tensor::new(&[[1.0f64, 2.0]], &Device::Cpu)?,
/// )?;
/// let kl = p.kl(&p)?.to_vec1::<f64>()?;
/// assert!(kl[0].abs() < 1e-12);
/// # Ok::<(), girl_traits::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct DiagGaussian {
    mean: Tensor,
    std: Tensor,
}

/// `softplus(x) = ln(1 + eˣ)`, computed stably as `max(x, 0) + ln(1 + e^{-|x|})`.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    let tail = (x.abs()?.neg()?.exp()? + 1.0)?.log()?;
    Ok((x.relu()? + tail)?)
}

impl DiagGaussian {
    /// A Gaussian from its mean and standard deviation (same shape, rank ≥ 1).
    pub fn new(mean: Tensor, std: Tensor) -> Result<Self> {
        if mean.dims() != std.dims() {
            return Err(Error::shape("DiagGaussian std", mean.dims(), std.dims()));
        }
        if mean.rank() == 0 {
            return Err(Error::shape("DiagGaussian mean", "[..., D]", mean.dims()));
        }
        if mean.dtype() != std.dtype() {
            return Err(Error::invalid(
                "DiagGaussian",
                format!("mean is {:?} but std is {:?}", mean.dtype(), std.dtype()),
            ));
        }
        Ok(Self { mean, std })
    }

    /// A Gaussian from its mean and `ln σ`.
    pub fn from_log_std(mean: Tensor, log_std: Tensor) -> Result<Self> {
        let std = log_std.exp()?;
        Self::new(mean, std)
    }

    /// Dreamer's parameterisation: `σ = softplus(raw) + min_std`, which keeps σ bounded below.
    pub fn from_raw_std(mean: Tensor, raw_std: Tensor, min_std: f64) -> Result<Self> {
        let std = (softplus(&raw_std)? + min_std)?;
        Self::new(mean, std)
    }

    /// Splits the last dimension of `params` `[..., 2D]` into mean and raw std, then
    /// applies [`DiagGaussian::from_raw_std`].
    pub fn from_params(params: &Tensor, min_std: f64) -> Result<Self> {
        let last = params.dim(D::Minus1)?;
        if last % 2 != 0 {
            return Err(Error::shape(
                "Gaussian parameters",
                "[..., 2D]",
                params.dims(),
            ));
        }
        let d = last / 2;
        let mean = params.narrow(D::Minus1, 0, d)?;
        let raw = params.narrow(D::Minus1, d, d)?;
        Self::from_raw_std(mean, raw, min_std)
    }

    /// The mean, `[..., D]`.
    pub fn mean(&self) -> &Tensor {
        &self.mean
    }

    /// The standard deviation, `[..., D]`.
    pub fn std(&self) -> &Tensor {
        &self.std
    }

    /// The variance, `[..., D]`.
    pub fn var(&self) -> Result<Tensor> {
        Ok(self.std.sqr()?)
    }

    /// The event dimension `D`.
    pub fn event_dim(&self) -> usize {
        self.mean.dims()[self.mean.rank() - 1]
    }

    /// The batch dims (all but the last).
    pub fn batch_dims(&self) -> &[usize] {
        let dims = self.mean.dims();
        &dims[..dims.len() - 1]
    }

    /// A copy with gradients stopped (`sg(·)`).
    pub fn detach(&self) -> Self {
        Self {
            mean: self.mean.detach(),
            std: self.std.detach(),
        }
    }

    /// The reparameterised sample `μ + σ·ε` for a given `ε` of the same shape.
    pub fn rsample_with(&self, eps: &Tensor) -> Result<Tensor> {
        if eps.dims() != self.mean.dims() {
            return Err(Error::shape("noise", self.mean.dims(), eps.dims()));
        }
        Ok((&self.mean + (&self.std * eps)?)?)
    }

    /// A reparameterised sample with `ε` drawn from `noise`.
    pub fn rsample(&self, noise: &mut Noise) -> Result<Tensor> {
        let eps = noise.randn(self.mean.shape(), self.mean.dtype(), self.mean.device())?;
        self.rsample_with(&eps)
    }

    /// `ln p(x)`, summed over the last dimension. `x` broadcasts against the batch.
    pub fn log_prob(&self, x: &Tensor) -> Result<Tensor> {
        let z = x.broadcast_sub(&self.mean)?.broadcast_div(&self.std)?;
        let quad = (z.sqr()? * -0.5)?;
        let log_norm = self.std.log()?.affine(1.0, 0.5 * LN_2PI)?;
        Ok(quad.broadcast_sub(&log_norm)?.sum(D::Minus1)?)
    }

    /// The differential entropy `½·D·(1 + ln 2π) + Σ ln σ`, `[...]`.
    pub fn entropy(&self) -> Result<Tensor> {
        let per_dim = self.std.log()?.affine(1.0, 0.5 * (1.0 + LN_2PI))?;
        Ok(per_dim.sum(D::Minus1)?)
    }

    /// The analytic `KL(self ‖ other)`, summed over the last dimension; batches broadcast.
    ///
    /// `KL = ½ Σ_d [ ln(σ_q²/σ_p²) + (σ_p² + (μ_p − μ_q)²)/σ_q² − 1 ]`.
    pub fn kl(&self, other: &DiagGaussian) -> Result<Tensor> {
        if self.event_dim() != other.event_dim() {
            return Err(Error::shape(
                "KL arguments' event dims",
                self.event_dim(),
                other.event_dim(),
            ));
        }
        let var_p = self.var()?;
        let var_q = other.var()?;
        let diff2 = self.mean.broadcast_sub(&other.mean)?.sqr()?;
        let ratio = var_p.broadcast_add(&diff2)?.broadcast_div(&var_q)?;
        let log_ratio = (other.std.log()?.broadcast_sub(&self.std.log()?)? * 2.0)?;
        let per_dim = ((log_ratio + ratio)? - 1.0)?;
        Ok((per_dim.sum(D::Minus1)? * 0.5)?)
    }

    /// The Bhattacharyya distance `−ln ∫ √(p q)` between two diagonal Gaussians, `[...]`.
    ///
    /// With `s = (σ_p² + σ_q²)/2` per dimension:
    /// `D_B = Σ_d [ (μ_p − μ_q)²/(8 s) + ½ ln(s / (σ_p σ_q)) ]`.
    pub fn bhattacharyya(&self, other: &DiagGaussian) -> Result<Tensor> {
        if self.event_dim() != other.event_dim() {
            return Err(Error::shape(
                "Bhattacharyya arguments' event dims",
                self.event_dim(),
                other.event_dim(),
            ));
        }
        let s = (self.var()?.broadcast_add(&other.var()?)? * 0.5)?;
        let diff2 = self.mean.broadcast_sub(&other.mean)?.sqr()?;
        let quad = (diff2.broadcast_div(&s)? * 0.125)?;
        let log_term = s
            .log()?
            .broadcast_sub(&self.std.log()?)?
            .broadcast_sub(&other.std.log()?)?;
        Ok((quad + (log_term * 0.5)?)?.sum(D::Minus1)?)
    }

    /// Inserts a dimension of size one at `dim` in both mean and std (for broadcasting).
    pub fn unsqueeze(&self, dim: usize) -> Result<Self> {
        Ok(Self {
            mean: self.mean.unsqueeze(dim)?,
            std: self.std.unsqueeze(dim)?,
        })
    }

    /// Stacks Gaussians of equal shape along a new leading-or-inner dimension.
    pub fn stack(items: &[DiagGaussian], dim: usize) -> Result<Self> {
        if items.is_empty() {
            return Err(Error::invalid(
                "DiagGaussian::stack",
                "no Gaussians to stack",
            ));
        }
        let means: Vec<&Tensor> = items.iter().map(|g| &g.mean).collect();
        let stds: Vec<&Tensor> = items.iter().map(|g| &g.std).collect();
        Self::new(Tensor::stack(&means, dim)?, Tensor::stack(&stds, dim)?)
    }

    /// Narrows both mean and std along `dim`.
    pub fn narrow(&self, dim: usize, start: usize, len: usize) -> Result<Self> {
        Ok(Self {
            mean: self.mean.narrow(dim, start, len)?,
            std: self.std.narrow(dim, start, len)?,
        })
    }

    /// Reshapes the batch dims (the event dim stays last).
    pub fn reshape_batch(&self, batch: &[usize]) -> Result<Self> {
        let mut dims = batch.to_vec();
        dims.push(self.event_dim());
        Ok(Self {
            mean: self.mean.reshape(dims.as_slice())?,
            std: self.std.reshape(dims.as_slice())?,
        })
    }
}

/// The entropy of a one-dimensional standard normal, `½ ln(2πe)`.
pub fn standard_normal_entropy() -> f64 {
    0.5 * (2.0 * PI * std::f64::consts::E).ln()
}
