//! The exact (erf) GELU as a fused CPU op with its own backward pass, beside candle's
//! `gelu_erf` (the reference): candle's op calls libm's `erf` per element forward and composes
//! its derivative of several ops backward; here both passes are one vectorised loop on the
//! rational `erf` of [`crate::cpu::erf`] (a few ulp).

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;

use crate::cpu::{data, gelu as gelu1, gelu_slope, slice};
use crate::simd_fn;

/// Elements per rayon task.
const BLOCK: usize = 16 * 1024;

simd_fn! {
    /// `y ← gelu(x)`.
    fn gelu_rows(y: &mut [f32], x: &[f32]) {
        y.iter_mut().zip(x).for_each(|(y, &x)| *y = gelu1(x));
    }
}

simd_fn! {
    /// `d ← g ⊙ gelu′(x)`.
    fn gelu_grad_rows(d: &mut [f32], g: &[f32], x: &[f32]) {
        d.iter_mut()
            .zip(g.iter().zip(x))
            .for_each(|(d, (&g, &x))| *d = g * gelu_slope(x));
    }
}

/// The fused GELU.
#[derive(Clone, Copy, Debug)]
pub struct Gelu;

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "gelu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = l.shape().elem_count();
        let x = slice(s, l, "gelu input", n)?;
        let mut y = vec![0.0f32; n];
        y.par_chunks_mut(BLOCK)
            .zip(x.par_chunks(BLOCK))
            .for_each(|(y, x)| gelu_rows(y, x));
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (x_d, g_d) = (data(x)?, data(grad)?);
        let (xs, g) = (x_d.as_slice(), g_d.as_slice());
        if xs.len() != g.len() {
            candle_core::bail!("gelu: backward got tensors of the wrong size")
        }
        let mut dx = vec![0.0f32; xs.len()];
        dx.par_chunks_mut(BLOCK)
            .zip(g.par_chunks(BLOCK).zip(xs.par_chunks(BLOCK)))
            .for_each(|(d, (g, x))| gelu_grad_rows(d, g, x));
        drop((x_d, g_d));
        Ok(Some(Tensor::from_vec(dx, x.shape(), x.device())?))
    }
}

/// The exact GELU `x Φ(x)`: the fused op on the CPU (f32), candle's `gelu_erf` elsewhere or
/// with fused ops off ([`crate::runtime::set_fused_ops`]).
pub fn gelu(x: &Tensor) -> candle_core::Result<Tensor> {
    if crate::runtime::fused_on(x.device()) && x.dtype() == candle_core::DType::F32 {
        return x.contiguous()?.apply_op1(Gelu);
    }
    x.gelu_erf()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::{erf, max_rel_diff};
    use candle_core::{DType, Device, Var};
    use girl_traits::Noise;

    #[test]
    fn erf_is_accurate() {
        for i in -600..=600 {
            let x = i as f32 / 100.0;
            let want = libm::erf(x as f64) as f32;
            assert!(
                (erf(x) - want).abs() < 3e-7,
                "erf({x}) = {} vs {want}",
                erf(x)
            );
        }
    }

    #[test]
    fn fused_gelu_matches_candle_gelu_erf() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(
            &(Noise::new(2).randn((70, 600), DType::F32, &dev).unwrap() * 3.0).unwrap(),
        )
        .unwrap();
        let r = Noise::new(3).randn((70, 600), DType::F32, &dev).unwrap();
        let yf = gelu(x.as_tensor()).unwrap();
        let yo = x.as_tensor().gelu_erf().unwrap();
        let ev = max_rel_diff(&yf, &yo);
        let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let eg = max_rel_diff(
            gf.get(x.as_tensor()).unwrap(),
            go.get(x.as_tensor()).unwrap(),
        );
        eprintln!("gelu: values {ev:.1e}, gradients {eg:.1e}");
        assert!(ev < 1e-5 && eg < 1e-4, "values {ev}, gradients {eg}");
    }
}
