//! The second layers of the K prior members (eq:prior, eq:gate) as one fused CPU op:
//! `raw_k = hidden_k·W2_k + b2_k`, `μ_k = raw_k[..d] + gate_k·W_g,k`,
//! `σ_k = 2·sigmoid(raw_k[d..]/2) + min_std`, for every member k at once.
//!
//! The first layers leave the members side by side in the columns (`[N, K·hid]` and
//! `[N, K·d_g]`); in candle ops each would be transposed into a member-major copy for a batched
//! matmul (a 25 MB copy forward and another backward at the paper's batch), followed by half a
//! dozen element-wise ops. Here each member's GEMMs read its column block in place through a
//! strided view, and the backward pass writes the gradients back into the same layout. The unit
//! test checks values and gradients against [`crate::EnsemblePrior`]'s candle-op path.

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};

use girl_nn::cpu::{data, sigmoid, slice};
use girl_nn::{gemm, Dst, MatRef as Mat, Mode, Threads};

/// The sizes of the heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct HeadDims {
    /// Positions.
    pub n: usize,
    /// Members.
    pub k: usize,
    /// Hidden width of a member's base head.
    pub hid: usize,
    /// Width of a member's gate.
    pub dg: usize,
    /// `stoch`.
    pub d: usize,
}

impl HeadDims {
    /// Offsets of the packed weights `[W2 K×hid×2d | b2 K×2d | W_g K×d_g×d]`, the last being
    /// the total length.
    pub fn offsets(&self) -> [usize; 4] {
        let HeadDims { k, hid, dg, d, .. } = *self;
        let w2 = k * hid * 2 * d;
        let b2 = w2 + k * 2 * d;
        [0, w2, b2, b2 + k * dg * d]
    }
}

/// `hidden` `[N, K·hid]` × `gate` `[N, K·d_g]` (after the sigmoid) × packed weights →
/// `[K, N, 2d]` (`[μ | σ]` per member).
pub(crate) struct PriorHeads {
    pub dims: HeadDims,
    pub min_std: f32,
}

/// A strided view of member `m`'s column block of a `[rows, K·width]` matrix.
fn block(data: &[f32], rows: usize, width: usize, members: usize, m: usize) -> Mat<'_> {
    let stride = members * width;
    let end = if rows == 0 {
        0
    } else {
        (rows - 1) * stride + (m + 1) * width
    };
    Mat {
        data: &data[m * width..end.max(m * width)],
        rows,
        cols: width,
        row_stride: stride,
        col_stride: 1,
    }
}

impl CustomOp3 for PriorHeads {
    fn name(&self) -> &'static str {
        "prior-heads"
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
        let HeadDims { n, k, hid, dg, d } = dm;
        let o = dm.offsets();
        let hidden = slice(s1, l1, "prior hidden", n * k * hid)?;
        let gate = slice(s2, l2, "prior gate", n * k * dg)?;
        let w = slice(s3, l3, "prior head weights", o[3])?;
        let mut out = vec![0.0f32; k * n * 2 * d];
        let mut residual = vec![0.0f32; n * d];
        for m in 0..k {
            let y = &mut out[m * n * 2 * d..(m + 1) * n * 2 * d];
            let b2 = &w[o[1] + m * 2 * d..o[1] + (m + 1) * 2 * d];
            for row in y.chunks_exact_mut(2 * d) {
                row.copy_from_slice(b2);
            }
            let w2 = Mat::dense(&w[m * hid * 2 * d..(m + 1) * hid * 2 * d], hid, 2 * d);
            gemm(
                &mut *y,
                block(hidden, n, hid, k, m),
                w2,
                Mode::Add,
                Threads::Pool,
            )?;
            let wg = Mat::dense(&w[o[2] + m * dg * d..o[2] + (m + 1) * dg * d], dg, d);
            gemm(
                &mut residual,
                block(gate, n, dg, k, m),
                wg,
                Mode::Set,
                Threads::Pool,
            )?;
            for (row, res) in y.chunks_exact_mut(2 * d).zip(residual.chunks_exact(d)) {
                let (mean, std) = row.split_at_mut(d);
                for j in 0..d {
                    mean[j] += res[j];
                    std[j] = 2.0 * sigmoid(0.5 * std[j]) + self.min_std;
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((k, n, 2 * d))))
    }

    fn bwd(
        &self,
        hidden: &Tensor,
        gate: &Tensor,
        weights: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dm = self.dims;
        let HeadDims { n, k, hid, dg, d } = dm;
        let o = dm.offsets();
        let (hid_d, gate_d, w_d, out_d, g_d) = (
            data(hidden)?,
            data(gate)?,
            data(weights)?,
            data(res)?,
            data(grad)?,
        );
        let (hid_v, gate_v, w, out, g) = (
            hid_d.as_slice(),
            gate_d.as_slice(),
            w_d.as_slice(),
            out_d.as_slice(),
            g_d.as_slice(),
        );
        if hid_v.len() != n * k * hid
            || gate_v.len() != n * k * dg
            || w.len() != o[3]
            || out.len() != k * n * 2 * d
            || g.len() != out.len()
        {
            candle_core::bail!("prior heads: backward got tensors of the wrong size")
        }
        // d raw: the mean half passes through; σ = 2 s(raw/2) + min ⇒ dσ/draw = s (1 − s)
        let mut draw = g.to_vec();
        for (dr, y) in draw.chunks_exact_mut(2 * d).zip(out.chunks_exact(2 * d)) {
            for j in 0..d {
                let s = 0.5 * (y[d + j] - self.min_std);
                dr[d + j] *= s * (1.0 - s);
            }
        }
        // weight gradients only for tracked weights (not in imagination on a detached model)
        let (want_h, want_g, want_w) = (hidden.track_op(), gate.track_op(), weights.track_op());
        let mut dhidden = vec![0.0f32; if want_h { n * k * hid } else { 0 }];
        let mut dgate = vec![0.0f32; if want_g { n * k * dg } else { 0 }];
        let mut dw = vec![0.0f32; if want_w { o[3] } else { 0 }];
        // the mean columns of draw, for the gate's GEMMs
        let mut dmean = vec![0.0f32; n * d];
        for m in 0..k {
            let dr = &draw[m * n * 2 * d..(m + 1) * n * 2 * d];
            let w2 = &w[m * hid * 2 * d..(m + 1) * hid * 2 * d];
            let wg = &w[o[2] + m * dg * d..o[2] + (m + 1) * dg * d];
            // d hidden_k = draw_k · W2_kᵀ, straight into member k's column block
            if want_h {
                gemm(
                    Dst::strided(&mut dhidden[m * hid..], k * hid),
                    Mat::dense(dr, n, 2 * d),
                    Mat::dense(w2, hid, 2 * d).t(),
                    Mode::Set,
                    Threads::Pool,
                )?;
            }
            // dW2_k = hidden_kᵀ · draw_k, db2_k = Σ draw_k
            if want_w {
                gemm(
                    &mut dw[m * hid * 2 * d..(m + 1) * hid * 2 * d],
                    block(hid_v, n, hid, k, m).t(),
                    Mat::dense(dr, n, 2 * d),
                    Mode::Set,
                    Threads::Pool,
                )?;
                girl_nn::cpu::col_sums(&mut dw[o[1] + m * 2 * d..o[1] + (m + 1) * 2 * d], dr);
            }
            // the gate: residual_k = gate_k · W_g,k feeds the mean
            for (dst, src) in dmean.chunks_exact_mut(d).zip(dr.chunks_exact(2 * d)) {
                dst.copy_from_slice(&src[..d]);
            }
            if want_g {
                gemm(
                    Dst::strided(&mut dgate[m * dg..], k * dg),
                    Mat::dense(&dmean, n, d),
                    Mat::dense(wg, dg, d).t(),
                    Mode::Set,
                    Threads::Pool,
                )?;
            }
            if want_w {
                gemm(
                    &mut dw[o[2] + m * dg * d..o[2] + (m + 1) * dg * d],
                    block(gate_v, n, dg, k, m).t(),
                    Mat::dense(&dmean, n, d),
                    Mode::Set,
                    Threads::Pool,
                )?;
            }
        }
        drop((hid_d, gate_d, w_d, out_d, g_d));
        let dev = hidden.device();
        Ok((
            want_h
                .then(|| Tensor::from_vec(dhidden, (n, k * hid), dev))
                .transpose()?,
            want_g
                .then(|| Tensor::from_vec(dgate, (n, k * dg), dev))
                .transpose()?,
            want_w
                .then(|| Tensor::from_vec(dw, o[3], dev))
                .transpose()?,
        ))
    }
}
