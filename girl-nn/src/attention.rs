//! Multi-head self-attention over short sequences as one fused CPU op with its own backward
//! pass, beside its candle-op reference [`attention_ops`].
//!
//! The op reads the packed projection `qkv` `[N, W, 3·d]` (`[q | k | v]`, each `d = heads·dh`
//! wide, heads side by side: the layout a `[d, 3d]` linear layer writes) and a key bias `[N, W]`
//! (0 for a real position, a large negative number for padding), and writes
//! `softmax(q kᵀ / √dh + bias) v` per sequence and head as `[N, W, d]`, heads side by side: the
//! layout the output projection reads. Written in candle ops this is a dozen ops (the permute
//! and three contiguous copies of q, k, v, two batched matmuls of `N·heads` tiny products, the
//! softmax, the transpose back), each way; for the MSAE's windows of 16 states and 8-wide heads
//! their overhead is most of the attention's cost. The bias gets no gradient.

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use rayon::prelude::*;

use crate::cpu::{data, slice};
use crate::simd_fn;

/// `kt` `[dh, W]` ← the `dh` columns at `col` of the `W` rows of `x` `[W, 3d]` (a head's keys or
/// values, transposed so that the loops over positions run over contiguous memory).
fn transpose_head(x: &[f32], w: usize, d: usize, col: usize, dh: usize, kt: &mut [f32]) {
    for j in 0..w {
        let row = &x[j * 3 * d + col..][..dh];
        for (c, &v) in row.iter().enumerate() {
            kt[c * w + j] = v;
        }
    }
}

/// `p` `[W, W]` ← the attention weights of the head whose queries start at column `qo` of `x`
/// and whose keys are `kt` `[dh, W]`: `softmax(q kᵀ · scale + bias)` per row. Each score sums
/// over the head's columns in order, as the reference's matmul does.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn probs(
    x: &[f32],
    bias: &[f32],
    kt: &[f32],
    w: usize,
    d: usize,
    qo: usize,
    dh: usize,
    scale: f32,
    p: &mut [f32],
) {
    for i in 0..w {
        let q = &x[i * 3 * d + qo..][..dh];
        let row = &mut p[i * w..(i + 1) * w];
        row.fill(0.0);
        for (c, &qc) in q.iter().enumerate() {
            let k = &kt[c * w..(c + 1) * w];
            row.iter_mut().zip(k).for_each(|(s, &kc)| *s += qc * kc);
        }
        let mut max = f32::NEG_INFINITY;
        for (s, &b) in row.iter_mut().zip(bias) {
            *s = *s * scale + b;
            max = max.max(*s);
        }
        let mut total = 0.0f32;
        for s in row.iter_mut() {
            *s = (*s - max).exp();
            total += *s;
        }
        let inv = 1.0 / total;
        row.iter_mut().for_each(|s| *s *= inv);
    }
}

simd_fn! {
    /// The forward pass of one sequence: `o` `[W, d]` from `x` `[W, 3d]` and its key bias
    /// `[W]`; `scratch` holds `W² + dh·W` floats.
    fn seq_fwd(heads: usize, x: &[f32], bias: &[f32], w: usize, o: &mut [f32], scratch: &mut [f32]) {
        let d = o.len() / w;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let (p, kt) = scratch.split_at_mut(w * w);
        for h in 0..heads {
            transpose_head(x, w, d, d + h * dh, dh, kt);
            probs(x, bias, kt, w, d, h * dh, dh, scale, p);
            for i in 0..w {
                let oi = &mut o[i * d + h * dh..][..dh];
                for j in 0..w {
                    let v = &x[j * 3 * d + 2 * d + h * dh..][..dh];
                    let pij = p[i * w + j];
                    oi.iter_mut().zip(v).for_each(|(a, b)| *a += pij * b);
                }
            }
        }
    }
}

simd_fn! {
    /// The backward pass of one sequence: `dx` `[W, 3d]` (zeroed) from `x`, the bias and the
    /// output gradient `go` `[W, d]`; `scratch` holds `2·W² + 2·dh·W` floats.
    fn seq_bwd(heads: usize, x: &[f32], bias: &[f32], go: &[f32], w: usize, dx: &mut [f32], scratch: &mut [f32]) {
        let d = go.len() / w;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let (p, rest) = scratch.split_at_mut(w * w);
        let (ds, rest) = rest.split_at_mut(w * w);
        let (kt, vt) = rest.split_at_mut(dh * w);
        for h in 0..heads {
            let (qo, ko, vo) = (h * dh, d + h * dh, 2 * d + h * dh);
            transpose_head(x, w, d, ko, dh, kt);
            transpose_head(x, w, d, vo, dh, vt);
            probs(x, bias, kt, w, d, qo, dh, scale, p);
            // dP = dO vᵀ, dS = P ⊙ (dP − Σ_j dP ⊙ P), dv = Pᵀ dO
            for i in 0..w {
                let gi = &go[i * d + h * dh..][..dh];
                let dp = &mut ds[i * w..(i + 1) * w];
                dp.fill(0.0);
                for (c, &g) in gi.iter().enumerate() {
                    let v = &vt[c * w..(c + 1) * w];
                    dp.iter_mut().zip(v).for_each(|(s, &vc)| *s += g * vc);
                }
                let pi = &p[i * w..(i + 1) * w];
                let mut dot = 0.0f32;
                for (j, (&dpj, &pij)) in dp.iter().zip(pi).enumerate() {
                    dot += dpj * pij;
                    let dv = &mut dx[j * 3 * d + vo..][..dh];
                    dv.iter_mut().zip(gi).for_each(|(a, b)| *a += pij * b);
                }
                dp.iter_mut()
                    .zip(pi)
                    .for_each(|(s, &pij)| *s = pij * (*s - dot) * scale);
            }
            // dq = dS k, dk = dSᵀ q, each row summed over the other index in order
            for i in 0..w {
                let dq = &mut dx[i * 3 * d + qo..][..dh];
                for j in 0..w {
                    let s = ds[i * w + j];
                    let k = &x[j * 3 * d + ko..][..dh];
                    dq.iter_mut().zip(k).for_each(|(a, &b)| *a += s * b);
                }
            }
            for j in 0..w {
                let dk = &mut dx[j * 3 * d + ko..][..dh];
                for i in 0..w {
                    let s = ds[i * w + j];
                    let q = &x[i * 3 * d + qo..][..dh];
                    dk.iter_mut().zip(q).for_each(|(a, &b)| *a += s * b);
                }
            }
        }
    }
}

/// The fused attention of `heads` heads.
#[derive(Clone, Copy, Debug)]
pub struct Attention {
    /// Number of heads (divides `d`).
    pub heads: usize,
}

impl Attention {
    fn dims(&self, lq: &Layout, lb: &Layout) -> candle_core::Result<(usize, usize, usize)> {
        let (&[n, w, three_d], &[n2, w2]) = (lq.dims(), lb.dims()) else {
            candle_core::bail!("attention: expected qkv [N, W, 3d] and bias [N, W]")
        };
        let d = three_d / 3;
        if n != n2 || w != w2 || three_d % 3 != 0 || self.heads == 0 || d % self.heads != 0 {
            candle_core::bail!(
                "attention: qkv {:?}, bias {:?} and {} heads do not fit",
                lq.dims(),
                lb.dims(),
                self.heads
            )
        }
        Ok((n, w, d))
    }
}

impl CustomOp2 for Attention {
    fn name(&self) -> &'static str {
        "attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, w, d) = self.dims(l1, l2)?;
        let qkv = slice(s1, l1, "attention qkv", n * w * 3 * d)?;
        let bias = slice(s2, l2, "attention bias", n * w)?;
        let dh = d / self.heads;
        let heads = self.heads;
        let mut out = vec![0.0f32; n * w * d];
        out.par_chunks_mut(w * d)
            .zip(qkv.par_chunks(w * 3 * d).zip(bias.par_chunks(w)))
            .for_each_init(
                || vec![0.0f32; w * w + dh * w],
                |scratch, (o, (x, b))| seq_fwd(heads, x, b, w, o, scratch),
            );
        Ok((CpuStorage::F32(out), Shape::from((n, w, d))))
    }

    fn bwd(
        &self,
        qkv: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        if !qkv.track_op() {
            return Ok((None, None));
        }
        let (n, w, three_d) = qkv.dims3()?;
        let d = three_d / 3;
        let dh = d / self.heads;
        let (x_d, b_d, g_d) = (data(qkv)?, data(bias)?, data(grad)?);
        let (xs, bs, g) = (x_d.as_slice(), b_d.as_slice(), g_d.as_slice());
        if xs.len() != n * w * 3 * d || bs.len() != n * w || g.len() != n * w * d {
            candle_core::bail!("attention: backward got tensors of the wrong size")
        }
        let heads = self.heads;
        let mut dx = vec![0.0f32; n * w * 3 * d];
        dx.par_chunks_mut(w * 3 * d)
            .zip(xs.par_chunks(w * 3 * d))
            .zip(bs.par_chunks(w).zip(g.par_chunks(w * d)))
            .for_each_init(
                || vec![0.0f32; 2 * w * w + 2 * dh * w],
                |scratch, ((dxs, x), (b, go))| seq_bwd(heads, x, b, go, w, dxs, scratch),
            );
        drop((x_d, b_d, g_d));
        Ok((
            Some(Tensor::from_vec(dx, (n, w, 3 * d), qkv.device())?),
            None,
        ))
    }
}

/// Self-attention of `heads` heads from the packed `qkv` `[N, W, 3d]` with the key bias `[N, W]`
/// → `[N, W, d]`: the fused op on the CPU (f32), [`attention_ops`] elsewhere or with fused ops
/// off ([`crate::runtime::set_fused_ops`]).
pub fn attention(qkv: &Tensor, bias: &Tensor, heads: usize) -> candle_core::Result<Tensor> {
    if crate::runtime::fused_on(qkv.device()) && qkv.dtype() == candle_core::DType::F32 {
        return qkv
            .contiguous()?
            .apply_op2(&bias.detach().contiguous()?, Attention { heads });
    }
    attention_ops(qkv, bias, heads)
}

/// [`attention`] in candle's ops: the reference.
pub fn attention_ops(qkv: &Tensor, bias: &Tensor, heads: usize) -> candle_core::Result<Tensor> {
    let (n, w, three_d) = qkv.dims3()?;
    let d = three_d / 3;
    let dh = d / heads.max(1);
    let qkv = qkv
        .reshape((n, w, 3, heads, dh))?
        .permute((2, 0, 3, 1, 4))?;
    let q = (qkv.get(0)?.contiguous()? * (dh as f64).powf(-0.5))?;
    let k = qkv.get(1)?.contiguous()?;
    let v = qkv.get(2)?.contiguous()?;
    let bias = bias.detach().reshape((n, 1, 1, w))?;
    let att = crate::norm::softmax_last_ops(&q.matmul(&k.t()?)?.broadcast_add(&bias)?)?;
    att.matmul(&v)?.transpose(1, 2)?.reshape((n, w, d))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::max_rel_diff;
    use candle_core::{DType, Device, Var};
    use girl_traits::Noise;

    #[test]
    fn fused_attention_matches_candle_ops() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(11);
        let (n, w, heads, dh) = (23, 16, 4, 8);
        let d = heads * dh;
        let qkv = Var::from_tensor(&noise.randn((n, w, 3 * d), DType::F32, &dev).unwrap()).unwrap();
        // padding at the start of some windows, as at an episode start
        let bias: Vec<f32> = (0..n * w)
            .map(|i| if (i % w) < (i / w) % 5 { -1e9 } else { 0.0 })
            .collect();
        let bias = Tensor::from_vec(bias, (n, w), &dev).unwrap();
        let r = noise.randn((n, w, d), DType::F32, &dev).unwrap();
        let yf = attention(qkv.as_tensor(), &bias, heads).unwrap();
        let yo = attention_ops(qkv.as_tensor(), &bias, heads).unwrap();
        let ev = max_rel_diff(&yf, &yo);
        let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let eg = max_rel_diff(
            gf.get(qkv.as_tensor()).unwrap(),
            go.get(qkv.as_tensor()).unwrap(),
        );
        eprintln!("attention: values {ev:.1e}, gradients {eg:.1e}");
        assert!(ev < 1e-5 && eg < 1e-4, "values {ev}, gradients {eg}");
        assert!(attention(qkv.as_tensor(), &bias, 5).is_err());
    }
}
