//! LayerNorm and softmax over the last dimension as fused CPU ops with their own backward
//! passes (one pass over each row forward, one backward), beside the candle-op references
//! [`crate::layers::layer_norm_ops`] and [`softmax_last_ops`] their tests compare against.
//! The composed forms take 7 (LayerNorm) and 5 (softmax) candle ops, each allocating a buffer
//! of the input's size, and as many again backward; on the small rows of an attention layer
//! that overhead is most of their cost.

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Shape, Tensor, D};
use rayon::prelude::*;

use crate::cpu::{data, rows_per_task, slice};

/// Values per rayon task.
const TASK: usize = 16 * 1024;

/// Mean and `1 / √(var + eps)` of a row (the biased variance, as PyTorch).
#[inline(always)]
pub(crate) fn moments(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = row.iter().sum::<f32>() / n;
    let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    (mean, 1.0 / (var + eps).sqrt())
}

/// `x̂ = (x − mean)·rstd` of one row into `xhat`; returns `rstd`.
#[inline(always)]
fn normalise_row(x: &[f32], eps: f32, xhat: &mut [f32]) -> f32 {
    let (mean, rstd) = moments(x, eps);
    for (h, &v) in xhat.iter_mut().zip(x) {
        *h = (v - mean) * rstd;
    }
    rstd
}

/// One row of LayerNorm: `x̂` into `xhat` ([`normalise_row`]) and `y = x̂ ⊙ w + b`; returns
/// `rstd`. The row arithmetic of [`LayerNormOp`] and of the fused encoder layer
/// ([`crate::encoder`]), which saves `x̂` for its backward pass.
#[inline(always)]
pub(crate) fn ln_row(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    eps: f32,
    xhat: &mut [f32],
    y: &mut [f32],
) -> f32 {
    let rstd = normalise_row(x, eps, xhat);
    for j in 0..w.len() {
        y[j] = xhat[j] * w[j] + b[j];
    }
    rstd
}

/// One row of LayerNorm's backward pass from the row's `x̂` and `rstd`: `dw += g ⊙ x̂`,
/// `db += g`, and, where `dx` is given, `dx = rstd (ĝ − mean ĝ − x̂ mean(ĝ x̂))` with `ĝ = g ⊙ w`
/// (`tmp` holds `ĝ`), written or, with `add`, added. Shared by [`LayerNormOp`] and the fused
/// encoder layer, like [`ln_row`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn ln_bwd_row(
    g: &[f32],
    xhat: &[f32],
    rstd: f32,
    w: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
    tmp: &mut [f32],
    dx: Option<&mut [f32]>,
    add: bool,
) {
    let d = w.len();
    let (mut s1, mut s2) = (0.0f32, 0.0f32);
    for j in 0..d {
        tmp[j] = g[j] * w[j];
        dw[j] += g[j] * xhat[j];
        db[j] += g[j];
        s1 += tmp[j];
        s2 += tmp[j] * xhat[j];
    }
    if let Some(out) = dx {
        let (m1, m2) = (s1 / d as f32, s2 / d as f32);
        for j in 0..d {
            let v = rstd * (tmp[j] - m1 - xhat[j] * m2);
            if add {
                out[j] += v;
            } else {
                out[j] = v;
            }
        }
    }
}

/// The fused LayerNorm: `x` `[..., d]`, weight and bias `[d]`.
#[derive(Clone, Copy, Debug)]
pub struct LayerNormOp {
    /// The variance epsilon.
    pub eps: f32,
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let d = l1.dims().last().copied().unwrap_or(0);
        let n = l1.shape().elem_count();
        let x = slice(s1, l1, "layer-norm input", n)?;
        let w = slice(s2, l2, "layer-norm weight", d)?;
        let b = slice(s3, l3, "layer-norm bias", d)?;
        let mut y = vec![0.0f32; n];
        if d > 0 {
            let block = rows_per_task(d, TASK) * d;
            y.par_chunks_mut(block)
                .zip(x.par_chunks(block))
                .for_each(|(yc, xc)| {
                    let mut xhat = vec![0.0f32; d];
                    for (yr, xr) in yc.chunks_exact_mut(d).zip(xc.chunks_exact(d)) {
                        ln_row(xr, w, b, self.eps, &mut xhat, yr);
                    }
                });
        }
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = w.elem_count();
        let n = x.elem_count();
        let (x_d, w_d, g_d) = (data(x)?, data(w)?, data(grad)?);
        let (xs, ws, g) = (x_d.as_slice(), w_d.as_slice(), g_d.as_slice());
        if xs.len() != n || g.len() != n || d == 0 || n % d != 0 {
            candle_core::bail!("layer-norm: backward got tensors of the wrong size")
        }
        let want_x = x.track_op();
        let mut dx = vec![0.0f32; if want_x { n } else { 0 }];
        let block = rows_per_task(d, TASK) * d;
        let eps = self.eps;
        // per block: dx rows, and the block's partial Σ dy·x̂ and Σ dy
        let partial = |xc: &[f32], gc: &[f32], mut dxc: Option<&mut [f32]>| {
            let mut dw = vec![0.0f32; d];
            let mut db = vec![0.0f32; d];
            let mut xhat = vec![0.0f32; d];
            let mut dxhat = vec![0.0f32; d];
            for (r, (xr, gr)) in xc.chunks_exact(d).zip(gc.chunks_exact(d)).enumerate() {
                let rstd = normalise_row(xr, eps, &mut xhat);
                let out = dxc.as_deref_mut().map(|dxc| &mut dxc[r * d..(r + 1) * d]);
                ln_bwd_row(
                    gr, &xhat, rstd, ws, &mut dw, &mut db, &mut dxhat, out, false,
                );
            }
            (dw, db)
        };
        let sum = |(mut a, mut b): (Vec<f32>, Vec<f32>), (c, e): (Vec<f32>, Vec<f32>)| {
            a.iter_mut().zip(&c).for_each(|(x, y)| *x += y);
            b.iter_mut().zip(&e).for_each(|(x, y)| *x += y);
            (a, b)
        };
        let zero = || (vec![0.0f32; d], vec![0.0f32; d]);
        let (dw, db) = if want_x {
            dx.par_chunks_mut(block)
                .zip(xs.par_chunks(block).zip(g.par_chunks(block)))
                .map(|(dxc, (xc, gc))| partial(xc, gc, Some(dxc)))
                .reduce(zero, sum)
        } else {
            xs.par_chunks(block)
                .zip(g.par_chunks(block))
                .map(|(xc, gc)| partial(xc, gc, None))
                .reduce(zero, sum)
        };
        drop((x_d, w_d, g_d));
        let dev = x.device();
        Ok((
            want_x
                .then(|| Tensor::from_vec(dx, x.shape(), dev))
                .transpose()?,
            w.track_op()
                .then(|| Tensor::from_vec(dw, d, dev))
                .transpose()?,
            b.track_op()
                .then(|| Tensor::from_vec(db, d, dev))
                .transpose()?,
        ))
    }
}

/// The fused softmax over the last dimension.
#[derive(Clone, Copy, Debug)]
pub struct SoftmaxLast;

impl CustomOp1 for SoftmaxLast {
    fn name(&self) -> &'static str {
        "softmax-last"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let d = l.dims().last().copied().unwrap_or(0);
        let n = l.shape().elem_count();
        let x = slice(s, l, "softmax input", n)?;
        let mut y = vec![0.0f32; n];
        if d > 0 {
            let block = rows_per_task(d, TASK) * d;
            y.par_chunks_mut(block)
                .zip(x.par_chunks(block))
                .for_each(|(yc, xc)| {
                    for (yr, xr) in yc.chunks_exact_mut(d).zip(xc.chunks_exact(d)) {
                        let max = xr.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                        let mut total = 0.0f32;
                        for (y, x) in yr.iter_mut().zip(xr) {
                            *y = (x - max).exp();
                            total += *y;
                        }
                        let inv = 1.0 / total;
                        yr.iter_mut().for_each(|y| *y *= inv);
                    }
                });
        }
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let d = x.dim(D::Minus1)?;
        let n = x.elem_count();
        let (y_d, g_d) = (data(res)?, data(grad)?);
        let (y, g) = (y_d.as_slice(), g_d.as_slice());
        if y.len() != n || g.len() != n || d == 0 {
            candle_core::bail!("softmax: backward got tensors of the wrong size")
        }
        // dx = y ⊙ (dy − Σ dy·y)
        let mut dx = vec![0.0f32; n];
        let block = rows_per_task(d, TASK) * d;
        dx.par_chunks_mut(block)
            .zip(y.par_chunks(block).zip(g.par_chunks(block)))
            .for_each(|(dc, (yc, gc))| {
                for ((dr, yr), gr) in dc
                    .chunks_exact_mut(d)
                    .zip(yc.chunks_exact(d))
                    .zip(gc.chunks_exact(d))
                {
                    let dot: f32 = yr.iter().zip(gr).map(|(a, b)| a * b).sum();
                    for j in 0..d {
                        dr[j] = yr[j] * (gr[j] - dot);
                    }
                }
            });
        drop((y_d, g_d));
        Ok(Some(Tensor::from_vec(dx, x.shape(), x.device())?))
    }
}

/// LayerNorm over the last dimension: the fused op on the CPU ([`LayerNormOp`]), the
/// candle-op reference elsewhere or with fused ops off.
pub fn layer_norm_fused(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        LayerNormOp { eps: eps as f32 },
    )
}

/// Softmax over the last dimension: the fused op on the CPU (f32), candle's ops elsewhere or
/// with fused ops off ([`crate::runtime::set_fused_ops`]).
pub fn softmax_last(x: &Tensor) -> candle_core::Result<Tensor> {
    if crate::runtime::fused_on(x.device()) && x.dtype() == candle_core::DType::F32 {
        return x.contiguous()?.apply_op1(SoftmaxLast);
    }
    softmax_last_ops(x)
}

/// Softmax over the last dimension in candle's differentiable ops (candle-nn's
/// `softmax_last_dim` has no backward pass): the reference of [`SoftmaxLast`].
pub fn softmax_last_ops(x: &Tensor) -> candle_core::Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::max_rel_diff;
    use crate::layers::layer_norm_ops;
    use candle_core::{DType, Device, Var};
    use girl_traits::Noise;

    #[test]
    fn fused_layer_norm_matches_candle_ops() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(3);
        // enough rows that the passes split over rayon tasks
        let x = Var::from_tensor(
            &(noise.randn((37, 41, 64), DType::F32, &dev).unwrap() * 3.0).unwrap(),
        )
        .unwrap();
        let w = Var::from_tensor(&noise.randn(64, DType::F32, &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&noise.randn(64, DType::F32, &dev).unwrap()).unwrap();
        let r = noise.randn((37, 41, 64), DType::F32, &dev).unwrap();
        let yf = layer_norm_fused(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap();
        let yo = layer_norm_ops(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap();
        let ev = max_rel_diff(&yf, &yo);
        let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let mut eg = 0.0f32;
        for v in [&x, &w, &b] {
            eg = eg.max(max_rel_diff(
                gf.get(v.as_tensor()).unwrap(),
                go.get(v.as_tensor()).unwrap(),
            ));
        }
        eprintln!("layer norm: values {ev:.1e}, gradients {eg:.1e}");
        assert!(ev < 1e-5 && eg < 1e-4, "values {ev}, gradients {eg}");
        // a constant input gets no gradient
        let c = x.as_tensor().detach();
        let g = layer_norm_fused(&c, w.as_tensor(), b.as_tensor(), 1e-5)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        assert!(g.get(&c).is_none() && g.get(w.as_tensor()).is_some());
    }

    #[test]
    fn fused_softmax_matches_candle_ops() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(4);
        let x = Var::from_tensor(
            &(noise.randn((9, 4, 16, 16), DType::F32, &dev).unwrap() * 4.0).unwrap(),
        )
        .unwrap();
        let r = noise.randn((9, 4, 16, 16), DType::F32, &dev).unwrap();
        let yf = softmax_last(x.as_tensor()).unwrap();
        let yo = softmax_last_ops(x.as_tensor()).unwrap();
        let ev = max_rel_diff(&yf, &yo);
        let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let eg = max_rel_diff(
            gf.get(x.as_tensor()).unwrap(),
            go.get(x.as_tensor()).unwrap(),
        );
        eprintln!("softmax: values {ev:.1e}, gradients {eg:.1e}");
        assert!(ev < 1e-5 && eg < 1e-4, "values {ev}, gradients {eg}");
        // a −1e9 bias (attention padding) gives exact zeros
        let masked = (x.as_tensor().narrow(3, 0, 1).unwrap() - 1e9).unwrap();
        let y = softmax_last(
            &Tensor::cat(&[&masked, &x.as_tensor().narrow(3, 1, 15).unwrap()], 3).unwrap(),
        )
        .unwrap();
        let first = y
            .narrow(3, 0, 1)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(first, 0.0);
    }
}
