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

    /// The attention weights `P` `[W, W]` of head `h` of one sequence (`qkv` its `[W, 3d]`).
    fn probs(&self, qkv: &[f32], bias: &[f32], w: usize, d: usize, h: usize, p: &mut [f32]) {
        let dh = d / self.heads;
        let scale = 1.0 / (dh as f32).sqrt();
        for i in 0..w {
            let q = &qkv[i * 3 * d + h * dh..][..dh];
            let row = &mut p[i * w..(i + 1) * w];
            let mut max = f32::NEG_INFINITY;
            for (j, s) in row.iter_mut().enumerate() {
                let k = &qkv[j * 3 * d + d + h * dh..][..dh];
                let dot: f32 = q.iter().zip(k).map(|(a, b)| a * b).sum();
                *s = dot * scale + bias[j];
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
        let mut out = vec![0.0f32; n * w * d];
        out.par_chunks_mut(w * d)
            .zip(qkv.par_chunks(w * 3 * d).zip(bias.par_chunks(w)))
            .for_each(|(o, (x, b))| {
                let mut p = vec![0.0f32; w * w];
                for h in 0..self.heads {
                    self.probs(x, b, w, d, h, &mut p);
                    for i in 0..w {
                        let oi = &mut o[i * d + h * dh..][..dh];
                        for j in 0..w {
                            let v = &x[j * 3 * d + 2 * d + h * dh..][..dh];
                            let pij = p[i * w + j];
                            oi.iter_mut().zip(v).for_each(|(a, b)| *a += pij * b);
                        }
                    }
                }
            });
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
        let scale = 1.0 / (dh as f32).sqrt();
        let (x_d, b_d, g_d) = (data(qkv)?, data(bias)?, data(grad)?);
        let (xs, bs, g) = (x_d.as_slice(), b_d.as_slice(), g_d.as_slice());
        if xs.len() != n * w * 3 * d || bs.len() != n * w || g.len() != n * w * d {
            candle_core::bail!("attention: backward got tensors of the wrong size")
        }
        let mut dx = vec![0.0f32; n * w * 3 * d];
        dx.par_chunks_mut(w * 3 * d)
            .zip(xs.par_chunks(w * 3 * d))
            .zip(bs.par_chunks(w).zip(g.par_chunks(w * d)))
            .for_each(|((dxs, x), (b, go))| {
                let mut p = vec![0.0f32; w * w];
                let mut ds = vec![0.0f32; w * w];
                for h in 0..self.heads {
                    self.probs(x, b, w, d, h, &mut p);
                    let (qo, ko, vo) = (h * dh, d + h * dh, 2 * d + h * dh);
                    // dP = dO vᵀ, dS = P ⊙ (dP − Σ_j dP ⊙ P), dv = Pᵀ dO
                    for i in 0..w {
                        let gi = &go[i * d + h * dh..][..dh];
                        let mut dot = 0.0f32;
                        for j in 0..w {
                            let v = &x[j * 3 * d + vo..][..dh];
                            let dp: f32 = gi.iter().zip(v).map(|(a, b)| a * b).sum();
                            ds[i * w + j] = dp;
                            dot += dp * p[i * w + j];
                            let pij = p[i * w + j];
                            let dv = &mut dxs[j * 3 * d + vo..][..dh];
                            dv.iter_mut().zip(gi).for_each(|(a, b)| *a += pij * b);
                        }
                        for j in 0..w {
                            ds[i * w + j] = p[i * w + j] * (ds[i * w + j] - dot) * scale;
                        }
                    }
                    // dq = dS k, dk = dSᵀ q
                    for i in 0..w {
                        for j in 0..w {
                            let s = ds[i * w + j];
                            if s == 0.0 {
                                continue;
                            }
                            for c in 0..dh {
                                dxs[i * 3 * d + qo + c] += s * x[j * 3 * d + ko + c];
                                dxs[j * 3 * d + ko + c] += s * x[i * 3 * d + qo + c];
                            }
                        }
                    }
                }
            });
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
