//! CPU building blocks of the fused ops ([`crate::recur`], [`crate::dense`], [`crate::heads`],
//! [`crate::kl`]): GEMM entry points over `girl_traits::simd::gemm`, branch-free activations
//! that vectorise, and slice helpers.

use candle_core::{CpuStorage, Layout, Tensor};
pub(crate) use girl_traits::simd::exp;
use girl_traits::simd::Kernel;
pub(crate) use girl_traits::simd_fn;

/// The matrix views the kernels' GEMMs read (`girl_traits::simd::MatRef`).
pub(crate) use girl_traits::simd::MatRef as Mat;

/// `dst [m, n] (+)= lhs [m, k] · rhs [k, n]`, `dst` row-major with row stride `n`; large
/// products run on candle's thread count.
pub(crate) fn gemm(
    dst: &mut [f32],
    lhs: Mat<'_>,
    rhs: Mat<'_>,
    accumulate: bool,
) -> candle_core::Result<()> {
    gemm_on(dst, lhs, rhs, accumulate, true)
}

/// [`gemm`] on the calling thread alone when `parallel` is false (for two independent
/// products run side by side).
pub(crate) fn gemm_on(
    dst: &mut [f32],
    lhs: Mat<'_>,
    rhs: Mat<'_>,
    accumulate: bool,
    parallel: bool,
) -> candle_core::Result<()> {
    gemm_into(dst, rhs.cols, lhs, rhs, accumulate, parallel)
}

/// [`gemm_on`] into a destination with row stride `dst_rs ≥ n` (a column block of a wider
/// matrix).
pub(crate) fn gemm_into(
    dst: &mut [f32],
    dst_rs: usize,
    lhs: Mat<'_>,
    rhs: Mat<'_>,
    accumulate: bool,
    parallel: bool,
) -> candle_core::Result<()> {
    girl_traits::simd::gemm(dst, dst_rs, lhs, rhs, accumulate, 1.0, parallel)
        .map_err(|e| candle_core::Error::Msg(format!("fused op: {e}")))
}

#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh x = 2 σ(2x) − 1` (absolute error about 10⁻⁷).
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    2.0 * sigmoid(2.0 * x) - 1.0
}

/// ELU with α = 1, branch-free (`max(x, 0) + e^{min(x, 0)} − 1`): a branch on the sign
/// mispredicts on half the elements of a layer and keeps the loop from vectorising.
#[inline(always)]
pub(crate) fn elu(x: f32) -> f32 {
    x.max(0.0) + (exp(x.min(0.0)) - 1.0)
}

/// `elu′` from the output `y = elu(x)`: 1 for `y > 0`, else `y + 1` (which is ≤ 1).
#[inline(always)]
pub(crate) fn elu_slope(y: f32) -> f32 {
    (y + 1.0).min(1.0)
}

/// `acc[j] += Σ_i m[i, j]` for a row-major `m` with `acc.len()` columns.
pub(crate) fn col_sums(acc: &mut [f32], m: &[f32]) {
    for row in m.chunks_exact(acc.len()) {
        for (s, v) in acc.iter_mut().zip(row) {
            *s += v;
        }
    }
}

/// The contiguous `f32` data of a custom op's input, checked to hold `len` elements.
pub(crate) fn slice<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
    len: usize,
) -> candle_core::Result<&'a [f32]> {
    let Some((a, b)) = l.contiguous_offsets() else {
        candle_core::bail!("fused op: {what} must be contiguous")
    };
    let data = &s.as_slice::<f32>()?[a..b];
    if data.len() != len {
        candle_core::bail!(
            "fused op: {what} has {} elements, expected {len}",
            data.len()
        )
    }
    Ok(data)
}

/// The `f32` data of a tensor for a custom op's backward pass: borrowed from its CPU storage
/// when contiguous, else a contiguous copy.
pub(crate) enum Data<'a> {
    Borrowed(girl_traits::simd::CpuSlice<'a>),
    Owned(Vec<f32>),
}

impl Data<'_> {
    /// The values.
    pub(crate) fn as_slice(&self) -> &[f32] {
        match self {
            Data::Borrowed(s) => s.as_slice(),
            Data::Owned(v) => v,
        }
    }
}

/// [`Data`] of `t`.
pub(crate) fn data(t: &Tensor) -> candle_core::Result<Data<'_>> {
    Ok(match girl_traits::simd::cpu_slice(t) {
        Some(s) => Data::Borrowed(s),
        None => Data::Owned(t.flatten_all()?.to_vec1::<f32>()?),
    })
}

/// Runs `left` and `right` side by side on the column blocks `..split` and `split..` of a
/// row-major `dst [m, n]`. Column blocks of one row-major matrix interleave, so each closure
/// gets a buffer of its own (`[m, width]`, row stride `width`). The buffers hold `dst`'s values
/// when `accumulate` is set, and are copied back afterwards.
fn columns_side_by_side(
    dst: &mut [f32],
    (m, n): (usize, usize),
    split: usize,
    accumulate: bool,
    left: impl FnOnce(&mut [f32]) -> candle_core::Result<()> + Send,
    right: impl FnOnce(&mut [f32]) -> candle_core::Result<()> + Send,
) -> candle_core::Result<()> {
    let block = |c0: usize, width: usize| -> Vec<f32> {
        let mut v = vec![0.0f32; m * width];
        if accumulate {
            for (dst_row, src_row) in v.chunks_exact_mut(width).zip(dst.chunks_exact(n)) {
                dst_row.copy_from_slice(&src_row[c0..c0 + width]);
            }
        }
        v
    };
    let (mut l, mut r) = (block(0, split), block(split, n - split));
    let (a, b) = rayon::join(|| left(&mut l), || right(&mut r));
    a.and(b)?;
    for ((row, lr), rr) in dst
        .chunks_exact_mut(n)
        .zip(l.chunks_exact(split))
        .zip(r.chunks_exact(n - split))
    {
        row[..split].copy_from_slice(lr);
        row[split..].copy_from_slice(rr);
    }
    Ok(())
}

/// `dst [m, n] (+)= lhs · rhs` with the columns split in two halves computed side by side,
/// each on one thread: for small-M products, where the `gemm` crate's own threading repacks
/// the whole right operand on every call.
pub(crate) fn gemm_split(
    dst: &mut [f32],
    lhs: Mat<'_>,
    rhs: Mat<'_>,
    accumulate: bool,
) -> candle_core::Result<()> {
    let n = rhs.cols;
    if candle_core::utils::get_num_threads() < 2 || n < 64 || dst.len() < lhs.rows * n {
        return gemm(dst, lhs, rhs, accumulate);
    }
    let half = (n / 2).div_ceil(16) * 16;
    let right = Mat {
        data: rhs.data.get(half * rhs.col_stride..).unwrap_or(&[]),
        cols: n - half,
        ..rhs
    };
    let left = Mat { cols: half, ..rhs };
    columns_side_by_side(
        dst,
        (lhs.rows, n),
        half,
        accumulate,
        |l| gemm_on(l, lhs, left, accumulate, false),
        |r| gemm_on(r, lhs, right, accumulate, false),
    )
}

/// The largest elementwise difference of two tensors of one shape, relative to the largest
/// magnitude in `reference` (the fused ops' tests compare against candle-op paths with it).
#[cfg(test)]
pub(crate) fn max_rel_diff(got: &Tensor, reference: &Tensor) -> f32 {
    let a = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = reference.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(a.len(), b.len(), "tensors of different sizes");
    let scale = b.iter().map(|v| v.abs()).fold(1e-6f32, f32::max);
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs() / scale)
        .fold(0.0, f32::max)
}

/// A right operand `W [k, n]` packed once for [`gemm_packed`]. On CPUs with the packed kernel
/// (see [`packed_kernel`]): column panels of 64, each `[k][64]` contiguous (the last one
/// zero-padded). Elsewhere: a row-major copy for the `gemm` crate, which runs small-M products
/// with a transposed operand at half speed. The recurrence multiplies the same weights by a
/// 50-row left operand at every step, and the `gemm` crate repacks them on every call.
pub(crate) struct Packed {
    k: usize,
    n: usize,
    /// `Some(AVX-512?)` when `data` holds panels, `None` when it is row-major.
    kernel: Option<bool>,
    data: Vec<f32>,
}

/// Panel width of [`Packed`]: four AVX-512 registers.
const PANEL: usize = 64;

impl Packed {
    /// Packs any (strided or transposed) view for this process's kernel variant.
    pub(crate) fn new(w: Mat<'_>) -> Self {
        Self::for_kernel(w, girl_traits::simd::kernel())
    }

    /// Packs for `variant` (the parity test runs every variant in one process); a variant the
    /// CPU lacks ([`Kernel::supported`]) packs for the `gemm` crate instead.
    fn for_kernel(w: Mat<'_>, variant: Kernel) -> Self {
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
/// [`girl_traits::simd::kernel`] (the widest the CPU has, or `GIRL_CPU_KERNEL`'s), which is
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
        // from `girl_traits::simd::kernel` or a supported variant in the tests).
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

/// `dst [m, n] (+)= x [m, k] · W` for a packed `W`: on the packed kernel with the panels split
/// in two halves computed side by side, or through [`gemm_split`] on CPUs without FMA.
pub(crate) fn gemm_packed(
    dst: &mut [f32],
    x: Mat<'_>,
    w: &Packed,
    accumulate: bool,
) -> candle_core::Result<()> {
    let (m, k, n) = (x.rows, x.cols, w.n);
    let Some(v4) = w.kernel else {
        return gemm_split(dst, x, Mat::dense(&w.data, w.k, n), accumulate);
    };
    let contiguous = x.col_stride == 1 && x.row_stride == k && x.data.len() >= m * k;
    if k != w.k || dst.len() < m * n || !contiguous {
        candle_core::bail!(
            "fused op: packed product [{m}, {k}] · [{}, {n}] into {} values (x must be row-major)",
            w.k,
            dst.len()
        )
    }
    let xs = &x.data[..m * k];
    let count = n.div_ceil(PANEL);
    if count < 2 || candle_core::utils::get_num_threads() < 2 {
        run_packed(v4, dst, n, xs, w, 0..count, 0, accumulate);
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

#[cfg(test)]
mod packed_tests {
    use super::*;

    /// The packed kernel equals the `gemm` crate on every variant this CPU has, for widths
    /// that are not multiples of a panel, rows not multiples of the 4-row tile, and both write
    /// modes.
    #[test]
    fn packed_product_matches_gemm() {
        for variant in Kernel::supported_kernels() {
            packed_product_matches_gemm_on(variant);
        }
    }

    fn packed_product_matches_gemm_on(variant: Kernel) {
        let (mut same, mut total) = (0, 0);
        for &(m, k, n) in &[(7, 13, 150), (50, 31, 64), (3, 5, 1), (5, 70, 200)] {
            let x: Vec<f32> = (0..m * k)
                .map(|i| ((i * 7) % 13) as f32 / 6.0 - 1.0)
                .collect();
            let w: Vec<f32> = (0..k * n)
                .map(|i| ((i * 5) % 11) as f32 / 5.0 - 1.0)
                .collect();
            let wv = Mat::dense(&w, k, n);
            let packed = Packed::for_kernel(wv, variant);
            for accumulate in [false, true] {
                let init: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32).collect();
                let (mut a, mut b) = (init.clone(), init);
                gemm_packed(&mut a, Mat::dense(&x, m, k), &packed, accumulate).unwrap();
                gemm(&mut b, Mat::dense(&x, m, k), wv, accumulate).unwrap();
                same += a
                    .iter()
                    .zip(&b)
                    .filter(|(p, q)| p.to_bits() == q.to_bits())
                    .count();
                total += a.len();
                for (p, q) in a.iter().zip(&b) {
                    assert!(
                        (p - q).abs() < 1e-4 * (1.0 + q.abs()),
                        "{variant}, {m}×{k}×{n}: {p} vs {q}"
                    );
                }
            }
        }
        // how often the packed kernel's rounding equals the `gemm` crate's (docs/benchmarks.md,
        // "Kernel variants")
        eprintln!("packed vs gemm [{variant}]: {same}/{total} values bit-equal");
    }

    /// Timing of the recurrence's largest product, packed against the `gemm` crate (run with
    /// `--ignored --nocapture`; not a timed test).
    #[test]
    #[ignore]
    fn packed_product_speed() {
        let (m, k, n) = (50, 548, 1536);
        let x = vec![0.5f32; m * k];
        let w = vec![0.25f32; k * n];
        let wv = Mat::dense(&w, k, n);
        let packed = Packed::new(wv);
        let mut dst = vec![0.0f32; m * n];
        let flops = 2.0 * (m * n * k) as f64 * 200.0;
        for _ in 0..3 {
            let t0 = std::time::Instant::now();
            for _ in 0..200 {
                gemm_packed(&mut dst, Mat::dense(&x, m, k), &packed, true).unwrap();
            }
            let packed_gf = flops / t0.elapsed().as_secs_f64() / 1e9;
            let t0 = std::time::Instant::now();
            for _ in 0..200 {
                gemm_split(&mut dst, Mat::dense(&x, m, k), wv, true).unwrap();
            }
            let split_gf = flops / t0.elapsed().as_secs_f64() / 1e9;
            println!("packed {packed_gf:.0} GFLOP/s, gemm crate split {split_gf:.0} GFLOP/s");
        }
    }
}
