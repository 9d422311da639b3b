//! Two building blocks every learning crate of GIRL needs and candle lacks in a usable form:
//! a LayerNorm that back-propagates (candle-nn's fused `LayerNorm::forward` has no backward
//! pass), and gradient clipping by global norm.

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var, D};

use crate::{Error, Result};

/// LayerNorm over the last dimension, composed of differentiable ops:
/// `(x − mean) / √(var + eps) · weight + bias`, with the biased variance (as PyTorch).
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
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

/// Scales the gradients of `vars` so that their global ℓ2 norm is at most `max_norm`, as
/// PyTorch's `clip_grad_norm_`; returns the norm before clipping. A non-finite norm is an error
/// (the gradients are left as they were).
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let mut sq = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g
                .sqr()?
                .sum_all()?
                .to_dtype(candle_core::DType::F64)?
                .to_scalar::<f64>()?;
        }
    }
    let norm = sq.sqrt();
    if !norm.is_finite() {
        return Err(Error::NonFinite {
            what: "gradient norm".into(),
            value: norm,
        });
    }
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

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

    #[test]
    fn clipping_bounds_the_global_norm() {
        let dev = Device::Cpu;
        let a = Var::from_tensor(&Tensor::new(&[3.0f64, 4.0], &dev).unwrap()).unwrap();
        let loss = (a.as_tensor().sqr().unwrap() * 0.5)
            .unwrap()
            .sum_all()
            .unwrap(); // grad = a
        let mut grads = loss.backward().unwrap();
        let before = clip_grad_norm(&mut grads, std::slice::from_ref(&a), 1.0).unwrap();
        assert!((before - 5.0).abs() < 1e-12);
        let g = grads.get(a.as_tensor()).unwrap().to_vec1::<f64>().unwrap();
        let after = (g[0] * g[0] + g[1] * g[1]).sqrt();
        assert!((after - 1.0).abs() < 1e-5, "{after}");
    }
}
