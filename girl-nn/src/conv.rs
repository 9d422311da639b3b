//! Convolutions for the pixel encoder and decoder, in NHWC layout, as im2col/col2im + one GEMM.
//!
//! candle's CPU `conv_transpose2d` is a scalar loop and the kernel gradient of its `conv2d`
//! builds an im2col over the whole batch; at the paper's batch (2 500 frames of 64×64) both are
//! far slower than a GEMM. Here a convolution is `im2col(x) · W` and a transposed convolution
//! `col2im(x · Wᵀ)`, where [`Im2col`] and [`Col2im`] are two data-movement custom ops, each the
//! other's adjoint — so each is the other's backward pass and every FLOP runs in candle's GEMM.
//! Weights keep PyTorch's layouts (`[C_out, C_in, k, k]` and `[C_in, C_out, k, k]`).
//! On non-CPU devices the functions fall back to candle's own convolutions.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor, WithDType};

use crate::dense::DenseAct;
use rayon::prelude::*;

/// `cols[n, oy, ox, (ky, kx, c)] = x[n, oy·s + ky − p, ox·s + kx − p, c]` (zero outside).
#[derive(Clone, Copy, Debug)]
pub struct Im2col {
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
}

/// The adjoint of [`Im2col`]: scatter-adds columns `[N, Ho, Wo, k·k·C]` back into an image
/// `[N, h, w, C]`.
#[derive(Clone, Copy, Debug)]
pub struct Col2im {
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
    /// Image height.
    pub h: usize,
    /// Image width.
    pub w: usize,
}

fn out_size(size: usize, k: usize, stride: usize, pad: usize) -> candle_core::Result<usize> {
    if size + 2 * pad < k {
        candle_core::bail!("im2col: size {size} with padding {pad} is smaller than the kernel {k}")
    }
    Ok((size + 2 * pad - k) / stride + 1)
}

fn contiguous<'a, T: WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
    op: &str,
) -> candle_core::Result<&'a [T]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s.as_slice::<T>()?[a..b]),
        None => candle_core::bail!("{op}: input must be contiguous"),
    }
}

impl Im2col {
    fn run<T: WithDType>(&self, x: &[T], dims: &[usize]) -> candle_core::Result<(Vec<T>, Shape)> {
        let &[n, h, w, c] = dims else {
            candle_core::bail!("im2col: expected [N, H, W, C], got {dims:?}")
        };
        let (k, s, p) = (self.k, self.stride, self.pad);
        let (ho, wo) = (out_size(h, k, s, p)?, out_size(w, k, s, p)?);
        let row = k * k * c;
        let per_img = ho * wo * row;
        let mut out = vec![T::zero(); n * per_img];
        if per_img > 0 {
            out.par_chunks_mut(per_img)
                .enumerate()
                .for_each(|(img, dst)| {
                    let src = &x[img * h * w * c..(img + 1) * h * w * c];
                    for oy in 0..ho {
                        for ox in 0..wo {
                            let base = (oy * wo + ox) * row;
                            for ky in 0..k {
                                let iy = (oy * s + ky) as isize - p as isize;
                                if iy < 0 || iy >= h as isize {
                                    continue;
                                }
                                for kx in 0..k {
                                    let ix = (ox * s + kx) as isize - p as isize;
                                    if ix < 0 || ix >= w as isize {
                                        continue;
                                    }
                                    let from = (iy as usize * w + ix as usize) * c;
                                    let to = base + (ky * k + kx) * c;
                                    dst[to..to + c].copy_from_slice(&src[from..from + c]);
                                }
                            }
                        }
                    }
                });
        }
        Ok((out, Shape::from((n, ho, wo, row))))
    }
}

impl Col2im {
    fn run<T: WithDType>(
        &self,
        cols: &[T],
        dims: &[usize],
    ) -> candle_core::Result<(Vec<T>, Shape)> {
        let &[n, ho, wo, row] = dims else {
            candle_core::bail!("col2im: expected [N, Ho, Wo, k·k·C], got {dims:?}")
        };
        let (k, s, p, h, w) = (self.k, self.stride, self.pad, self.h, self.w);
        if row % (k * k) != 0 || out_size(h, k, s, p)? != ho || out_size(w, k, s, p)? != wo {
            candle_core::bail!(
                "col2im: columns {dims:?} do not fit an image of {h}×{w} with k={k}, s={s}, p={p}"
            )
        }
        let c = row / (k * k);
        let per_img = h * w * c;
        let mut out = vec![T::zero(); n * per_img];
        if per_img > 0 {
            out.par_chunks_mut(per_img)
                .enumerate()
                .for_each(|(img, dst)| {
                    let src = &cols[img * ho * wo * row..(img + 1) * ho * wo * row];
                    for oy in 0..ho {
                        for ox in 0..wo {
                            let base = (oy * wo + ox) * row;
                            for ky in 0..k {
                                let iy = (oy * s + ky) as isize - p as isize;
                                if iy < 0 || iy >= h as isize {
                                    continue;
                                }
                                for kx in 0..k {
                                    let ix = (ox * s + kx) as isize - p as isize;
                                    if ix < 0 || ix >= w as isize {
                                        continue;
                                    }
                                    let to = (iy as usize * w + ix as usize) * c;
                                    let from = base + (ky * k + kx) * c;
                                    for (d, v) in
                                        dst[to..to + c].iter_mut().zip(&src[from..from + c])
                                    {
                                        *d += *v;
                                    }
                                }
                            }
                        }
                    }
                });
        }
        Ok((out, Shape::from((n, h, w, c))))
    }
}

macro_rules! dispatch {
    ($self:ident, $s:ident, $l:ident, $op:literal) => {
        match $s {
            CpuStorage::F32(_) => {
                let (v, sh) = $self.run(contiguous::<f32>($s, $l, $op)?, $l.dims())?;
                Ok((CpuStorage::F32(v), sh))
            }
            CpuStorage::F64(_) => {
                let (v, sh) = $self.run(contiguous::<f64>($s, $l, $op)?, $l.dims())?;
                Ok((CpuStorage::F64(v), sh))
            }
            _ => candle_core::bail!("{}: only f32 and f64 are supported", $op),
        }
    };
}

impl CustomOp1 for Im2col {
    fn name(&self) -> &'static str {
        "girl-im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        dispatch!(self, s, l, "im2col")
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let (_, h, w, _) = arg.dims4()?;
        let op = Col2im {
            k: self.k,
            stride: self.stride,
            pad: self.pad,
            h,
            w,
        };
        Ok(Some(grad.contiguous()?.apply_op1(op)?))
    }
}

impl CustomOp1 for Col2im {
    fn name(&self) -> &'static str {
        "girl-col2im"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        dispatch!(self, s, l, "col2im")
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let op = Im2col {
            k: self.k,
            stride: self.stride,
            pad: self.pad,
        };
        Ok(Some(grad.contiguous()?.apply_op1(op)?))
    }
}

/// How many im2col elements one chunk of a convolution holds at most (128 MiB of f32).
const CHUNK_ELEMS: usize = 4 << 20;

fn chunk_ranges(chunk: usize, n: usize, per_image: usize) -> Vec<(usize, usize)> {
    let step = (chunk / per_image.max(1)).clamp(1, n.max(1));
    (0..n).step_by(step).map(|s| (s, step.min(n - s))).collect()
}

fn to_tensor(s: &CpuStorage, l: &Layout) -> candle_core::Result<Tensor> {
    let dev = candle_core::Device::Cpu;
    match s {
        CpuStorage::F32(_) => Tensor::from_slice(contiguous::<f32>(s, l, "conv")?, l.shape(), &dev),
        CpuStorage::F64(_) => Tensor::from_slice(contiguous::<f64>(s, l, "conv")?, l.shape(), &dev),
        _ => candle_core::bail!("conv: only f32 and f64 are supported"),
    }
}

fn to_storage(t: &Tensor) -> candle_core::Result<(CpuStorage, Shape)> {
    let shape = t.shape().clone();
    let flat = t.flatten_all()?;
    Ok(match t.dtype() {
        candle_core::DType::F32 => (CpuStorage::F32(flat.to_vec1::<f32>()?), shape),
        candle_core::DType::F64 => (CpuStorage::F64(flat.to_vec1::<f64>()?), shape),
        d => candle_core::bail!("conv: unsupported dtype {d:?}"),
    })
}

/// `aᵀ·b` for `a` `[K, M]`, `b` `[K, N]` — a kernel gradient, where K (pixels × images) is
/// huge and M, N (channels × taps) small. The GEMM kernels parallelise over M and N only, so
/// such a product runs on one core; here the rows are split in two halves computed side by
/// side and summed.
fn weight_grad(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    let k = a.dim(0)?;
    let (m, n) = (a.dim(1)?, b.dim(1)?);
    if crate::cpu::num_threads() < 2 || k < 4096 || m * n > 256 * 256 {
        return a.t()?.matmul(b);
    }
    let h = k / 2;
    let half = |s: usize, len: usize| a.narrow(0, s, len)?.t()?.matmul(&b.narrow(0, s, len)?);
    let (x, y) = rayon::join(|| half(0, h), || half(h, k - h));
    x? + y?
}

/// `[C_out, C_in, k, k]` → `[(ky, kx, c_in), C_out]`.
fn conv_matrix(w: &Tensor) -> candle_core::Result<Tensor> {
    let (co, ci, k, _) = w.dims4()?;
    w.permute((2, 3, 1, 0))?.reshape((k * k * ci, co))
}

/// `[C_in, C_out, k, k]` → `[C_in, (ky, kx, c_out)]`.
fn transposed_matrix(w: &Tensor) -> candle_core::Result<Tensor> {
    let (ci, co, k, _) = w.dims4()?;
    w.permute((0, 2, 3, 1))?.reshape((ci, k * k * co))
}

/// A convolution as one custom op of `(x, w)`: im2col + GEMM in chunks of images, so the im2col
/// matrix of the whole batch never exists and nothing but `x`, `w` and `y` is kept for the
/// backward pass, which recomputes the columns chunk by chunk.
#[derive(Clone, Copy, Debug)]
struct ConvOp {
    stride: usize,
    pad: usize,
    chunk: usize,
}

/// The transposed convolution as one custom op of `(x, w)`: GEMM + col2im in chunks.
#[derive(Clone, Copy, Debug)]
struct ConvTransposeOp {
    stride: usize,
    pad: usize,
    chunk: usize,
}

impl ConvOp {
    fn fwd(&self, x: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
        let (co, ci, k, _) = w.dims4()?;
        let (n, h, wd, _) = x.dims4()?;
        let (ho, wo) = (
            out_size(h, k, self.stride, self.pad)?,
            out_size(wd, k, self.stride, self.pad)?,
        );
        let wm = conv_matrix(w)?;
        let im2col = Im2col {
            k,
            stride: self.stride,
            pad: self.pad,
        };
        let parts = chunk_ranges(self.chunk, n, ho * wo * k * k * ci)
            .into_iter()
            .map(|(s, len)| {
                let cols = x.narrow(0, s, len)?.apply_op1_no_bwd(&im2col)?;
                cols.reshape((len * ho * wo, k * k * ci))?
                    .matmul(&wm)?
                    .reshape((len, ho, wo, co))
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Tensor::cat(&parts, 0)
    }
}

impl candle_core::CustomOp2 for ConvOp {
    fn name(&self) -> &'static str {
        "girl-conv2d-nhwc"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        to_storage(&self.fwd(&to_tensor(s1, l1)?, &to_tensor(s2, l2)?)?)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _y: &Tensor,
        gy: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        // the input gradient only when something upstream needs it (not for the pixels)
        let want_x = x.track_op();
        let (x, w, gy) = (x.detach(), w.detach(), gy.detach().contiguous()?);
        let (co, ci, k, _) = w.dims4()?;
        let (n, h, wd, _) = x.dims4()?;
        let (_, ho, wo, _) = gy.dims4()?;
        let row = k * k * ci;
        let wm = conv_matrix(&w)?;
        let wmt = wm.t()?;
        let im2col = Im2col {
            k,
            stride: self.stride,
            pad: self.pad,
        };
        let col2im = Col2im {
            k,
            stride: self.stride,
            pad: self.pad,
            h,
            w: wd,
        };
        let mut gw = Tensor::zeros((row, co), w.dtype(), w.device())?;
        let mut gx = Vec::new();
        for (s, len) in chunk_ranges(self.chunk, n, ho * wo * row) {
            let cols = x
                .narrow(0, s, len)?
                .apply_op1_no_bwd(&im2col)?
                .reshape((len * ho * wo, row))?;
            let g = gy.narrow(0, s, len)?.reshape((len * ho * wo, co))?;
            gw = (gw + weight_grad(&cols, &g)?)?;
            if want_x {
                gx.push(
                    g.matmul(&wmt)?
                        .reshape((len, ho, wo, row))?
                        .apply_op1_no_bwd(&col2im)?,
                );
            }
        }
        let gw = gw
            .reshape((k, k, ci, co))?
            .permute((3, 2, 0, 1))?
            .contiguous()?;
        let gx = if want_x {
            Some(Tensor::cat(&gx, 0)?)
        } else {
            None
        };
        Ok((gx, Some(gw)))
    }
}

impl ConvTransposeOp {
    fn fwd(&self, x: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
        let (ci, co, k, _) = w.dims4()?;
        let (n, h, wd, _) = x.dims4()?;
        let (oh, ow) = (
            (h - 1) * self.stride + k - 2 * self.pad,
            (wd - 1) * self.stride + k - 2 * self.pad,
        );
        let wt = transposed_matrix(w)?;
        let col2im = Col2im {
            k,
            stride: self.stride,
            pad: self.pad,
            h: oh,
            w: ow,
        };
        let parts = chunk_ranges(self.chunk, n, h * wd * k * k * co)
            .into_iter()
            .map(|(s, len)| {
                let cols = x
                    .narrow(0, s, len)?
                    .reshape((len * h * wd, ci))?
                    .matmul(&wt)?;
                cols.reshape((len, h, wd, k * k * co))?
                    .apply_op1_no_bwd(&col2im)
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Tensor::cat(&parts, 0)
    }
}

impl candle_core::CustomOp2 for ConvTransposeOp {
    fn name(&self) -> &'static str {
        "girl-conv-transpose2d-nhwc"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        to_storage(&self.fwd(&to_tensor(s1, l1)?, &to_tensor(s2, l2)?)?)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _y: &Tensor,
        gy: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let want_x = x.track_op();
        let (x, w, gy) = (x.detach(), w.detach(), gy.detach().contiguous()?);
        let (ci, co, k, _) = w.dims4()?;
        let (n, h, wd, _) = x.dims4()?;
        let row = k * k * co;
        let wt = transposed_matrix(&w)?;
        let wtt = wt.t()?;
        let im2col = Im2col {
            k,
            stride: self.stride,
            pad: self.pad,
        };
        let mut gw = Tensor::zeros((ci, row), w.dtype(), w.device())?;
        let mut gx = Vec::new();
        for (s, len) in chunk_ranges(self.chunk, n, h * wd * row) {
            let gcols = gy
                .narrow(0, s, len)?
                .apply_op1_no_bwd(&im2col)?
                .reshape((len * h * wd, row))?;
            let xc = x.narrow(0, s, len)?.reshape((len * h * wd, ci))?;
            gw = (gw + weight_grad(&xc, &gcols)?)?;
            if want_x {
                gx.push(gcols.matmul(&wtt)?.reshape((len, h, wd, ci))?);
            }
        }
        let gw = gw
            .reshape((ci, k, k, co))?
            .permute((0, 3, 1, 2))?
            .contiguous()?;
        let gx = if want_x {
            Some(Tensor::cat(&gx, 0)?)
        } else {
            None
        };
        Ok((gx, Some(gw)))
    }
}

/// A 2-D convolution of NHWC `x` `[N, H, W, C_in]` with a PyTorch-layout kernel
/// `w` `[C_out, C_in, k, k]` and bias `[C_out]`: `[N, Ho, Wo, C_out]`.
pub fn conv2d_nhwc(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    pad: usize,
) -> candle_core::Result<Tensor> {
    conv2d_nhwc_act(x, w, b, stride, pad, DenseAct::Identity)
}

/// [`conv2d_nhwc`] followed by `act`, with bias and activation fused on CPU.
pub fn conv2d_nhwc_act(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    pad: usize,
    act: DenseAct,
) -> candle_core::Result<Tensor> {
    let (co, ci, k, k2) = w.dims4()?;
    if k != k2 {
        candle_core::bail!("conv2d_nhwc: square kernels only, got {k}×{k2}")
    }
    if x.dim(3)? != ci {
        candle_core::bail!(
            "conv2d_nhwc: input has {} channels, the kernel {ci}",
            x.dim(3)?
        )
    }
    if !crate::runtime::fused_on(x.device()) {
        let y = x.permute((0, 3, 1, 2))?.conv2d(w, pad, stride, 1, 1)?;
        let y = y
            .broadcast_add(&b.reshape((1, co, 1, 1))?)?
            .permute((0, 2, 3, 1))?
            .contiguous()?;
        return crate::dense::dense_act(&y, act);
    }
    x.contiguous()?
        .apply_op2(
            &w.contiguous()?,
            ConvOp {
                stride,
                pad,
                chunk: CHUNK_ELEMS,
            },
        )
        .and_then(|y| crate::dense::bias_act(&y, b, act))
}

/// A 2-D transposed convolution (PyTorch's `ConvTranspose2d`, no output padding) of NHWC `x`
/// `[N, H, W, C_in]` with kernel `w` `[C_in, C_out, k, k]` and bias `[C_out]`:
/// `[N, (H−1)·s − 2p + k, (W−1)·s − 2p + k, C_out]`.
pub fn conv_transpose2d_nhwc(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    pad: usize,
) -> candle_core::Result<Tensor> {
    conv_transpose2d_nhwc_act(x, w, b, stride, pad, DenseAct::Identity)
}

/// [`conv_transpose2d_nhwc`] followed by `act`, with bias and activation fused on CPU.
pub fn conv_transpose2d_nhwc_act(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    pad: usize,
    act: DenseAct,
) -> candle_core::Result<Tensor> {
    let (ci, co, k, k2) = w.dims4()?;
    if k != k2 {
        candle_core::bail!("conv_transpose2d_nhwc: square kernels only, got {k}×{k2}")
    }
    let (_, h, wd, c) = x.dims4()?;
    if c != ci {
        candle_core::bail!("conv_transpose2d_nhwc: input has {c} channels, the kernel {ci}")
    }
    if h == 0 || wd == 0 || (h - 1) * stride + k < 2 * pad || (wd - 1) * stride + k < 2 * pad {
        candle_core::bail!("conv_transpose2d_nhwc: padding {pad} too large for {h}×{wd}")
    }
    if !crate::runtime::fused_on(x.device()) {
        let y = x
            .permute((0, 3, 1, 2))?
            .conv_transpose2d(w, pad, 0, stride, 1)?;
        let y = y
            .broadcast_add(&b.reshape((1, co, 1, 1))?)?
            .permute((0, 2, 3, 1))?
            .contiguous()?;
        return crate::dense::dense_act(&y, act);
    }
    x.contiguous()?
        .apply_op2(
            &w.contiguous()?,
            ConvTransposeOp {
                stride,
                pad,
                chunk: CHUNK_ELEMS,
            },
        )
        .and_then(|y| crate::dense::bias_act(&y, b, act))
}

#[cfg(test)]
mod tests;
