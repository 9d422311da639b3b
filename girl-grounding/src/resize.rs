//! Separable image resampling, as resampling matrices applied with two matmuls.
//!
//! Two kernels, each matching a reference exactly (up to f32 rounding):
//! * [`Resample::TorchBicubic`] — PyTorch's `interpolate(mode="bicubic", align_corners=False)`
//!   without antialiasing (cubic convolution with A = −0.75, source index `s·(i+½)−½`,
//!   out-of-range taps clamped to the border). Hugging Face's `Dinov2Embeddings` resizes its
//!   position embeddings this way.
//! * [`Resample::AntialiasBicubic`] — PIL's `BICUBIC` resize (and PyTorch's `antialias=True`):
//!   a = −0.5, the kernel widened by the scale when shrinking, weights normalised. Used to
//!   bring frames to a multiple of the patch size.

use candle_core::{Device, Tensor};

use crate::Result;

/// A resampling kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Resample {
    /// PyTorch bicubic, `align_corners=False`, no antialiasing.
    TorchBicubic,
    /// PIL bicubic with antialiasing (support widened when downscaling).
    AntialiasBicubic,
}

fn cubic(x: f64, a: f64) -> f64 {
    let x = x.abs();
    if x <= 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

/// The `[out, inp]` matrix `M` with `y = M x` resampling a signal of length `inp` to `out`.
pub fn resample_matrix(inp: usize, out: usize, kind: Resample) -> Vec<f64> {
    let mut m = vec![0.0f64; out * inp];
    let scale = inp as f64 / out as f64;
    match kind {
        Resample::TorchBicubic => {
            const A: f64 = -0.75;
            for i in 0..out {
                let real = scale * (i as f64 + 0.5) - 0.5;
                let base = real.floor();
                let t = real - base;
                let w = [
                    cubic(t + 1.0, A),
                    cubic(t, A),
                    cubic(1.0 - t, A),
                    cubic(2.0 - t, A),
                ];
                for (k, wk) in w.iter().enumerate() {
                    let idx = (base as i64 - 1 + k as i64).clamp(0, inp as i64 - 1) as usize;
                    m[i * inp + idx] += wk;
                }
            }
        }
        Resample::AntialiasBicubic => {
            const A: f64 = -0.5;
            let support = 2.0 * scale.max(1.0);
            let inv = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
            for i in 0..out {
                let center = scale * (i as f64 + 0.5);
                let lo = ((center - support + 0.5).floor() as i64).max(0) as usize;
                let hi = ((center + support + 0.5).floor() as i64).min(inp as i64) as usize;
                let ws: Vec<f64> = (lo..hi)
                    .map(|j| cubic((j as f64 - center + 0.5) * inv, A))
                    .collect();
                let total: f64 = ws.iter().sum();
                for (j, w) in (lo..hi).zip(ws) {
                    m[i * inp + j] = if total != 0.0 { w / total } else { 0.0 };
                }
            }
        }
    }
    m
}

/// Resamples the last two dimensions of `x` (`[..., H, W]`, any leading dims) to `(h, w)`.
/// Returns `x` unchanged when the size already matches.
pub fn resize(x: &Tensor, h: usize, w: usize, kind: Resample) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    if dims.len() < 2 {
        return Err(girl_traits::Error::shape("resize input", "[..., H, W]", &dims).into());
    }
    let (ih, iw) = (dims[dims.len() - 2], dims[dims.len() - 1]);
    if (ih, iw) == (h, w) {
        return Ok(x.clone());
    }
    if h == 0 || w == 0 || ih == 0 || iw == 0 {
        return Err(girl_traits::Error::invalid("resize", format!("{ih}×{iw} → {h}×{w}")).into());
    }
    let dev: &Device = x.device();
    let dtype = x.dtype();
    let mh = Tensor::from_vec(resample_matrix(ih, h, kind), (h, ih), dev)?.to_dtype(dtype)?;
    let mw = Tensor::from_vec(resample_matrix(iw, w, kind), (w, iw), dev)?.to_dtype(dtype)?;
    let lead: usize = dims[..dims.len() - 2].iter().product();
    // Width: [L·H, W] · Mwᵀ → [L·H, w]; height: Mh · [H, w] per plane.
    let xw = x.reshape((lead * ih, iw))?.matmul(&mw.t()?)?;
    let xw = xw.reshape((lead, ih, w))?;
    let out = mh
        .unsqueeze(0)?
        .broadcast_as((lead, h, ih))?
        .contiguous()?
        .matmul(&xw)?;
    let mut out_dims = dims[..dims.len() - 2].to_vec();
    out_dims.extend([h, w]);
    Ok(out.reshape(out_dims)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;

    #[test]
    fn rows_sum_to_one_and_identity_at_same_size() {
        for kind in [Resample::TorchBicubic, Resample::AntialiasBicubic] {
            for (i, o) in [(37, 4), (4, 37), (16, 16), (5, 3)] {
                let m = resample_matrix(i, o, kind);
                for r in 0..o {
                    let s: f64 = m[r * i..(r + 1) * i].iter().sum();
                    assert!(
                        (s - 1.0).abs() < 1e-9,
                        "{kind:?} {i}->{o} row {r} sums to {s}"
                    );
                }
            }
            let m = resample_matrix(6, 6, kind);
            for r in 0..6 {
                for c in 0..6 {
                    let want = if r == c { 1.0 } else { 0.0 };
                    assert!((m[r * 6 + c] - want).abs() < 1e-12);
                }
            }
        }
    }

    fn apply(m: &[f64], inp: usize, x: &[f64]) -> Vec<f64> {
        m.chunks(inp)
            .map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum())
            .collect()
    }

    #[test]
    fn torch_bicubic_matches_pytorch() {
        // F.interpolate(torch.arange(4.).view(1,1,1,4), size=(1,8), mode="bicubic", align_corners=False)
        let x: Vec<f64> = (0..4).map(f64::from).collect();
        let y = apply(&resample_matrix(4, 8, Resample::TorchBicubic), 4, &x);
        let want = [
            -0.10546875,
            0.19140625,
            0.66796875,
            1.296875,
            1.703125,
            2.33203125,
            2.80859375,
            3.10546875,
        ];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{y:?}");
        }
    }

    #[test]
    fn antialias_bicubic_matches_pytorch() {
        // F.interpolate(torch.arange(9.).view(1,1,1,9), size=(1,4), mode="bicubic", antialias=True)
        let x: Vec<f64> = (0..9).map(f64::from).collect();
        let y = apply(&resample_matrix(9, 4, Resample::AntialiasBicubic), 9, &x);
        let want = [
            0.678810925744193,
            2.8280931915856145,
            5.171906808414386,
            7.321189074255807,
        ];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-9, "{y:?}");
        }
    }

    #[test]
    fn resize_shapes() {
        let x = Tensor::ones((2, 3, 10, 7), DType::F32, &Device::Cpu).unwrap();
        let y = resize(&x, 14, 28, Resample::AntialiasBicubic).unwrap();
        assert_eq!(y.dims(), [2, 3, 14, 28]);
        let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(v.iter().all(|a| (a - 1.0).abs() < 1e-5));
    }
}
