//! Layers candle-nn lacks in a usable form: a LayerNorm that back-propagates (candle-nn's fused
//! `LayerNorm::forward` has no backward pass), and the fused dense layer's `Linear`.

use candle_core::{Tensor, Var, D};
use girl_traits::{Error, Result};

use crate::dense::{dense, DenseAct};

/// A fully connected layer `y = act(x·W + b)` with `W` `[in, out]` (transposed against
/// PyTorch's `[out, in]`: the layout the fused [`dense`] op and the GEMM read without a copy).
/// It holds tensors, not `Var`s: a model builds it from its variables (tracked, or detached for
/// a forward without gradients) for each pass.
#[derive(Clone, Debug)]
pub struct Linear {
    /// `[in, out]`.
    pub w: Tensor,
    /// `[out]`, if the layer has a bias.
    pub b: Option<Tensor>,
}

impl Linear {
    /// A layer from its weight `[in, out]` and optional bias `[out]`; checks the shapes.
    pub fn new(w: Tensor, b: Option<Tensor>) -> Result<Self> {
        let (_, out) = w.dims2()?;
        if let Some(b) = &b {
            if b.dims() != [out] {
                return Err(Error::shape("linear bias", [out], b.dims()));
            }
        }
        Ok(Self { w, b })
    }

    /// Input width.
    pub fn input(&self) -> usize {
        self.w.dims()[0]
    }

    /// Output width.
    pub fn output(&self) -> usize {
        self.w.dims()[1]
    }

    /// `x` `[..., in]` → `x·W + b` `[..., out]`.
    pub fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        self.fwd_act(x, DenseAct::Identity)
    }

    /// `act(x·W + b)` over the rows of `x` `[..., in]`, one fused op on the CPU ([`dense`]).
    pub fn fwd_act(&self, x: &Tensor, act: DenseAct) -> Result<Tensor> {
        Ok(dense(x, &self.w, self.b.as_ref(), act)?)
    }

    /// `x·W + b` for `x` `[..., in]` of any rank, in candle's ops (`broadcast_matmul`, then
    /// the bias): the reference path, on any device.
    pub fn fwd_ops(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.broadcast_matmul(&self.w)?;
        Ok(match &self.b {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        })
    }

    /// The layer's variables as `{prefix}.weight` and `{prefix}.bias`: those of its tensors
    /// that are `Var`s (a layer built from plain tensors, a detached view, has none).
    pub fn named(&self, prefix: &str) -> Vec<(String, Var)> {
        [(&self.w, "weight")]
            .into_iter()
            .chain(self.b.as_ref().map(|b| (b, "bias")))
            .filter(|(t, _)| t.is_variable())
            // `from_tensor` of a variable shares it (an `Ok` clone)
            .filter_map(|(t, what)| Some((format!("{prefix}.{what}"), Var::from_tensor(t).ok()?)))
            .collect()
    }
}

/// LayerNorm over the last dimension, `(x − mean) / √(var + eps) · weight + bias` with the
/// biased variance (as PyTorch), differentiable: one fused op on the CPU for f32
/// ([`crate::norm::LayerNormOp`]), [`layer_norm_ops`] elsewhere or with fused ops off.
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let d = x.dim(D::Minus1)?;
    if weight.dims() != [d] || bias.dims() != [d] {
        return Err(Error::shape(
            "layer_norm weight/bias",
            [d],
            (weight.dims(), bias.dims()),
        ));
    }
    let f32s = [x, weight, bias]
        .iter()
        .all(|t| t.dtype() == candle_core::DType::F32);
    if crate::runtime::fused_on(x.device()) && f32s {
        return Ok(crate::norm::layer_norm_fused(x, weight, bias, eps)?);
    }
    layer_norm_ops(x, weight, bias, eps)
}

/// [`layer_norm`] composed of candle's differentiable ops (any device and dtype): the
/// reference of the fused op.
pub fn layer_norm_ops(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let d = x.dim(D::Minus1)?;
    if weight.dims() != [d] || bias.dims() != [d] {
        return Err(Error::shape(
            "layer_norm weight/bias",
            [d],
            (weight.dims(), bias.dims()),
        ));
    }
    let mean = x.mean_keepdim(D::Minus1)?;
    let centred = x.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    let normed = centred.broadcast_div(&(var + eps)?.sqrt()?)?;
    Ok(normed.broadcast_mul(weight)?.broadcast_add(bias)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    #[test]
    fn layer_norm_normalises_and_back_propagates() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::new(&[[1.0f64, 2.0, 3.0, 6.0]], &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&Tensor::ones(4, DType::F64, &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::zeros(4, DType::F64, &dev).unwrap()).unwrap();
        let y = layer_norm(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap();
        let v = y.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let mean = v.iter().sum::<f64>() / 4.0;
        let var = v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / 4.0;
        assert!(mean.abs() < 1e-9 && (var - 1.0).abs() < 1e-4);
        let loss = (y.sqr().unwrap() * Tensor::new(&[[1.0f64, 0.0, 0.0, 0.0]], &dev).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        for var in [&x, &w, &b] {
            let g = grads.get(var.as_tensor()).expect("gradient present");
            let s = g
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap();
            assert!(s > 0.0);
        }
    }
}
