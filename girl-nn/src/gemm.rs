//! Matrix products for the CPU kernels: one entry point, [`gemm()`], over strided views
//! ([`MatRef`]) or weights packed once ([`Packed`]), with a [`Mode`] (write, add, scale) and a
//! choice of [`Threads`].
//!
//! Views and the destination are bounds-checked: an operand that does not fit its slice is an
//! error, never a read or write outside it. Products of views run on the `gemm` crate (the
//! kernels behind candle's CPU matmul); packed products on a register-tiled AVX2/AVX-512 kernel
//! of this crate where the CPU has FMA, else on the `gemm` crate.

use crate::simd::Kernel;

/// How a product meets its destination.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mode {
    /// `dst = lhs · rhs`.
    Set,
    /// `dst += lhs · rhs`.
    Add,
    /// `dst = s · lhs · rhs` (not for packed operands).
    Scaled(f32),
}

/// Which threads run a product. Each call site fixes its choice, so a seeded run takes the same
/// path every time; two choices may round differently (a split product blocks its inner
/// dimension for its own width).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Threads {
    /// The calling thread alone: for products that already run side by side.
    Caller,
    /// rayon's threads for products of at least 2²⁵ multiply-adds (the `gemm` crate's own
    /// threading); packed products split in halves as with [`Threads::Halves`].
    Pool,
    /// The columns in two halves computed side by side, each on one thread: for small-M
    /// products, where the `gemm` crate's threading repacks the whole right operand on every
    /// call. Falls back to [`Threads::Pool`] for narrow products (fewer than 64 columns), a
    /// strided destination or a single thread.
    Halves,
}

/// The right operand of [`gemm()`].
#[derive(Clone, Copy)]
pub enum Rhs<'a> {
    /// A (strided or transposed) view.
    View(MatRef<'a>),
    /// Weights packed once for many products.
    Packed(&'a Packed),
}

impl<'a> From<MatRef<'a>> for Rhs<'a> {
    fn from(v: MatRef<'a>) -> Self {
        Rhs::View(v)
    }
}

impl<'a> From<&'a Packed> for Rhs<'a> {
    fn from(p: &'a Packed) -> Self {
        Rhs::Packed(p)
    }
}

/// The destination of [`gemm()`]: a row-major `[m, n]` block, dense (row stride `n`, from a
/// slice or a `Vec`) or with a row stride of its own ([`Dst::strided`], a column block of a
/// wider matrix).
pub struct Dst<'a> {
    data: &'a mut [f32],
    row_stride: Option<usize>,
}

impl<'a> Dst<'a> {
    /// Rows `row_stride ≥ n` values apart.
    pub fn strided(data: &'a mut [f32], row_stride: usize) -> Self {
        Self {
            data,
            row_stride: Some(row_stride),
        }
    }
}

impl<'a> From<&'a mut [f32]> for Dst<'a> {
    fn from(data: &'a mut [f32]) -> Self {
        Self {
            data,
            row_stride: None,
        }
    }
}

impl<'a> From<&'a mut Vec<f32>> for Dst<'a> {
    fn from(data: &'a mut Vec<f32>) -> Self {
        Self {
            data: data.as_mut_slice(),
            row_stride: None,
        }
    }
}

/// `dst [m, n]` `=`, `+=` or `= s ·` (by `mode`) `lhs [m, k] · rhs [k, n]`, on the threads
/// `threads` asks for. The one matrix product of the workspace's CPU kernels.
pub fn gemm<'d, 'r>(
    dst: impl Into<Dst<'d>>,
    lhs: MatRef<'_>,
    rhs: impl Into<Rhs<'r>>,
    mode: Mode,
    threads: Threads,
) -> candle_core::Result<()> {
    let (accumulate, scale) = match mode {
        Mode::Set => (false, 1.0),
        Mode::Add => (true, 1.0),
        Mode::Scaled(s) => (false, s),
    };
    let (dst, rhs) = (dst.into(), rhs.into());
    let n = match rhs {
        Rhs::View(r) => r.cols,
        Rhs::Packed(p) => p.n,
    };
    let (out, rs) = (dst.data, dst.row_stride.unwrap_or(n));
    match (rhs, threads) {
        (Rhs::View(r), Threads::Caller) => product(out, rs, lhs, r, accumulate, scale, false),
        (Rhs::View(r), Threads::Pool) => product(out, rs, lhs, r, accumulate, scale, true),
        (Rhs::View(r), Threads::Halves) => halves(out, rs, lhs, r, accumulate, scale),
        (Rhs::Packed(_), _) if scale != 1.0 => {
            candle_core::bail!("packed products take Mode::Set or Mode::Add, not {mode:?}")
        }
        (Rhs::Packed(w), t) => packed_product(out, rs, lhs, w, accumulate, t == Threads::Caller),
    }
}

/// A matrix view of a slice: element `(i, j)` at `data[i · row_stride + j · col_stride]`.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    /// The backing values.
    pub data: &'a [f32],
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Distance between rows.
    pub row_stride: usize,
    /// Distance between columns.
    pub col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A contiguous row-major `rows × cols` matrix.
    pub fn dense(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols)
    }

    /// `rows × cols` with rows `row_stride` apart (a column block of a wider matrix).
    pub fn strided(data: &'a [f32], rows: usize, cols: usize, row_stride: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride,
            col_stride: 1,
        }
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// Whether every element lies inside `data`.
    pub fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// Products of at least this many multiply-adds may use rayon's threads.
const PARALLEL_MIN: usize = 1 << 25;

/// `dst [m, n] (+)= scale · lhs [m, k] · rhs [k, n]` on the `gemm` crate, `dst` row-major with
/// row stride `dst_rs ≥ n`; with `parallel`, a large product runs on rayon's threads. The one
/// place the workspace calls into `gemm`: operands out of bounds are an error, never a read or
/// write outside the slices.
fn product(
    dst: &mut [f32],
    dst_rs: usize,
    lhs: MatRef<'_>,
    rhs: MatRef<'_>,
    accumulate: bool,
    scale: f32,
    parallel: bool,
) -> candle_core::Result<()> {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    let dst_fits = m == 0 || n == 0 || (dst_rs >= n && (m - 1) * dst_rs + n <= dst.len());
    if rhs.rows != k || !lhs.in_bounds() || !rhs.in_bounds() || !dst_fits {
        candle_core::bail!(
            "GEMM operands: expected [{m}, {k}] · [{k}, {n}] inside their slices, got [{m}, {k}] \
             · [{}, {n}], dst {} values with row stride {dst_rs}",
            rhs.rows,
            dst.len()
        )
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            for row in 0..m {
                dst[row * dst_rs..row * dst_rs + n].fill(0.0);
            }
        }
        return Ok(());
    }
    let threads = rayon::current_num_threads();
    let par = if parallel && threads > 1 && m * n * k >= PARALLEL_MIN {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the checks above keep every element the kernel reads inside `lhs.data` and
    // `rhs.data`, and every element it writes, `(i, j) ↦ i·dst_rs + j`, inside `dst`; `dst` is
    // borrowed mutably, so it aliases neither operand.
    #[allow(unsafe_code)]
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            1.0,
            scale,
            false,
            false,
            false,
            par,
        )
    }
    Ok(())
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
fn halves(
    dst: &mut [f32],
    dst_rs: usize,
    lhs: MatRef<'_>,
    rhs: MatRef<'_>,
    accumulate: bool,
    scale: f32,
) -> candle_core::Result<()> {
    let n = rhs.cols;
    let threads = candle_core::utils::get_num_threads();
    if threads < 2 || n < 64 || dst_rs != n || dst.len() < lhs.rows * n {
        return product(dst, dst_rs, lhs, rhs, accumulate, scale, true);
    }
    let half = (n / 2).div_ceil(16) * 16;
    let right = MatRef {
        data: rhs.data.get(half * rhs.col_stride..).unwrap_or(&[]),
        cols: n - half,
        ..rhs
    };
    let left = MatRef { cols: half, ..rhs };
    columns_side_by_side(
        dst,
        (lhs.rows, n),
        half,
        accumulate,
        |l| product(l, half, lhs, left, accumulate, scale, false),
        |r| product(r, n - half, lhs, right, accumulate, scale, false),
    )
}

/// A right operand `W [k, n]` packed once for many products ([`Rhs::Packed`]). On CPUs with the packed kernel
/// (see [`packed_kernel`]): column panels of 64, each `[k][64]` contiguous (the last one
/// zero-padded). Elsewhere: a row-major copy for the `gemm` crate, which runs small-M products
/// with a transposed operand at half speed. The recurrence multiplies the same weights by a
/// 50-row left operand at every step, and the `gemm` crate repacks them on every call.
pub struct Packed {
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
    pub fn new(w: MatRef<'_>) -> Self {
        Self::for_kernel(w, crate::simd::kernel())
    }

    /// Packs for `variant` (the parity test runs every variant in one process); a variant the
    /// CPU lacks ([`Kernel::supported`]) packs for the `gemm` crate instead.
    fn for_kernel(w: MatRef<'_>, variant: Kernel) -> Self {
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
fn packed_product(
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
    let contiguous = x.col_stride == 1 && x.row_stride == k && x.data.len() >= m * k;
    let dst_fits = m == 0 || (dst_rs >= n && (m - 1) * dst_rs + n <= dst.len());
    if k != w.k || !dst_fits || !contiguous {
        candle_core::bail!(
            "packed product [{m}, {k}] · [{}, {n}] into {} values with row stride {dst_rs} (x \
             must be row-major)",
            w.k,
            dst.len()
        )
    }
    let xs = &x.data[..m * k];
    let count = n.div_ceil(PANEL);
    if serial || dst_rs != n || count < 2 || candle_core::utils::get_num_threads() < 2 {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Strided GEMM views: a column block times a transpose, and out-of-bounds operands are
    /// an error.
    #[test]
    fn gemm_reads_strided_views_and_checks_bounds() {
        // a = [[1, 2, 9], [3, 4, 9]] read as its first two columns, times [[1, 1], [0, 1]]ᵀ
        let a = [1.0, 2.0, 9.0, 3.0, 4.0, 9.0];
        let b = [1.0, 1.0, 0.0, 1.0];
        let mut c = [0.0f32; 4];
        let (lhs, rhs) = (MatRef::strided(&a, 2, 2, 3), MatRef::dense(&b, 2, 2).t());
        gemm(&mut c[..], lhs, rhs, Mode::Set, Threads::Pool).unwrap();
        assert_eq!(c, [3.0, 2.0, 7.0, 4.0]);
        gemm(&mut c[..], lhs, rhs, Mode::Add, Threads::Caller).unwrap();
        assert_eq!(c, [6.0, 4.0, 14.0, 8.0]);
        gemm(&mut c[..], lhs, rhs, Mode::Scaled(2.0), Threads::Halves).unwrap();
        assert_eq!(c, [6.0, 4.0, 14.0, 8.0]);
        let short = MatRef::dense(&a[..5], 2, 3);
        assert!(gemm(
            &mut c[..],
            short,
            MatRef::dense(&b, 2, 2),
            Mode::Set,
            Threads::Caller
        )
        .is_err());
        assert!(gemm(&mut c[..3], lhs, rhs, Mode::Set, Threads::Pool).is_err());
        // into a column block of a wider matrix
        let mut wide = [0.0f32; 6];
        gemm(
            Dst::strided(&mut wide[1..], 3),
            lhs,
            rhs,
            Mode::Set,
            Threads::Halves,
        )
        .unwrap();
        assert_eq!(wide, [0.0, 3.0, 2.0, 0.0, 7.0, 4.0]);
        assert!(gemm(
            Dst::strided(&mut wide[2..], 3),
            lhs,
            rhs,
            Mode::Set,
            Threads::Caller
        )
        .is_err());
    }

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
            let wv = MatRef::dense(&w, k, n);
            let packed = Packed::for_kernel(wv, variant);
            for mode in [Mode::Set, Mode::Add] {
                let init: Vec<f32> = (0..m * n).map(|i| (i % 3) as f32).collect();
                let (mut a, mut b) = (init.clone(), init);
                gemm(
                    &mut a,
                    MatRef::dense(&x, m, k),
                    &packed,
                    mode,
                    Threads::Halves,
                )
                .unwrap();
                gemm(&mut b, MatRef::dense(&x, m, k), wv, mode, Threads::Pool).unwrap();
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
        let wv = MatRef::dense(&w, k, n);
        let packed = Packed::new(wv);
        let mut dst = vec![0.0f32; m * n];
        let flops = 2.0 * (m * n * k) as f64 * 200.0;
        for _ in 0..3 {
            let t0 = std::time::Instant::now();
            for _ in 0..200 {
                gemm(
                    &mut dst,
                    MatRef::dense(&x, m, k),
                    &packed,
                    Mode::Add,
                    Threads::Halves,
                )
                .unwrap();
            }
            let packed_gf = flops / t0.elapsed().as_secs_f64() / 1e9;
            let t0 = std::time::Instant::now();
            for _ in 0..200 {
                gemm(
                    &mut dst,
                    MatRef::dense(&x, m, k),
                    wv,
                    Mode::Add,
                    Threads::Halves,
                )
                .unwrap();
            }
            let split_gf = flops / t0.elapsed().as_secs_f64() / 1e9;
            println!("packed {packed_gf:.0} GFLOP/s, gemm crate split {split_gf:.0} GFLOP/s");
        }
    }
}
