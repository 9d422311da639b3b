//! Matrix products for the CPU kernels: one entry point, [`gemm()`], over strided views
//! ([`MatRef`]) or weights packed once ([`Packed`]), with a [`Mode`] (write, add, scale) and a
//! choice of [`Threads`].
//!
//! Views and the destination are bounds-checked: an operand that does not fit its slice is an
//! error, never a read or write outside it. Products of views run on the `gemm` crate (the
//! kernels behind candle's CPU matmul); packed products on a register-tiled AVX2/AVX-512 kernel
//! of this crate where the CPU has FMA, else on the `gemm` crate.

mod packed;

use packed::packed_product;
pub use packed::Packed;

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

    /// Whether every element lies inside `data` (false when the index arithmetic overflows).
    pub fn in_bounds(&self) -> bool {
        extent(self.rows, self.cols, self.row_stride, self.col_stride)
            .is_some_and(|e| e <= self.data.len())
    }
}

/// One past the largest index a `rows × cols` view with these strides touches (0 for an empty
/// view), or `None` when that index does not fit a `usize`: the bounds checks of the products
/// use it, so that a huge stride is an error rather than a wrapped, passing check.
pub(crate) fn extent(
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
) -> Option<usize> {
    if rows == 0 || cols == 0 {
        return Some(0);
    }
    (rows - 1)
        .checked_mul(row_stride)?
        .checked_add((cols - 1).checked_mul(col_stride)?)?
        .checked_add(1)
}

/// Whether a row-major `[m, n]` destination with row stride `rs ≥ n` fits in `len` values.
pub(crate) fn dst_fits(m: usize, n: usize, rs: usize, len: usize) -> bool {
    m == 0 || n == 0 || (rs >= n && extent(m, n, rs, 1).is_some_and(|e| e <= len))
}

/// Whether `lhs [m, k] · rhs [k, n]` fits: inner dimensions that agree and views inside their
/// slices.
fn check_operands(lhs: MatRef<'_>, rhs: MatRef<'_>) -> candle_core::Result<()> {
    if rhs.rows != lhs.cols || !lhs.in_bounds() || !rhs.in_bounds() {
        candle_core::bail!(
            "GEMM operands: expected [{m}, {k}] · [{k}, {n}] inside their slices, got [{m}, {k}] \
             · [{}, {n}] ({} and {} values)",
            rhs.rows,
            lhs.data.len(),
            rhs.data.len(),
            m = lhs.rows,
            k = lhs.cols,
            n = rhs.cols,
        )
    }
    Ok(())
}

/// `dst [m, n] (+)= scale · lhs [m, k] · rhs [k, n]` on the `gemm` crate, `dst` row-major with
/// row stride `dst_rs ≥ n`; with `parallel`, a large product runs on rayon's threads. Operands
/// or a destination out of bounds are an error, never a read or write outside the slices.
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
    check_operands(lhs, rhs)?;
    if !dst_fits(m, n, dst_rs, dst.len()) {
        candle_core::bail!(
            "GEMM destination: [{m}, {n}] with row stride {dst_rs} does not fit {} values",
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
    // SAFETY: the operands were checked to lie inside their slices, and `[m, n]` with row
    // stride `dst_rs` inside `dst`, which holds initialised values and, borrowed mutably,
    // aliases neither operand; m, n, k > 0.
    #[allow(unsafe_code)]
    unsafe {
        raw_product(
            dst.as_mut_ptr(),
            dst_rs,
            lhs,
            rhs,
            accumulate,
            scale,
            parallel,
        )
    };
    Ok(())
}

/// `lhs [m, k] · rhs [k, n]` into a new row-major `Vec` `[m, n]`: what [`gemm()`] with
/// [`Mode::Set`] writes into a zeroed buffer, bit for bit, without zeroing the buffer first
/// (the `gemm` crate never reads its destination when told not to). [`Threads::Halves`], which
/// runs the halves in buffers of their own, and empty products take the zeroed buffer.
pub fn gemm_new(
    lhs: MatRef<'_>,
    rhs: MatRef<'_>,
    threads: Threads,
) -> candle_core::Result<Vec<f32>> {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    check_operands(lhs, rhs)?;
    let Some(len) = m.checked_mul(n) else {
        candle_core::bail!("GEMM destination: [{m}, {n}] overflows")
    };
    if threads == Threads::Halves || len == 0 || k == 0 {
        let mut out = vec![0.0f32; len];
        gemm(&mut out, lhs, rhs, Mode::Set, threads)?;
        return Ok(out);
    }
    let mut out = Vec::<f32>::with_capacity(len);
    // SAFETY: the operands were checked to lie inside their slices; `out` has room for the
    // `len = m·n` values of a dense `[m, n]` (row stride n) and aliases neither operand; m, n,
    // k > 0. With `accumulate` false the `gemm` crate writes every element of the destination
    // before it reads any (its first pass over the inner dimension stores `lhs·rhs`, later
    // ones add to what the first stored), so all `len` values are initialised when it returns
    // and `set_len` exposes no uninitialised memory. A panic inside leaves the length at 0.
    #[allow(unsafe_code)]
    unsafe {
        raw_product(
            out.as_mut_ptr(),
            n,
            lhs,
            rhs,
            false,
            1.0,
            threads == Threads::Pool,
        );
        out.set_len(len);
    }
    Ok(out)
}

/// Products of at least this many multiply-adds may use rayon's threads.
const PARALLEL_MIN: usize = 1 << 25;

/// The call into the `gemm` crate, the one place the workspace makes it.
///
/// # Safety
/// `lhs` and `rhs` lie inside their slices (`check_operands`) with m, n, k > 0; `dst` is valid
/// for writes of the `[m, n]` block with row stride `dst_rs ≥ n` and aliases neither operand;
/// with `accumulate`, that block is initialised.
#[allow(unsafe_code)]
unsafe fn raw_product(
    dst: *mut f32,
    dst_rs: usize,
    lhs: MatRef<'_>,
    rhs: MatRef<'_>,
    accumulate: bool,
    scale: f32,
    parallel: bool,
) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    let threads = rayon::current_num_threads();
    let par = if parallel && threads > 1 && m * n * k >= PARALLEL_MIN {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the caller's contract: every element read lies inside `lhs.data` and
    // `rhs.data`, every element written, `(i, j) ↦ i·dst_rs + j`, inside `dst`'s block.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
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
    let threads = crate::cpu::num_threads();
    if threads < 2 || n < 64 || dst_rs != n || !dst_fits(lhs.rows, n, n, dst.len()) {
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

#[cfg(test)]
mod tests;
