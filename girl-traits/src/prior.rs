//! Transition priors `p_θ(z | h, c)` (eq:prior) and their K-member ensembles.

use candle_core::Tensor;

use crate::{DiagGaussian, Error, GaussianMixture, Result};

/// A (possibly ensembled) transition prior over the stochastic latent.
pub trait Prior {
    /// The number of ensemble members K (1 for a single prior).
    fn ensemble_size(&self) -> usize;
    /// The latent dimension `d`.
    fn latent_dim(&self) -> usize;
    /// Every member's prediction for deterministic states `h` `[N, d_h]` and grounding `c`
    /// `[N, d_g]`: a Gaussian `[K, N, d]`.
    fn members(&self, h: &Tensor, c: &Tensor) -> Result<DiagGaussian>;
    /// The uniform mixture of the members (the predictive distribution of eq:eig and eq:rpl).
    fn mixture(&self, h: &Tensor, c: &Tensor) -> Result<GaussianMixture> {
        GaussianMixture::uniform(self.members(h, c)?)
    }
}

/// The trivial prior `N(0, I)` that ignores `h` and `c` (K = 1): the fixed prior of a VAE.
#[derive(Clone, Copy, Debug)]
pub struct StandardNormalPrior {
    /// `d`.
    pub dim: usize,
}

impl Prior for StandardNormalPrior {
    fn ensemble_size(&self) -> usize {
        1
    }

    fn latent_dim(&self) -> usize {
        self.dim
    }

    fn members(&self, h: &Tensor, c: &Tensor) -> Result<DiagGaussian> {
        if h.rank() != 2 || c.rank() != 2 || h.dim(0)? != c.dim(0)? {
            return Err(Error::shape(
                "prior inputs h [N, d_h] and c [N, d_g]",
                "matching N",
                (h.dims(), c.dims()),
            ));
        }
        let n = h.dim(0)?;
        let mean = Tensor::zeros((1, n, self.dim), h.dtype(), h.device())?;
        DiagGaussian::new(mean.clone(), mean.ones_like()?)
    }
}
