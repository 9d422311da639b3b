//! The gated ensemble prior `p_θk(z | h, c)`, k = 1..K (eq:prior, eq:gate), as one batched
//! computation: the first layers of all K base heads and of all K gates are one GEMM each
//! (stacked columns), the second layers one batched matmul over the member dimension.

use candle_core::{Tensor, D};
use girl_traits::{DiagGaussian, Prior};

use crate::dense::DenseAct;
use crate::error::{shape, Result};
use crate::model::std_from_raw;
use crate::params::PriorParams;
use crate::RssmConfig;

/// The K gated prior heads of a [`crate::Rssm`] (shares its weights).
///
/// Member k: `μ_k = μ⁰_k(h) + W_g,k σ(W_c,k c' + b_c,k)` with `μ⁰_k, σ_k` from a two-layer ELU MLP
/// of `h` (σ through `2·sigmoid(raw/2) + min_std`). The gate moves only the mean, as in
/// eq:gate; σ depends on `h` alone. `c'` is `c`, or `[c, e_task]` with a task embedding.
#[derive(Clone, Debug)]
pub struct EnsemblePrior {
    pub(crate) params: PriorParams,
    pub(crate) cfg: RssmConfig,
}

impl EnsemblePrior {
    /// Every member at `h` `[N, deter]` and `c'` `[N, cond_dim]`: a Gaussian `[K, N, stoch]`.
    pub fn members_at(&self, h: &Tensor, c: &Tensor) -> Result<DiagGaussian> {
        let cfg = &self.cfg;
        let (k, hid, d, dg) = (cfg.ensemble, cfg.hidden, cfg.stoch, cfg.grounding_dim);
        if h.rank() != 2 || h.dim(1)? != cfg.deter {
            return Err(shape(
                "prior input h",
                format!("[N, {}]", cfg.deter),
                h.dims(),
            ));
        }
        if c.rank() != 2 || c.dim(1)? != cfg.cond_dim() {
            return Err(shape(
                "prior input c",
                format!("[N, {}]", cfg.cond_dim()),
                c.dims(),
            ));
        }
        let n = h.dim(0)?;
        if c.dim(0)? != n {
            return Err(shape(
                "prior inputs h and c",
                "the same N",
                (h.dims(), c.dims()),
            ));
        }
        let p = &self.params;
        // [N, K·hid] → [K, N, hid]
        let hidden = p
            .base1
            .fwd_act(h, DenseAct::Elu)?
            .reshape((n, k, hid))?
            .transpose(0, 1)?
            .contiguous()?;
        let raw = hidden.matmul(&p.base2_w)?.broadcast_add(&p.base2_b)?; // [K, N, 2d]
        let gate = p
            .gate_c
            .fwd_act(c, DenseAct::Sigmoid)?
            .reshape((n, k, dg))?
            .transpose(0, 1)?
            .contiguous()?;
        let residual = gate.matmul(&p.gate_g)?; // [K, N, d]
        let mean = (raw.narrow(D::Minus1, 0, d)? + residual)?;
        let std = std_from_raw(&raw.narrow(D::Minus1, d, d)?, cfg.min_std)?;
        Ok(DiagGaussian::new(mean, std)?)
    }

    /// The matmul FLOPs of one evaluation at N positions.
    pub fn flops(&self, n: usize) -> f64 {
        let c = &self.cfg;
        let k = c.ensemble as f64;
        let n = n as f64;
        2.0 * n * (c.deter * c.ensemble * c.hidden) as f64
            + 2.0 * k * n * (c.hidden * 2 * c.stoch) as f64
            + 2.0 * n * (c.cond_dim() * c.ensemble * c.grounding_dim) as f64
            + 2.0 * k * n * (c.grounding_dim * c.stoch) as f64
    }
}

impl Prior for EnsemblePrior {
    fn ensemble_size(&self) -> usize {
        self.cfg.ensemble
    }

    fn latent_dim(&self) -> usize {
        self.cfg.stoch
    }

    /// `c` is the conditioning vector `c'` (`[N, d_g + tasks]`).
    fn members(&self, h: &Tensor, c: &Tensor) -> girl_traits::Result<DiagGaussian> {
        Ok(self.members_at(h, c)?)
    }
}
