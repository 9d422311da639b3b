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

/// `row` ← `softmax(row · scale + bias)`, with girl-nn's branch-free [`exp`](crate::simd::exp)
/// so that the loop vectorises (a padded key, bias −10⁹, gets weight e⁻⁸⁷ relative to the
/// largest, not exactly 0).
#[inline(always)]
fn softmax_row(row: &mut [f32], bias: &[f32], scale: f32) {
    let mut max = f32::NEG_INFINITY;
    for (s, &b) in row.iter_mut().zip(bias) {
        *s = *s * scale + b;
        max = max.max(*s);
    }
    // the exponentials in a loop of their own (it vectorises), then their sum in order
    row.iter_mut().for_each(|s| *s = crate::simd::exp(*s - max));
    let total: f32 = row.iter().fold(0.0, |t, &s| t + s);
    let inv = 1.0 / total;
    row.iter_mut().for_each(|s| *s *= inv);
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
        softmax_row(row, bias, scale);
    }
}

/// A head's keys (or values) at column `col` of `x` `[W, 3d]`, transposed to `[DH][W]`.
#[inline(always)]
fn transposed<const W: usize, const DH: usize>(x: &[f32], d: usize, col: usize) -> [[f32; W]; DH] {
    let mut t = [[0.0f32; W]; DH];
    for j in 0..W {
        let row: &[f32; DH] = x[j * 3 * d + col..][..DH].try_into().unwrap();
        for c in 0..DH {
            t[c][j] = row[c];
        }
    }
    t
}

/// The weights `p` `[W]` of query row `q` against the transposed keys `kt`: the same sums, in
/// the same order, as [`probs`], at sizes the compiler knows (the rows stay in registers).
#[inline(always)]
fn probs_row<const W: usize, const DH: usize>(
    q: &[f32; DH],
    kt: &[[f32; W]; DH],
    bias: &[f32; W],
    scale: f32,
) -> [f32; W] {
    let mut s = [0.0f32; W];
    for c in 0..DH {
        let qc = q[c];
        for j in 0..W {
            s[j] += qc * kt[c][j];
        }
    }
    softmax_row(&mut s, bias, scale);
    s
}

/// [`seq_fwd`] for one head at compile-time sizes (windows of W, heads DH wide): the same
/// arithmetic in the same order, so the same bits.
#[inline(always)]
fn head_fwd<const W: usize, const DH: usize>(x: &[f32], bias: &[f32], h: usize, o: &mut [f32]) {
    let d = o.len() / W;
    let (qo, vo) = (h * DH, 2 * d + h * DH);
    let scale = 1.0 / (DH as f32).sqrt();
    let bias: &[f32; W] = bias[..W].try_into().unwrap();
    let kt = transposed::<W, DH>(x, d, d + h * DH);
    for i in 0..W {
        let q: &[f32; DH] = x[i * 3 * d + qo..][..DH].try_into().unwrap();
        let p = probs_row(q, &kt, bias, scale);
        let mut acc = [0.0f32; DH];
        for j in 0..W {
            let v: &[f32; DH] = x[j * 3 * d + vo..][..DH].try_into().unwrap();
            for c in 0..DH {
                acc[c] += p[j] * v[c];
            }
        }
        o[i * d + h * DH..][..DH].copy_from_slice(&acc);
    }
}

/// [`seq_bwd`] for one head at compile-time sizes: the same sums in the same order. `dx` gets
/// the head's dq, dk, dv written (not added).
#[inline(always)]
fn head_bwd<const W: usize, const DH: usize>(
    x: &[f32],
    bias: &[f32],
    go: &[f32],
    h: usize,
    dx: &mut [f32],
) {
    let d = go.len() / W;
    let (qo, ko, vo) = (h * DH, d + h * DH, 2 * d + h * DH);
    let scale = 1.0 / (DH as f32).sqrt();
    let bias: &[f32; W] = bias[..W].try_into().unwrap();
    let kt = transposed::<W, DH>(x, d, ko);
    let vt = transposed::<W, DH>(x, d, vo);
    let mut dk = [[0.0f32; DH]; W];
    let mut dv = [[0.0f32; DH]; W];
    let mut ds = [[0.0f32; W]; W];
    for i in 0..W {
        let q: &[f32; DH] = x[i * 3 * d + qo..][..DH].try_into().unwrap();
        let p = probs_row(q, &kt, bias, scale);
        let g: &[f32; DH] = go[i * d + h * DH..][..DH].try_into().unwrap();
        // dP = dO vᵀ, dS = P ⊙ (dP − Σ_j dP ⊙ P), dv = Pᵀ dO
        let mut dp = [0.0f32; W];
        for c in 0..DH {
            for j in 0..W {
                dp[j] += g[c] * vt[c][j];
            }
        }
        let mut dot = 0.0f32;
        for j in 0..W {
            dot += dp[j] * p[j];
            for c in 0..DH {
                dv[j][c] += p[j] * g[c];
            }
        }
        for j in 0..W {
            ds[i][j] = p[j] * (dp[j] - dot) * scale;
        }
        // dq = dS k over j in order
        let mut dq = [0.0f32; DH];
        for j in 0..W {
            let k: &[f32; DH] = x[j * 3 * d + ko..][..DH].try_into().unwrap();
            for c in 0..DH {
                dq[c] += ds[i][j] * k[c];
            }
        }
        dx[i * 3 * d + qo..][..DH].copy_from_slice(&dq);
    }
    // dk = dSᵀ q over i in order
    for i in 0..W {
        let q: &[f32; DH] = x[i * 3 * d + qo..][..DH].try_into().unwrap();
        for j in 0..W {
            for c in 0..DH {
                dk[j][c] += ds[i][j] * q[c];
            }
        }
    }
    for j in 0..W {
        dx[j * 3 * d + ko..][..DH].copy_from_slice(&dk[j]);
        dx[j * 3 * d + vo..][..DH].copy_from_slice(&dv[j]);
    }
}

/// Whether [`seq_fwd`] and [`seq_bwd`] take the compile-time-size path for windows of `w` and
/// heads `dh` wide (the MSAE's: 16 positions, 8 or 16 wide).
fn sized(w: usize, dh: usize) -> bool {
    w == 16 && (dh == 8 || dh == 16)
}

simd_fn! {
    /// The forward pass of one sequence: `o` `[W, d]` (zeroed) from `x` `[W, 3d]` and its key
    /// bias `[W]`; `scratch` holds `W² + dh·W` floats. `generic` keeps to the run-time-size loops.
    pub(crate) fn seq_fwd(heads: usize, x: &[f32], bias: &[f32], w: usize, o: &mut [f32], scratch: &mut [f32], generic: bool) {
        let d = o.len() / w;
        let dh = d / heads;
        if !generic && sized(w, dh) {
            for h in 0..heads {
                match dh {
                    8 => head_fwd::<16, 8>(x, bias, h, o),
                    _ => head_fwd::<16, 16>(x, bias, h, o),
                }
            }
            return;
        }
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
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn seq_bwd(heads: usize, x: &[f32], bias: &[f32], go: &[f32], w: usize, dx: &mut [f32], scratch: &mut [f32], generic: bool) {
        let d = go.len() / w;
        let dh = d / heads;
        if !generic && sized(w, dh) {
            for h in 0..heads {
                match dh {
                    8 => head_bwd::<16, 8>(x, bias, go, h, dx),
                    _ => head_bwd::<16, 16>(x, bias, go, h, dx),
                }
            }
            return;
        }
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
    /// Keeps to the loops over run-time sizes even where compile-time-size kernels exist (the
    /// MSAE's windows of 16, heads 8 or 16 wide); both give the same bits.
    pub generic: bool,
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
        let (heads, generic) = (self.heads, self.generic);
        let mut out = vec![0.0f32; n * w * d];
        out.par_chunks_mut(w * d)
            .zip(qkv.par_chunks(w * 3 * d).zip(bias.par_chunks(w)))
            .for_each_init(
                || vec![0.0f32; w * w + dh * w],
                |scratch, (o, (x, b))| seq_fwd(heads, x, b, w, o, scratch, generic),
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
        let (heads, generic) = (self.heads, self.generic);
        let mut dx = vec![0.0f32; n * w * 3 * d];
        dx.par_chunks_mut(w * 3 * d)
            .zip(xs.par_chunks(w * 3 * d))
            .zip(bs.par_chunks(w).zip(g.par_chunks(w * d)))
            .for_each_init(
                || vec![0.0f32; 2 * w * w + 2 * dh * w],
                |scratch, ((dxs, x), (b, go))| seq_bwd(heads, x, b, go, w, dxs, scratch, generic),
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
        return qkv.contiguous()?.apply_op2(
            &bias.detach().contiguous()?,
            Attention {
                heads,
                generic: false,
            },
        );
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

    /// The values and the qkv gradient of the fused op with the given path, for `y · r`.
    fn fused(
        qkv: &Var,
        bias: &Tensor,
        r: &Tensor,
        heads: usize,
        generic: bool,
    ) -> (Vec<f32>, Vec<f32>) {
        let y = qkv
            .as_tensor()
            .apply_op2(bias, Attention { heads, generic })
            .unwrap();
        let g = (&y * r).unwrap().sum_all().unwrap().backward().unwrap();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        (flat(&y), flat(g.get(qkv.as_tensor()).unwrap()))
    }

    /// The compile-time-size kernels (windows of 16, heads 8 and 16 wide) give the bits of the
    /// run-time-size loops, and both match the candle-op reference at a size neither kernel is
    /// specialised for.
    #[test]
    fn sized_kernels_give_the_generic_bits() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(12);
        for (n, w, heads, dh) in [(9, 16, 4, 8), (9, 16, 4, 16), (9, 16, 2, 16), (5, 7, 3, 5)] {
            let d = heads * dh;
            let qkv =
                Var::from_tensor(&noise.randn((n, w, 3 * d), DType::F32, &dev).unwrap()).unwrap();
            let bias: Vec<f32> = (0..n * w)
                .map(|i| if (i % w) < (i / w) % 4 { -1e9 } else { 0.0 })
                .collect();
            let bias = Tensor::from_vec(bias, (n, w), &dev).unwrap();
            let r = noise.randn((n, w, d), DType::F32, &dev).unwrap();
            let (ys, gs) = fused(&qkv, &bias, &r, heads, false);
            let (yg, gg) = fused(&qkv, &bias, &r, heads, true);
            assert!(
                ys.iter().zip(&yg).all(|(a, b)| a.to_bits() == b.to_bits()),
                "values differ at {n}×{w}, {heads} heads of {dh}"
            );
            assert!(
                gs.iter().zip(&gg).all(|(a, b)| a.to_bits() == b.to_bits()),
                "gradients differ at {n}×{w}, {heads} heads of {dh}"
            );
            let yo = attention_ops(qkv.as_tensor(), &bias, heads).unwrap();
            let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let t = |v: Vec<f32>, like: &Tensor| Tensor::from_vec(v, like.dims(), &dev).unwrap();
            let ev = max_rel_diff(&t(ys, &yo), &yo);
            let go = go.get(qkv.as_tensor()).unwrap();
            let eg = max_rel_diff(&t(gs, go), go);
            assert!(
                ev < 1e-5 && eg < 1e-4,
                "{n}×{w}, {heads}×{dh}: values {ev}, gradients {eg}"
            );
        }
    }
}
