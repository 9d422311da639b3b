//! Small trainable layers built from [`Var`]s, initialised from a seeded [`Noise`] (candle's
//! CPU RNG cannot be seeded), with PyTorch's default initialisation.

use candle_core::{DType, Device, Tensor, Var};
use girl_traits::Noise;

use crate::Result;

/// A `Var` drawn from U(−bound, bound).
pub fn uniform_var(noise: &mut Noise, dims: &[usize], bound: f64, device: &Device) -> Result<Var> {
    let u = noise.rand(dims, DType::F32, device)?;
    Ok(Var::from_tensor(&((u * (2.0 * bound))? - bound)?)?)
}

pub use girl_nn::Linear;

/// A trainable [`Linear`] `in → out` (`W` `[in, out]`) with PyTorch's default init, U(±1/√in)
/// for weight and bias. The weight is drawn in PyTorch's `[out, in]` order and transposed, so
/// that a seed gives the values `torch.nn.Linear` would hold, in girl-nn's layout.
pub fn linear(noise: &mut Noise, inp: usize, out: usize, device: &Device) -> Result<Linear> {
    let bound = 1.0 / (inp as f64).sqrt();
    let w = uniform_var(noise, &[out, inp], bound, device)?;
    let w = Var::from_tensor(&w.as_tensor().t()?.contiguous()?)?;
    let b = uniform_var(noise, &[out], bound, device)?;
    Ok(Linear::new(
        w.as_tensor().clone(),
        Some(b.as_tensor().clone()),
    )?)
}

/// A LayerNorm with trainable affine parameters that back-propagates
/// ([`girl_nn::layer_norm`]).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    /// `[d]`, initialised to 1.
    pub weight: Var,
    /// `[d]`, initialised to 0.
    pub bias: Var,
    /// The variance epsilon.
    pub eps: f64,
}

impl LayerNorm {
    /// Identity affine parameters.
    pub fn new(d: usize, eps: f64, device: &Device) -> Result<Self> {
        Ok(Self {
            weight: Var::ones(d, DType::F32, device)?,
            bias: Var::zeros(d, DType::F32, device)?,
            eps,
        })
    }

    /// Normalises the last dimension.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(girl_nn::layer_norm(
            x,
            self.weight.as_tensor(),
            self.bias.as_tensor(),
            self.eps,
        )?)
    }

    /// Named variables under `prefix`.
    pub fn named(&self, prefix: &str) -> Vec<(String, Var)> {
        vec![
            (format!("{prefix}.weight"), self.weight.clone()),
            (format!("{prefix}.bias"), self.bias.clone()),
        ]
    }
}

/// A 2-D convolution with trainable weights (`[out, in, k, k]`, PyTorch init).
#[derive(Clone, Debug)]
pub struct Conv2d {
    /// `[out, in, k, k]`.
    pub weight: Var,
    /// `[out]`.
    pub bias: Var,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl Conv2d {
    /// PyTorch's default init: U(±1/√(in·k²)).
    pub fn new(
        noise: &mut Noise,
        inp: usize,
        out: usize,
        k: usize,
        stride: usize,
        padding: usize,
        device: &Device,
    ) -> Result<Self> {
        let bound = 1.0 / ((inp * k * k) as f64).sqrt();
        Ok(Self {
            weight: uniform_var(noise, &[out, inp, k, k], bound, device)?,
            bias: uniform_var(noise, &[out], bound, device)?,
            stride,
            padding,
        })
    }

    /// Sets the weight and bias to zero (the last convolution of a residual branch, so that
    /// the block starts as the identity).
    pub fn zeroed(self) -> Result<Self> {
        self.weight.set(&self.weight.zeros_like()?)?;
        self.bias.set(&self.bias.zeros_like()?)?;
        Ok(self)
    }

    /// Applies the convolution to `[N, C, H, W]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.conv2d(self.weight.as_tensor(), self.padding, self.stride, 1, 1)?;
        Ok(y.broadcast_add(&self.bias.as_tensor().reshape((1, (), 1, 1))?)?)
    }

    /// Named variables under `prefix`.
    pub fn named(&self, prefix: &str) -> Vec<(String, Var)> {
        vec![
            (format!("{prefix}.weight"), self.weight.clone()),
            (format!("{prefix}.bias"), self.bias.clone()),
        ]
    }
}

/// The number of scalars in `vars`.
pub fn param_count(vars: &[Var]) -> usize {
    vars.iter().map(|v| v.elem_count()).sum()
}

/// Whether `x` is finite and > 0 (false for NaN).
pub fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

/// Whether `x` is finite and ≥ 0 (false for NaN).
pub fn non_negative(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}
