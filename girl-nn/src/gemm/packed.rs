//! Weights packed once into 64-column panels for many small-M products, and the
//! register-tiled AVX2 / AVX-512 kernel that multiplies them (the recurrence's products: the
//! same weights times a 50-row left operand at every step, which the `gemm` crate would repack
//! on every call).

use super::{columns_side_by_side, halves, MatRef};
use crate::simd::Kernel;

/// A right operand `W [k, n]` packed once for many products ([`super::Rhs::Packed`]). On CPUs with the packed kernel
/// (see `packed_kernel`): column panels of 64, each `[k][64]` contiguous (the last one
/// zero-padded). Elsewhere: a row-major copy for the `gemm` crate, which runs small-M products
/// with a transposed operand at half speed. The recurrence multiplies the same weights by a
/// 50-row left operand at every step, and the `gemm` crate repacks them on every call.
pub struct Packed {
    k: usize,
    pub(super) n: usize,
    /// `Some(AVX-512?)` when `data` holds panels, `None` when it is row-major.
    kernel: Option<bool>,
    data: Vec<f32>,
}

/// Panel width of [`Packed`]: four AVX-512 registers.
const PANEL: usize = 64;

impl Packed {
    /// Packs any (strided or transposed) view for this process's kernel variant.
    pub fn new(w: MatRef<'_>) -> Self {
        Self::for_kernel(w, crate::simd::kernel())
    }

    /// Packs for `variant` (the parity test runs every variant in one process); a variant the
    /// CPU lacks ([`Kernel::supported`]) packs for the `gemm` crate instead.
    pub(super) fn for_kernel(w: MatRef<'_>, variant: Kernel) -> Self {
        let (k, n) = (w.rows, w.cols);
        let at = |kk: usize, c: usize| w.data[kk * w.row_stride + c * w.col_stride];
        let kernel = if variant.supported() {
            packed_kernel(variant)
        } else {
            None
        };
        let data = if kernel.is_some() {
            let count = n.div_ceil(PANEL);
            let mut panels = vec![0.0f32; count * k * PANEL];
            for (p, panel) in panels.chunks_exact_mut(k * PANEL).enumerate() {
                let c0 = p * PANEL;
                let width = PANEL.min(n - c0);
                for (kk, row) in panel.chunks_exact_mut(PANEL).enumerate() {
                    for (c, v) in row[..width].iter_mut().enumerate() {
                        *v = at(kk, c0 + c);
                    }
                }
            }
            panels
        } else {
            (0..k * n).map(|i| at(i / n, i % n)).collect()
        };
        Self { k, n, kernel, data }
    }
}

/// One AVX-512 register's worth of a panel row, passed by value so that the accumulators of
/// a tile stay in registers.
#[derive(Clone, Copy)]
struct V([f32; 16]);

impl V {
    #[inline(always)]
    fn fma(self, x: f32, w: &[f32]) -> V {
        let mut out = self.0;
        for (o, &wv) in out.iter_mut().zip(w) {
            *o = x.mul_add(wv, *o);
        }
        V(out)
    }
}

/// Writes (or adds) a tile row of accumulators into `out` (at most 64 columns).
#[inline(always)]
fn store(out: &mut [f32], acc: [V; 4], accumulate: bool) {
    for (chunk, v) in out.chunks_mut(16).zip(acc) {
        if accumulate {
            chunk.iter_mut().zip(v.0).for_each(|(o, a)| *o += a);
        } else {
            chunk.copy_from_slice(&v.0[..chunk.len()]);
        }
    }
}

/// Four rows of `x` times one panel: 16 accumulator registers over the whole inner dimension.
#[inline(always)]
fn tile4(out: [&mut [f32]; 4], rows: [&[f32]; 4], panel: &[f32], accumulate: bool) {
    let z = V([0.0; 16]);
    let (mut a0, mut a1, mut a2, mut a3) = ([z; 4], [z; 4], [z; 4], [z; 4]);
    let [r0, r1, r2, r3] = rows;
    for ((((w, &x0), &x1), &x2), &x3) in panel.chunks_exact(PANEL).zip(r0).zip(r1).zip(r2).zip(r3) {
        let (w0, w1, w2, w3) = (&w[..16], &w[16..32], &w[32..48], &w[48..64]);
        a0 = [
            a0[0].fma(x0, w0),
            a0[1].fma(x0, w1),
            a0[2].fma(x0, w2),
            a0[3].fma(x0, w3),
        ];
        a1 = [
            a1[0].fma(x1, w0),
            a1[1].fma(x1, w1),
            a1[2].fma(x1, w2),
            a1[3].fma(x1, w3),
        ];
        a2 = [
            a2[0].fma(x2, w0),
            a2[1].fma(x2, w1),
            a2[2].fma(x2, w2),
            a2[3].fma(x2, w3),
        ];
        a3 = [
            a3[0].fma(x3, w0),
            a3[1].fma(x3, w1),
            a3[2].fma(x3, w2),
            a3[3].fma(x3, w3),
        ];
    }
    let [o0, o1, o2, o3] = out;
    store(o0, a0, accumulate);
    store(o1, a1, accumulate);
    store(o2, a2, accumulate);
    store(o3, a3, accumulate);
}

/// One row of `x` times one panel.
#[inline(always)]
fn tile1(out: &mut [f32], row: &[f32], panel: &[f32], accumulate: bool) {
    let z = V([0.0; 16]);
    let mut a = [z; 4];
    for (w, &x) in panel.chunks_exact(PANEL).zip(row) {
        a = [
            a[0].fma(x, &w[..16]),
            a[1].fma(x, &w[16..32]),
            a[2].fma(x, &w[32..48]),
            a[3].fma(x, &w[48..64]),
        ];
    }
    store(out, a, accumulate);
}

/// `dst [m, n] (+)= x [m, k] · W` over the panels `panels` of `w`, `dst` row stride `dst_rs`.
#[inline(always)]
fn packed_body(
    dst: &mut [f32],
    dst_rs: usize,
    x: &[f32],
    w: &Packed,
    panels: std::ops::Range<usize>,
    col_offset: usize,
    accumulate: bool,
) {
    let k = w.k;
    let m = x.len() / k.max(1);
    for p in panels {
        let panel = &w.data[p * k * PANEL..(p + 1) * k * PANEL];
        let c0 = p * PANEL - col_offset;
        let width = PANEL.min(w.n - p * PANEL);
        let span = c0..c0 + width;
        let mut r = 0;
        while r + 4 <= m {
            let rows = [0, 1, 2, 3].map(|i| &x[(r + i) * k..(r + i + 1) * k]);
            let block = &mut dst[r * dst_rs..];
            let (d0, rest) = block.split_at_mut(dst_rs);
            let (d1, rest) = rest.split_at_mut(dst_rs);
            let (d2, d3) = rest.split_at_mut(dst_rs);
            let out = [
                &mut d0[span.clone()],
                &mut d1[span.clone()],
                &mut d2[span.clone()],
                &mut d3[span.clone()],
            ];
            tile4(out, rows, panel, accumulate);
            r += 4;
        }
        while r < m {
            let out = &mut dst[r * dst_rs + c0..r * dst_rs + c0 + width];
            tile1(out, &x[r * k..(r + 1) * k], panel, accumulate);
            r += 1;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn packed_v4(
    dst: &mut [f32],
    dst_rs: usize,
    x: &[f32],
    w: &Packed,
    panels: std::ops::Range<usize>,
    col_offset: usize,
    accumulate: bool,
) {
    packed_body(dst, dst_rs, x, w, panels, col_offset, accumulate)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn packed_v3(
    dst: &mut [f32],
    dst_rs: usize,
    x: &[f32],
    w: &Packed,
    panels: std::ops::Range<usize>,
    col_offset: usize,
    accumulate: bool,
) {
    packed_body(dst, dst_rs, x, w, panels, col_offset, accumulate)
}

/// Which packed kernel a variant runs: `Some(true)` AVX-512, `Some(false)` AVX2 + FMA, `None`
/// neither (the products then go through the `gemm` crate: without FMA the kernel's `mul_add`
/// would be a library call per element). The variant is the process's
/// [`crate::simd::kernel`] (the widest the CPU has, or `GIRL_CPU_KERNEL`'s), which is
/// always one the CPU supports.
fn packed_kernel(kernel: Kernel) -> Option<bool> {
    match kernel {
        Kernel::Avx512 => Some(true),
        Kernel::Avx2 => Some(false),
        Kernel::Scalar => None,
    }
}

#[allow(clippy::too_many_arguments)]
fn run_packed(
    v4: bool,
    dst: &mut [f32],
    dst_rs: usize,
    x: &[f32],
    w: &Packed,
    panels: std::ops::Range<usize>,
    col_offset: usize,
    accumulate: bool,
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `Packed` holds panels only for a variant the CPU supports (`Packed::for_kernel`,
        // from `crate::simd::kernel` or a supported variant in the tests).
        #[allow(unsafe_code)]
        unsafe {
            if v4 {
                packed_v4(dst, dst_rs, x, w, panels, col_offset, accumulate)
            } else {
                packed_v3(dst, dst_rs, x, w, panels, col_offset, accumulate)
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = v4;
        packed_body(dst, dst_rs, x, w, panels, col_offset, accumulate)
    }
}

/// `dst [m, n] (+)= x [m, k] · W` for a packed `W`: on the packed kernel, with the panels split
/// in two halves computed side by side unless `serial`, or through [`halves`] on CPUs without
/// FMA.
pub(super) fn packed_product(
    dst: &mut [f32],
    dst_rs: usize,
    x: MatRef<'_>,
    w: &Packed,
    accumulate: bool,
    serial: bool,
) -> candle_core::Result<()> {
    let (m, k, n) = (x.rows, x.cols, w.n);
    let Some(v4) = w.kernel else {
        return halves(
            dst,
            dst_rs,
            x,
            MatRef::dense(&w.data, w.k, n),
            accumulate,
            1.0,
        );
    };
    let contiguous = x.col_stride == 1
        && x.row_stride == k
        && m.checked_mul(k).is_some_and(|mk| x.data.len() >= mk);
    if k != w.k || !super::dst_fits(m, n, dst_rs, dst.len()) || !contiguous {
        candle_core::bail!(
            "packed product [{m}, {k}] · [{}, {n}] into {} values with row stride {dst_rs} (x \
             must be row-major)",
            w.k,
            dst.len()
        )
    }
    let xs = &x.data[..m * k];
    let count = n.div_ceil(PANEL);
    if serial || dst_rs != n || count < 2 || crate::cpu::num_threads() < 2 {
        run_packed(v4, dst, dst_rs, xs, w, 0..count, 0, accumulate);
        return Ok(());
    }
    let half = count / 2;
    let split = half * PANEL;
    columns_side_by_side(
        dst,
        (m, n),
        split,
        accumulate,
        |l| {
            run_packed(v4, l, split, xs, w, 0..half, 0, accumulate);
            Ok(())
        },
        |r| {
            run_packed(v4, r, n - split, xs, w, half..count, split, accumulate);
            Ok(())
        },
    )
}
