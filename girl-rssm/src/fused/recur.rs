//! The GRU + posterior recurrence of [`crate::Rssm::observe`] as one fused CPU op with a
//! hand-written backward pass (BPTT over raw buffers).
//!
//! Written with candle ops, each of the T steps is some 25 small ops, and their backward
//! allocates and zero-fills a gradient buffer per op (the `narrow` of the precomputed embedding
//! term alone builds a full `[B, T, hidden]` gradient at every step), so that the recurrence's
//! share of a train step's time was far above its share of the FLOPs. Here the sequential
//! part is three GEMMs per step forward and three backward on buffers allocated once, and the
//! weight gradients are three GEMMs over all B·T positions after the loop.
//!
//! What does not depend on the recurrence stays outside, in candle ops that autodiff handles:
//! the action's share of the GRU gates plus the GRU bias (`a_{t−1}·W_a + b`), and the
//! embedding's share of the posterior's first layer plus its bias (`e_t·W_e + b_h`), both
//! computed for every position at once and handed in as `inputs`. Their gradients come back
//! as this op's gradient with respect to `inputs`, and candle's GEMMs turn them into the weight
//! gradients of `W_a`, `b`, `W_e`, `b_h` and the encoder.
//!
//! Per step t and sequence b (`k_t = 1 − is_first_t`; `h_{−1} = z_{−1} = 0`):
//!
//! ```text
//! x   = [k_t·z_{t−1}, k_t·h_{t−1}]                  (the action part is in `inputs`)
//! g   = inputs_gru[t] + x·W_zh                        [r | c | u] pre-activations
//! r = σ(g_r),  ĥ = tanh(r ⊙ g_c),  u = σ(g_u − 1),  h_t = x_h + u ⊙ (ĥ − x_h)
//! q   = elu(inputs_post[t] + h_t·W_ph)
//! raw = q·W_po + b_po,   μ_t = raw[..d],   σ_t = 2·σ(raw[d..]/2) + min_std
//! z_t = μ_t + σ_t ⊙ ε_t
//! ```
//!
//! which is exactly [`crate::Rssm`]'s `gru_step` + `posterior_step` loop; the unit tests check
//! outputs and every gradient against that loop. Other devices use the loop.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};

use girl_nn::cpu::{col_sums, data, elu, elu_slope, sigmoid, slice, tanh};
use girl_nn::{gemm, simd_fn, MatRef as Mat, Mode, Packed, Threads};

simd_fn! {
    /// One row of the GRU cell: gates from the pre-activations `g = [g_r | g_c | g_u]` and
    /// the masked previous state `hm`; writes `r, g_c, ĥ, u` and `h`.
    pub(crate) fn gru_cell(
        g: &[f32],
        hm: &[f32],
        r: &mut [f32],
        gc: &mut [f32],
        cand: &mut [f32],
        u: &mut [f32],
        h: &mut [f32],
    ) {
        let n = h.len();
        let (g_r, g_c, g_u) = (&g[..n], &g[n..2 * n], &g[2 * n..3 * n]);
        let (hm, r, gc, cand, u) = (&hm[..n], &mut r[..n], &mut gc[..n], &mut cand[..n], &mut u[..n]);
        for j in 0..n {
            let rj = sigmoid(g_r[j]);
            let cj = tanh(rj * g_c[j]);
            let uj = sigmoid(g_u[j] - 1.0);
            r[j] = rj;
            gc[j] = g_c[j];
            cand[j] = cj;
            u[j] = uj;
            h[j] = hm[j] + uj * (cj - hm[j]);
        }
    }
}

simd_fn! {
    /// The backward pass of one row of [`gru_cell`]: from `dh` and the saved
    /// `[r, g_c, ĥ, u, hm, dh]`, the gradients of the three pre-activations and of `hm`
    /// through the direct path `h = hm (1 − u) + u ĥ` (the path through `x·W` is added by the
    /// caller).
    pub(crate) fn gru_cell_bwd(
        saved: [&[f32]; 6],
        dg_r: &mut [f32],
        dg_c: &mut [f32],
        dg_u: &mut [f32],
        dhm: &mut [f32],
    ) {
        let n = dhm.len();
        let [r, gc, cand, u, hm, dh] = saved.map(|v| &v[..n]);
        let (dg_r, dg_c, dg_u) = (&mut dg_r[..n], &mut dg_c[..n], &mut dg_u[..n]);
        for j in 0..n {
            let g = dh[j];
            let dpc = g * u[j] * (1.0 - cand[j] * cand[j]);
            dg_r[j] = dpc * gc[j] * r[j] * (1.0 - r[j]);
            dg_c[j] = dpc * r[j];
            dg_u[j] = g * (cand[j] - hm[j]) * u[j] * (1.0 - u[j]);
            dhm[j] = g * (1.0 - u[j]);
        }
    }
}

simd_fn! {
    /// `v ← elu(v)`.
    fn elu_in_place(v: &mut [f32]) {
        v.iter_mut().for_each(|x| *x = elu(*x));
    }
}

simd_fn! {
    /// `g ← g ⊙ elu′`, read from the output `y`.
    fn times_elu_slope(g: &mut [f32], y: &[f32]) {
        g.iter_mut().zip(y).for_each(|(g, &y)| *g *= elu_slope(y));
    }
}

/// The sizes of the recurrence.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Dims {
    /// Sequences.
    pub b: usize,
    /// Steps.
    pub t: usize,
    /// `deter` (GRU width).
    pub n: usize,
    /// `stoch`.
    pub d: usize,
    /// The action dimension.
    pub a: usize,
    /// The posterior's hidden width.
    pub hid: usize,
}

impl Dims {
    /// The GRU input width `d + a + n`.
    fn xw(&self) -> usize {
        self.d + self.a + self.n
    }

    /// Offsets of the packed weights
    /// `[W_gru (d+a+n)×3n | b_gru 3n | W_ph n×hid | b_ph hid | W_po hid×2d | b_po 2d]`,
    /// the last entry being the total length.
    pub fn offsets(&self) -> [usize; 7] {
        let Dims { n, d, hid, .. } = *self;
        let mut o = [0; 7];
        let sizes = [self.xw() * 3 * n, 3 * n, n * hid, hid, hid * 2 * d, 2 * d];
        for (i, s) in sizes.iter().enumerate() {
            o[i + 1] = o[i] + s;
        }
        o
    }

    /// Width of one position of `data`: `[ε d | k 1 | a a]`.
    pub fn data_width(&self) -> usize {
        self.d + 1 + self.a
    }

    /// Width of one position of the output: `[h n | z d | μ d | σ d]`.
    pub fn out_width(&self) -> usize {
        self.n + 3 * self.d
    }
}

/// What the forward pass keeps for the backward pass, time-major (`[T, B, ·]`).
struct Saved {
    /// The GRU input `x = [k·z_{t−1}, k·a_t, k·h_{t−1}]`, `[T, B, d + a + n]`.
    x: Vec<f32>,
    /// `r, g_c, ĥ, u` as four planes per step, `[T, 4, B, n]`.
    gates: Vec<f32>,
    /// `h_t`, `[T, B, n]`.
    h: Vec<f32>,
    /// `q_t` (after the ELU), `[T, B, hid]`.
    q: Vec<f32>,
    /// `σ_t`, `[T, B, d]`.
    std: Vec<f32>,
    /// `ε_t`, `[T, B, d]`.
    eps: Vec<f32>,
    /// `k_t`, `[T, B]`.
    keep: Vec<f32>,
}

/// The fused op: `weights` (packed, 1-D, see [`Dims::offsets`]) × `embed` `[B, T, hid]` (the
/// embedding's share `e_t·W_e` of the posterior's first layer) × `data` `[B, T, d + 1 + a]`
/// (`[ε_t, k_t, a_{t−1}]`, no gradient) → `[B, T, n + 3d]` (`[h, z, μ, σ]`).
pub(crate) struct PosteriorRoll {
    dims: Dims,
    min_std: f32,
    saved: Mutex<Option<Saved>>,
}

impl PosteriorRoll {
    pub fn new(dims: Dims, min_std: f64) -> Self {
        Self {
            dims,
            min_std: min_std as f32,
            saved: Mutex::new(None),
        }
    }
}

fn poisoned<T>(_: T) -> candle_core::Error {
    candle_core::Error::Msg("posterior roll: a thread panicked while holding its state".into())
}

impl CustomOp3 for PosteriorRoll {
    fn name(&self) -> &'static str {
        "posterior-roll"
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
        let dm = self.dims;
        let Dims { b, t, n, d, a, hid } = dm;
        let (xw, dw, ow) = (dm.xw(), dm.data_width(), dm.out_width());
        let o = dm.offsets();
        let w = slice(s1, l1, "weights", o[6])?;
        let embed = slice(s2, l2, "embedding term", b * t * hid)?;
        let data = slice(s3, l3, "noise, mask and actions", b * t * dw)?;
        let w_gru = Mat::dense(&w[o[0]..o[1]], xw, 3 * n);
        let b_gru = &w[o[1]..o[2]];
        let w_ph = Mat::dense(&w[o[2]..o[3]], n, hid);
        let b_ph = &w[o[3]..o[4]];
        let w_po = Mat::dense(&w[o[4]..o[5]], hid, 2 * d);
        let b_po = &w[o[5]..o[6]];
        // the weights packed once for the 50-row products of every step
        let (p_gru, p_ph, p_po) = (Packed::new(w_gru), Packed::new(w_ph), Packed::new(w_po));

        let mut sv = Saved {
            x: vec![0.0; t * b * xw],
            gates: vec![0.0; t * b * 4 * n],
            h: vec![0.0; t * b * n],
            q: vec![0.0; t * b * hid],
            std: vec![0.0; t * b * d],
            eps: vec![0.0; t * b * d],
            keep: vec![0.0; t * b],
        };
        let mut z = vec![0.0f32; t * b * d];
        let mut mean = vec![0.0f32; t * b * d];
        let mut g = vec![0.0f32; b * 3 * n];
        let mut raw = vec![0.0f32; b * 2 * d];
        let plane = b * n;
        for ti in 0..t {
            // the mask, the noise and x = [k·z_{t−1}, k·a_t, k·h_{t−1}]
            for bi in 0..b {
                let row = ti * b + bi;
                let src = &data[(bi * t + ti) * dw..(bi * t + ti + 1) * dw];
                let k = src[d];
                sv.keep[row] = k;
                sv.eps[row * d..(row + 1) * d].copy_from_slice(&src[..d]);
                let x = &mut sv.x[row * xw..(row + 1) * xw];
                for (xj, &aj) in x[d..d + a].iter_mut().zip(&src[d + 1..]) {
                    *xj = k * aj;
                }
                if ti > 0 {
                    let prev = row - b;
                    for (xj, &zj) in x[..d].iter_mut().zip(&z[prev * d..(prev + 1) * d]) {
                        *xj = k * zj;
                    }
                    for (xj, &hj) in x[d + a..].iter_mut().zip(&sv.h[prev * n..(prev + 1) * n]) {
                        *xj = k * hj;
                    }
                }
            }
            // g = b_gru + x·W_gru
            for gr in g.chunks_exact_mut(3 * n) {
                gr.copy_from_slice(b_gru);
            }
            let xs = &sv.x[ti * b * xw..(ti + 1) * b * xw];
            gemm(
                &mut g,
                Mat::dense(xs, b, xw),
                &p_gru,
                Mode::Add,
                Threads::Halves,
            )?;
            // the gates and h_t
            let (gates, h) = (
                &mut sv.gates[ti * 4 * plane..(ti + 1) * 4 * plane],
                &mut sv.h[ti * plane..(ti + 1) * plane],
            );
            let (rs, rest) = gates.split_at_mut(plane);
            let (gcs, rest) = rest.split_at_mut(plane);
            let (cands, us) = rest.split_at_mut(plane);
            for bi in 0..b {
                let gr = &g[bi * 3 * n..(bi + 1) * 3 * n];
                let hm = &xs[bi * xw + d + a..(bi + 1) * xw];
                let o = bi * n..(bi + 1) * n;
                let (r, gc, cand, u, h) = (
                    &mut rs[o.clone()],
                    &mut gcs[o.clone()],
                    &mut cands[o.clone()],
                    &mut us[o.clone()],
                    &mut h[o],
                );
                gru_cell(gr, hm, r, gc, cand, u, h);
            }
            // q = elu(e_t·W_e + b_ph + h·W_ph)
            let q = &mut sv.q[ti * b * hid..(ti + 1) * b * hid];
            for (bi, qr) in q.chunks_exact_mut(hid).enumerate() {
                let src = &embed[(bi * t + ti) * hid..(bi * t + ti + 1) * hid];
                for ((qj, &ej), &bj) in qr.iter_mut().zip(src).zip(b_ph) {
                    *qj = ej + bj;
                }
            }
            gemm(
                &mut *q,
                Mat::dense(&sv.h[ti * plane..(ti + 1) * plane], b, n),
                &p_ph,
                Mode::Add,
                Threads::Halves,
            )?;
            elu_in_place(q);
            // raw = b_po + q·W_po; μ, σ, z
            for rr in raw.chunks_exact_mut(2 * d) {
                rr.copy_from_slice(b_po);
            }
            gemm(
                &mut raw,
                Mat::dense(q, b, hid),
                &p_po,
                Mode::Add,
                Threads::Halves,
            )?;
            for bi in 0..b {
                let row = ti * b + bi;
                for j in 0..d {
                    let m = raw[bi * 2 * d + j];
                    let s = 2.0 * sigmoid(0.5 * raw[bi * 2 * d + d + j]) + self.min_std;
                    mean[row * d + j] = m;
                    sv.std[row * d + j] = s;
                    z[row * d + j] = m + s * sv.eps[row * d + j];
                }
            }
        }
        // [h, z, μ, σ] per position, batch-major
        let mut out = vec![0.0f32; b * t * ow];
        for bi in 0..b {
            for ti in 0..t {
                let row = ti * b + bi;
                let dst = &mut out[(bi * t + ti) * ow..(bi * t + ti + 1) * ow];
                dst[..n].copy_from_slice(&sv.h[row * n..(row + 1) * n]);
                dst[n..n + d].copy_from_slice(&z[row * d..(row + 1) * d]);
                dst[n + d..n + 2 * d].copy_from_slice(&mean[row * d..(row + 1) * d]);
                dst[n + 2 * d..].copy_from_slice(&sv.std[row * d..(row + 1) * d]);
            }
        }
        *self.saved.lock().map_err(poisoned)? = Some(sv);
        Ok((CpuStorage::F32(out), Shape::from((b, t, ow))))
    }

    fn bwd(
        &self,
        weights: &Tensor,
        _embed: &Tensor,
        _data: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dm = self.dims;
        let Dims { b, t, n, d, a, hid } = dm;
        let (xw, ow) = (dm.xw(), dm.out_width());
        let guard = self.saved.lock().map_err(poisoned)?;
        let Some(sv) = guard.as_ref() else {
            candle_core::bail!("posterior roll: backward before forward")
        };
        let o = dm.offsets();
        let (w_d, dout_d) = (data(weights)?, data(grad_res)?);
        let (w, dout) = (w_d.as_slice(), dout_d.as_slice());
        if w.len() != o[6] || dout.len() != b * t * ow {
            candle_core::bail!("posterior roll: backward got tensors of the wrong size")
        }
        // the transposed weights of the loop's products, packed straight from transposed views
        // (the action rows of W_gru are left out: nothing upstream needs d/da)
        let zh_rows: Vec<f32> = w[o[0]..o[1]]
            .chunks_exact(3 * n)
            .enumerate()
            .filter(|(i, _)| *i < d || *i >= d + a)
            .flat_map(|(_, r)| r.iter().copied())
            .collect();
        let (p_zh_t, p_ph_t, p_po_t) = (
            Packed::new(Mat::dense(&zh_rows, d + n, 3 * n).t()),
            Packed::new(Mat::dense(&w[o[2]..o[3]], n, hid).t()),
            Packed::new(Mat::dense(&w[o[4]..o[5]], hid, 2 * d).t()),
        );

        let mut dg = vec![0.0f32; t * b * 3 * n];
        let mut dq = vec![0.0f32; t * b * hid];
        let mut draw = vec![0.0f32; t * b * 2 * d];
        let mut dh = vec![0.0f32; b * n];
        let mut dx = vec![0.0f32; b * (d + n)];
        let mut dh_next = vec![0.0f32; b * n];
        let mut dz_next = vec![0.0f32; b * d];
        let plane = b * n;
        for ti in (0..t).rev() {
            // z = μ + σ ε;  σ = 2 s(raw/2) + min  ⇒  dσ/draw = s (1 − s)
            for bi in 0..b {
                let row = ti * b + bi;
                let go = &dout[(bi * t + ti) * ow..(bi * t + ti + 1) * ow];
                let dr = &mut draw[row * 2 * d..(row + 1) * 2 * d];
                for j in 0..d {
                    let dz = go[n + j] + dz_next[bi * d + j];
                    let dmean = go[n + d + j] + dz;
                    let dstd = go[n + 2 * d + j] + dz * sv.eps[row * d + j];
                    let s = 0.5 * (sv.std[row * d + j] - self.min_std);
                    dr[j] = dmean;
                    dr[d + j] = dstd * s * (1.0 - s);
                }
            }
            // dq = draw·W_poᵀ ⊙ elu′
            let dqs = &mut dq[ti * b * hid..(ti + 1) * b * hid];
            gemm(
                &mut *dqs,
                Mat::dense(&draw[ti * b * 2 * d..(ti + 1) * b * 2 * d], b, 2 * d),
                &p_po_t,
                Mode::Set,
                Threads::Halves,
            )?;
            let qs = &sv.q[ti * b * hid..(ti + 1) * b * hid];
            times_elu_slope(dqs, qs);
            // dh = dout_h + dh_next + dq·W_phᵀ
            for bi in 0..b {
                let go = &dout[(bi * t + ti) * ow..(bi * t + ti) * ow + n];
                for j in 0..n {
                    dh[bi * n + j] = go[j] + dh_next[bi * n + j];
                }
            }
            gemm(
                &mut dh,
                Mat::dense(dqs, b, hid),
                &p_ph_t,
                Mode::Add,
                Threads::Halves,
            )?;
            // the GRU cell
            let gates = &sv.gates[ti * 4 * plane..(ti + 1) * 4 * plane];
            let (rs, gcs, cands, us) = (
                &gates[..plane],
                &gates[plane..2 * plane],
                &gates[2 * plane..3 * plane],
                &gates[3 * plane..],
            );
            for bi in 0..b {
                let row = ti * b + bi;
                let hm = &sv.x[row * xw + d + a..(row + 1) * xw];
                let dgr = &mut dg[row * 3 * n..(row + 1) * 3 * n];
                let o = bi * n..(bi + 1) * n;
                let (r, gc, cand, u, dhb, dhn) = (
                    &rs[o.clone()],
                    &gcs[o.clone()],
                    &cands[o.clone()],
                    &us[o.clone()],
                    &dh[o.clone()],
                    &mut dh_next[o],
                );
                let (dgr_r, rest) = dgr.split_at_mut(n);
                let (dgr_c, dgr_u) = rest.split_at_mut(n);
                gru_cell_bwd([r, gc, cand, u, hm, dhb], dgr_r, dgr_c, dgr_u, dhn);
            }
            if ti == 0 {
                break;
            }
            // [dz, dh] = dg·W_zhᵀ; the state gradients flow to step t − 1 through the mask
            gemm(
                &mut dx,
                Mat::dense(&dg[ti * b * 3 * n..(ti + 1) * b * 3 * n], b, 3 * n),
                &p_zh_t,
                Mode::Set,
                Threads::Halves,
            )?;
            for bi in 0..b {
                let k = sv.keep[ti * b + bi];
                let dxb = &dx[bi * (d + n)..(bi + 1) * (d + n)];
                for j in 0..d {
                    dz_next[bi * d + j] = k * dxb[j];
                }
                for j in 0..n {
                    dh_next[bi * n + j] = k * (dh_next[bi * n + j] + dxb[d + j]);
                }
            }
        }
        // the weight gradients over all positions
        let rows = t * b;
        let mut dw = vec![0.0f32; o[6]];
        {
            let (dw_gru, rest) = dw.split_at_mut(o[1]);
            let (db_gru, rest) = rest.split_at_mut(o[2] - o[1]);
            let (dw_ph, rest) = rest.split_at_mut(o[3] - o[2]);
            let (db_ph, rest) = rest.split_at_mut(o[4] - o[3]);
            let (dw_po, db_po) = rest.split_at_mut(o[5] - o[4]);
            gemm(
                dw_gru,
                Mat::dense(&sv.x, rows, xw).t(),
                Mat::dense(&dg, rows, 3 * n),
                Mode::Set,
                Threads::Pool,
            )?;
            gemm(
                dw_ph,
                Mat::dense(&sv.h, rows, n).t(),
                Mat::dense(&dq, rows, hid),
                Mode::Set,
                Threads::Pool,
            )?;
            gemm(
                dw_po,
                Mat::dense(&sv.q, rows, hid).t(),
                Mat::dense(&draw, rows, 2 * d),
                Mode::Set,
                Threads::Pool,
            )?;
            col_sums(db_gru, &dg);
            col_sums(db_ph, &dq);
            col_sums(db_po, &draw);
        }
        // the gradient of the embedding term, batch-major
        let mut dembed = vec![0.0f32; b * t * hid];
        for bi in 0..b {
            for ti in 0..t {
                let row = ti * b + bi;
                dembed[(bi * t + ti) * hid..(bi * t + ti + 1) * hid]
                    .copy_from_slice(&dq[row * hid..(row + 1) * hid]);
            }
        }
        let dev = weights.device();
        Ok((
            Some(Tensor::from_vec(dw, o[6], dev)?),
            Some(Tensor::from_vec(dembed, (b, t, hid), dev)?),
            None,
        ))
    }
}

#[cfg(test)]
mod tests;
