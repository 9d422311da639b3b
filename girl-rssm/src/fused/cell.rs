//! One GRU step's gates as a fused CPU op: from the pre-activations `g = [g_r | g_c | g_u]`
//! `[N, 3n]` (the GRU layer's output on `[z, a, h]`) and the previous state `h` `[N, n]`,
//!
//! ```text
//! r = σ(g_r),  ĥ = tanh(r ⊙ g_c),  u = σ(g_u − 1),  h' = h + u ⊙ (ĥ − h)
//! ```
//!
//! — [`crate::Rssm`]'s `gru_step` after its dense layer, which is some ten candle ops (three
//! `narrow` copies among them) each way. Imagination runs it H times per update. The row
//! kernels are the posterior roll's ([`super::recur`]); the backward pass recomputes the gates
//! from its inputs rather than keeping them. The test compares values and both gradients with
//! the candle ops.

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use rayon::prelude::*;

use girl_nn::cpu::{data, rows_per_task, slice};

use super::recur::{gru_cell, gru_cell_bwd};

/// Values per rayon task.
const TASK: usize = 8 * 1024;

/// The fused gates of one GRU step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GruCell;

impl GruCell {
    fn dims(lg: &Layout, lh: &Layout) -> candle_core::Result<(usize, usize)> {
        let (&[rows, three], &[rows2, n]) = (lg.dims(), lh.dims()) else {
            candle_core::bail!("gru cell: expected g [N, 3n] and h [N, n]")
        };
        if rows != rows2 || three != 3 * n {
            candle_core::bail!(
                "gru cell: g {:?} and h {:?} do not fit",
                lg.dims(),
                lh.dims()
            )
        }
        Ok((rows, n))
    }
}

impl CustomOp2 for GruCell {
    fn name(&self) -> &'static str {
        "gru-cell"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (rows, n) = Self::dims(l1, l2)?;
        let g = slice(s1, l1, "gru gates", rows * 3 * n)?;
        let h = slice(s2, l2, "gru state", rows * n)?;
        let mut out = vec![0.0f32; rows * n];
        let per = rows_per_task(n, TASK);
        out.par_chunks_mut(per * n)
            .zip(g.par_chunks(per * 3 * n).zip(h.par_chunks(per * n)))
            .for_each(|(oc, (gc, hc))| {
                let mut scratch = vec![0.0f32; 4 * n];
                let (r, rest) = scratch.split_at_mut(n);
                let (c, rest) = rest.split_at_mut(n);
                let (cand, u) = rest.split_at_mut(n);
                for ((o, g), h) in oc
                    .chunks_exact_mut(n)
                    .zip(gc.chunks_exact(3 * n))
                    .zip(hc.chunks_exact(n))
                {
                    gru_cell(g, h, r, c, cand, u, o);
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((rows, n))))
    }

    fn bwd(
        &self,
        g: &Tensor,
        h: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (rows, n) = h.dims2()?;
        let (g_d, h_d, d_d) = (data(g)?, data(h)?, data(grad)?);
        let (gs, hs, dh) = (g_d.as_slice(), h_d.as_slice(), d_d.as_slice());
        if gs.len() != rows * 3 * n || hs.len() != rows * n || dh.len() != rows * n {
            candle_core::bail!("gru cell: backward got tensors of the wrong size")
        }
        let mut dg = vec![0.0f32; rows * 3 * n];
        let mut dhm = vec![0.0f32; rows * n];
        let per = rows_per_task(n, TASK);
        dg.par_chunks_mut(per * 3 * n)
            .zip(dhm.par_chunks_mut(per * n))
            .zip(gs.par_chunks(per * 3 * n).zip(hs.par_chunks(per * n)))
            .zip(dh.par_chunks(per * n))
            .for_each(|(((dgc, dhc), (gc, hc)), dyc)| {
                let mut scratch = vec![0.0f32; 5 * n];
                let (r, rest) = scratch.split_at_mut(n);
                let (c, rest) = rest.split_at_mut(n);
                let (cand, rest) = rest.split_at_mut(n);
                let (u, out) = rest.split_at_mut(n);
                for ((((dgr, dhr), g), hr), dy) in dgc
                    .chunks_exact_mut(3 * n)
                    .zip(dhc.chunks_exact_mut(n))
                    .zip(gc.chunks_exact(3 * n))
                    .zip(hc.chunks_exact(n))
                    .zip(dyc.chunks_exact(n))
                {
                    gru_cell(g, hr, r, c, cand, u, out);
                    let (dg_r, rest) = dgr.split_at_mut(n);
                    let (dg_c, dg_u) = rest.split_at_mut(n);
                    gru_cell_bwd([r, c, cand, u, hr, dy], dg_r, dg_c, dg_u, dhr);
                }
            });
        drop((g_d, h_d, d_d));
        let dev = h.device();
        Ok((
            g.track_op()
                .then(|| Tensor::from_vec(dg, (rows, 3 * n), dev))
                .transpose()?,
            h.track_op()
                .then(|| Tensor::from_vec(dhm, (rows, n), dev))
                .transpose()?,
        ))
    }
}

/// `h' = h + u ⊙ (ĥ − h)` from the gate pre-activations `g` `[N, 3n]` and `h` `[N, n]`.
pub(crate) fn gru_cell_op(g: &Tensor, h: &Tensor) -> candle_core::Result<Tensor> {
    g.contiguous()?.apply_op2(&h.contiguous()?, GruCell)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use girl_nn::cpu::max_rel_diff;
    use girl_traits::Noise;

    /// The candle-op gates of `Rssm::gru_step`.
    fn gates_ops(g: &Tensor, h: &Tensor) -> Tensor {
        let n = h.dim(1).unwrap();
        let sig = |x: &Tensor| candle_nn::ops::sigmoid(x).unwrap();
        let r = sig(&g.narrow(1, 0, n).unwrap());
        let cand = (r * g.narrow(1, n, n).unwrap()).unwrap().tanh().unwrap();
        let u = sig(&g.narrow(1, 2 * n, n).unwrap().affine(1.0, -1.0).unwrap());
        (h + (u * (cand - h).unwrap()).unwrap()).unwrap()
    }

    #[test]
    fn fused_gru_cell_matches_candle_ops() {
        let dev = Device::Cpu;
        let mut noise = Noise::new(6);
        let (rows, n) = (301, 40);
        let g = Var::from_tensor(
            &(noise.randn((rows, 3 * n), DType::F32, &dev).unwrap() * 2.0).unwrap(),
        )
        .unwrap();
        let h = Var::from_tensor(&noise.randn((rows, n), DType::F32, &dev).unwrap()).unwrap();
        let r = noise.randn((rows, n), DType::F32, &dev).unwrap();
        let yf = gru_cell_op(g.as_tensor(), h.as_tensor()).unwrap();
        let yo = gates_ops(g.as_tensor(), h.as_tensor());
        let ev = max_rel_diff(&yf, &yo);
        let gf = (&yf * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let go = (&yo * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let eg = [&g, &h]
            .iter()
            .map(|v| {
                max_rel_diff(
                    gf.get(v.as_tensor()).unwrap(),
                    go.get(v.as_tensor()).unwrap(),
                )
            })
            .fold(0.0f32, f32::max);
        eprintln!("gru cell: values {ev:.1e}, gradients {eg:.1e}");
        assert!(ev < 1e-5 && eg < 1e-4, "values {ev}, gradients {eg}");
    }
}
