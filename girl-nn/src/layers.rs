//! Layers candle-nn lacks in a usable form: a LayerNorm that back-propagates (candle-nn's fused
//! `LayerNorm::forward` has no backward pass).

use candle_core::{Tensor, D};
use girl_traits::{Error, Result};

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
