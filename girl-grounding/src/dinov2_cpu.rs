//! The frozen backbone's forward pass on the CPU, written for inference only.
//!
//! Φ never takes a gradient, so the CPU path skips candle's op-by-op tensors: every layer runs
//! on a handful of buffers allocated once per call, each dense layer is one GEMM (the `gemm`
//! crate that candle's CPU matmul uses), and LayerNorm, softmax, GELU and the layer-scaled
//! residuals (with the biases folded in) are single passes over those buffers. Attention runs per image in parallel, all heads of an image
//! on one thread. The last layer computes keys and values for every token but the rest of the
//! layer (attention output, MLP) only for the CLS token, the one output Φ(o) uses.
//!
//! The result matches [`Dinov2Backbone::forward`](crate::Dinov2Backbone::forward) (the candle
//! path, kept for other devices and as the reference) to float rounding; a unit test checks it.

use candle_core::Tensor;
use rayon::prelude::*;

use crate::{GroundingError, Result};

/// The weights of one layer as contiguous CPU tensors (`[in, out]` matrices).
pub(crate) struct LayerRef<'a> {
    pub norm1: (&'a Tensor, &'a Tensor),
    pub qkv: (&'a Tensor, &'a Tensor),
    pub out: (&'a Tensor, &'a Tensor),
    pub ls1: &'a Tensor,
    pub norm2: (&'a Tensor, &'a Tensor),
    /// `fc1` (or SwiGLU's fused `w_in` of width `2m`), and whether it is SwiGLU.
    pub fc1: (&'a Tensor, &'a Tensor),
    pub swiglu: bool,
    pub fc2: (&'a Tensor, &'a Tensor),
    pub ls2: &'a Tensor,
}

/// Runs `f` on the `f32` values of a CPU tensor (made contiguous first when it is not).
fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let values = girl_nn::simd::cpu_slice(&t).ok_or_else(|| {
        GroundingError::invalid(
            "DINOv2 CPU path",
            "a weight is not an f32 tensor on the CPU",
        )
    })?;
    Ok(f(values.as_slice()))
}

/// The matrix views of the GEMMs.
use girl_nn::cpu::erf;
use girl_nn::{gemm, Dst, MatRef as View, Mode, Threads};

/// `out [m, n] = x [m, k] · w [k, n]` (the bias is added by the pass that follows).
fn matmul(x: &[f32], m: usize, k: usize, w: &Tensor, out: &mut [f32]) -> Result<()> {
    product(x, m, k, w, out, false)
}

/// `out [m, n] (+)= x [m, k] · w [k, n]`.
fn product(
    x: &[f32],
    m: usize,
    k: usize,
    w: &Tensor,
    out: &mut [f32],
    accumulate: bool,
) -> Result<()> {
    let n = w.dims().last().copied().unwrap_or(0);
    with_f32(w, |w| {
        let (lhs, rhs) = (View::dense(&x[..m * k], m, k), View::dense(w, k, n));
        let mode = if accumulate { Mode::Add } else { Mode::Set };
        Ok(gemm(&mut *out, lhs, rhs, mode, Threads::Pool)?)
    })?
}

/// `out [m, n] = x [m, k] · w [k, n] + b [n]`.
fn dense(x: &[f32], m: usize, k: usize, wb: (&Tensor, &Tensor), out: &mut [f32]) -> Result<()> {
    let n = wb.1.elem_count();
    with_f32(wb.1, |b| {
        out[..m * n]
            .par_chunks_exact_mut(n)
            .for_each(|row| row.copy_from_slice(b));
    })?;
    product(x, m, k, wb.0, out, true)
}

/// A sum in 16 interleaved partial sums (vectorises; the order differs from a plain fold only
/// by rounding).
fn sum(values: impl Iterator<Item = f32>) -> f32 {
    let mut acc = [0f32; 16];
    for (i, v) in values.enumerate() {
        acc[i % 16] += v;
    }
    acc.iter().sum()
}

/// Row-wise LayerNorm of `x [rows, d]` into `out`.
fn layer_norm(
    x: &[f32],
    d: usize,
    gb: (&Tensor, &Tensor),
    eps: f32,
    out: &mut [f32],
) -> Result<()> {
    with_f32(gb.0, |g| {
        with_f32(gb.1, |b| {
            out.par_chunks_exact_mut(d)
                .zip(x.par_chunks_exact(d))
                .for_each(|(o, r)| layer_norm_row(o, r, g, b, eps))
        })
    })?
}

girl_nn::simd_fn! {
    /// One row of [`layer_norm`].
    fn layer_norm_row(o: &mut [f32], r: &[f32], g: &[f32], b: &[f32], eps: f32) {
        let d = r.len();
        let mean = sum(r.iter().copied()) / d as f32;
        let var = sum(r.iter().map(|v| (v - mean) * (v - mean))) / d as f32;
        let inv = 1.0 / (var + eps).sqrt();
        let (o, g, b) = (&mut o[..d], &g[..d], &b[..d]);
        for j in 0..d {
            o[j] = (r[j] - mean) * inv * g[j] + b[j];
        }
    }
}

/// Exact (erf) GELU of `x + b` in place (`b` has one entry per column of the `[rows, n]` `x`).
fn gelu_bias(x: &mut [f32], b: &Tensor) -> Result<()> {
    with_f32(b, |b| {
        let n = b.len();
        x.par_chunks_exact_mut(n)
            .for_each(|row| gelu_bias_row(row, b))
    })
}

girl_nn::simd_fn! {
    /// One row of [`gelu_bias`].
    fn gelu_bias_row(row: &mut [f32], b: &[f32]) {
        for (v, bj) in row.iter_mut().zip(b) {
            let u = *v + bj;
            *v = 0.5 * u * (1.0 + erf(u * std::f32::consts::FRAC_1_SQRT_2));
        }
    }
}

/// `x += ls ⊙ (a + b)` row by row (`ls` and `b` have one entry per column).
fn residual(x: &mut [f32], a: &[f32], b: &Tensor, ls: &Tensor) -> Result<()> {
    with_f32(ls, |ls| {
        with_f32(b, |b| {
            let d = ls.len();
            x.par_chunks_exact_mut(d)
                .zip(a.par_chunks_exact(d))
                .for_each(|(xr, ar)| residual_row(xr, ar, b, ls))
        })
    })?
}

girl_nn::simd_fn! {
    /// One row of [`residual`].
    fn residual_row(xr: &mut [f32], ar: &[f32], b: &[f32], ls: &[f32]) {
        let d = xr.len();
        let (ar, b, ls) = (&ar[..d], &b[..d], &ls[..d]);
        for j in 0..d {
            xr[j] += ls[j] * (ar[j] + b[j]);
        }
    }
}

girl_nn::simd_fn! {
    /// Softmax of each row of `s [rows, t]` in place (the polynomial `exp` of
    /// `girl_traits::simd`, relative error below 2·10⁻⁷).
    fn softmax_rows(s: &mut [f32], t: usize) {
        for row in s.chunks_exact_mut(t) {
            let max = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            row.iter_mut().for_each(|v| *v = girl_nn::simd::exp(*v - max));
            let inv = 1.0 / sum(row.iter().copied());
            row.iter_mut().for_each(|v| *v *= inv);
        }
    }
}

/// Multi-head attention for `n` images of `t` tokens: `qkv [n·t, 3d]` (q | k | v, heads
/// contiguous within each), output `[n·q_rows, d]`; `q_rows` is `t`, or 1 for the CLS query only.
fn attention(
    qkv: &[f32],
    n: usize,
    t: usize,
    d: usize,
    heads: usize,
    q_rows: usize,
    out: &mut [f32],
) -> Result<()> {
    let dh = d / heads;
    let scale = (dh as f32).powf(-0.5);
    out[..n * q_rows * d]
        .par_chunks_exact_mut(q_rows * d)
        .enumerate()
        .try_for_each(|(img, o)| {
            let base = img * t * 3 * d;
            let mut s = vec![0f32; q_rows * t];
            for h in 0..heads {
                let view = |off: usize, rows: usize| {
                    View::strided(&qkv[base + off + h * dh..], rows, dh, 3 * d)
                };
                let (q, k, v) = (view(0, q_rows), view(d, t), view(2 * d, t));
                gemm(&mut s, q, k.t(), Mode::Scaled(scale), Threads::Caller)?;
                softmax_rows(&mut s, t);
                let dst = Dst::strided(&mut o[h * dh..], d);
                gemm(
                    dst,
                    View::dense(&s, q_rows, t),
                    v,
                    Mode::Set,
                    Threads::Caller,
                )?;
            }
            Ok(())
        })
}

/// Runs the layers on `tokens` (`[n, t, d]`, embeddings with CLS and positions) and returns
/// the CLS token after the final LayerNorm, `[n, d]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn cls_forward(
    tokens: &Tensor,
    layers: &[LayerRef<'_>],
    norm: (&Tensor, &Tensor),
    heads: usize,
    mlp_hidden: usize,
    eps: f32,
) -> Result<Tensor> {
    let (n, t, d) = tokens.dims3()?;
    let rows = n * t;
    let mut x = with_f32(tokens, |s| s.to_vec())?;
    let m = mlp_hidden;
    let fc1_width = layers.first().map_or(m, |l| l.fc1.1.elem_count());
    let mut h = vec![0f32; rows * d];
    let mut qkv = vec![0f32; rows * 3 * d];
    let mut att = vec![0f32; rows * d];
    let mut proj = vec![0f32; rows * d];
    let mut f = vec![0f32; rows * fc1_width];
    for (i, l) in layers.iter().enumerate() {
        let last = i + 1 == layers.len();
        layer_norm(&x, d, l.norm1, eps, &mut h)?;
        dense(&h, rows, d, l.qkv, &mut qkv)?;
        let q_rows = if last { 1 } else { t };
        attention(&qkv, n, t, d, heads, q_rows, &mut att)?;
        if last {
            // only the CLS rows go on: keep them, compacted
            x = x
                .chunks_exact(t * d)
                .flat_map(|img| img[..d].to_vec())
                .collect();
        }
        let r = n * q_rows;
        matmul(&att, r, d, l.out.0, &mut proj)?;
        residual(&mut x, &proj[..r * d], l.out.1, l.ls1)?;
        layer_norm(&x, d, l.norm2, eps, &mut h[..r * d])?;
        if l.swiglu {
            dense(&h, r, d, l.fc1, &mut f)?;
            // SiLU(gate) ⊙ up, written into the first half of each row's buffer
            let w = l.fc1.1.elem_count();
            let half = w / 2;
            for row in f[..r * w].chunks_exact_mut(w) {
                for j in 0..half {
                    let g = row[j];
                    row[j] = g / (1.0 + (-g).exp()) * row[half + j];
                }
            }
            let packed: Vec<f32> = f[..r * w]
                .chunks_exact(w)
                .flat_map(|row| row[..half].to_vec())
                .collect();
            matmul(&packed, r, half, l.fc2.0, &mut proj)?;
        } else {
            matmul(&h, r, d, l.fc1.0, &mut f)?;
            gelu_bias(&mut f[..r * m], l.fc1.1)?;
            matmul(&f, r, m, l.fc2.0, &mut proj)?;
        }
        residual(&mut x, &proj[..r * d], l.fc2.1, l.ls2)?;
    }
    if layers.is_empty() {
        x = x
            .chunks_exact(t * d)
            .flat_map(|img| img[..d].to_vec())
            .collect();
    }
    let mut y = vec![0f32; n * d];
    layer_norm(&x, d, norm, eps, &mut y)?;
    Ok(Tensor::from_vec(y, (n, d), tokens.device())?)
}
