//! The learned projection of eq:ct, `c = LN(W_proj f + b_proj)`, shared by every grounder
//! that maps a backbone feature `f ∈ R^{d_c}` to `R^{d_g}`.

use candle_core::{Device, Tensor, Var};
use girl_traits::Noise;

use crate::nn::{linear, LayerNorm, Linear};
use crate::Result;

/// `W_proj` (stored `[d_c, d_g]`, the transpose of eq:ct's `d_g×d_c`), `b_proj ∈ R^{d_g}` and the LayerNorm's affine parameters: the only
/// variables of a frozen-backbone grounder that train.
#[derive(Clone, Debug)]
pub struct Projection {
    /// `W_proj`, `b_proj`.
    pub linear: Linear,
    /// The LayerNorm over `d_g` (eps 1e-5, PyTorch's default).
    pub ln: LayerNorm,
}

impl Projection {
    /// A fresh projection `d_c → d_g`.
    pub fn new(noise: &mut Noise, d_c: usize, d_g: usize, device: &Device) -> Result<Self> {
        Ok(Self {
            linear: linear(noise, d_c, d_g, device)?,
            ln: LayerNorm::new(d_g, 1e-5, device)?,
        })
    }

    /// `d_c`.
    pub fn in_dim(&self) -> usize {
        self.linear.input()
    }

    /// `d_g`.
    pub fn out_dim(&self) -> usize {
        self.linear.output()
    }

    /// `W_proj f` without the bias (the distillation target of eq:distill is `sg(W_proj Φ(o))`).
    pub fn linear_no_bias(&self, f: &Tensor) -> Result<Tensor> {
        Ok(f.broadcast_matmul(&self.linear.w)?)
    }

    /// `LN(y + b_proj)` for a pre-bias projection `y` (teacher's `W_proj Φ(o)` or a student's output).
    pub fn finish(&self, y: &Tensor) -> Result<Tensor> {
        match &self.linear.b {
            Some(b) => self.ln.forward(&y.broadcast_add(b)?),
            None => self.ln.forward(y),
        }
    }

    /// `LN(W_proj f + b_proj)` for features `[N, d_c]`.
    pub fn forward(&self, f: &Tensor) -> Result<Tensor> {
        let d = self.in_dim();
        if f.rank() != 2 || f.dim(1)? != d {
            return Err(girl_traits::Error::shape(
                "projection input",
                format!("[N, {d}]"),
                f.dims(),
            )
            .into());
        }
        self.ln.forward(&self.linear.fwd_ops(f)?)
    }

    /// Named variables under `prefix` (`prefix.proj.weight`, …).
    pub fn named(&self, prefix: &str) -> Vec<(String, Var)> {
        let mut v = self.linear.named(&format!("{prefix}.proj"));
        v.extend(self.ln.named(&format!("{prefix}.ln")));
        v
    }

    /// The trainable variables.
    pub fn vars(&self) -> Vec<Var> {
        self.named("").into_iter().map(|(_, v)| v).collect()
    }
}
