//! CPU building blocks of the fused ops ([`crate::recur`], [`crate::dense`], [`crate::heads`],
//! [`crate::kl`]): GEMM entry points over `girl_traits::simd::gemm`, branch-free activations
//! that vectorise, and slice helpers.

use candle_core::{CpuStorage, Layout, Storage, Tensor};
pub(crate) use girl_traits::simd::exp;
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

/// The transpose of a row-major `[rows, cols]` matrix.
pub(crate) fn transpose(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; rows * cols];
    for i in 0..rows {
        for j in 0..cols {
            out[j * rows + i] = m[i * cols + j];
        }
    }
    out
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
    Borrowed(
        Box<dyn std::ops::Deref<Target = Storage> + 'a>,
        usize,
        usize,
    ),
    Owned(Vec<f32>),
}

impl Data<'_> {
    /// The values (empty if the storage is not `f32`, which the callers' length checks turn
    /// into an error).
    pub(crate) fn as_slice(&self) -> &[f32] {
        match self {
            Data::Borrowed(guard, a, b) => match &***guard {
                Storage::Cpu(cpu) => cpu.as_slice::<f32>().map(|s| &s[*a..*b]).unwrap_or(&[]),
                _ => &[],
            },
            Data::Owned(v) => v,
        }
    }
}

/// [`Data`] of `t`.
pub(crate) fn data(t: &Tensor) -> candle_core::Result<Data<'_>> {
    let (storage, layout) = t.storage_and_layout();
    if let (Storage::Cpu(cpu), Some((a, b))) = (&*storage, layout.contiguous_offsets()) {
        if cpu.as_slice::<f32>().is_ok() {
            return Ok(Data::Borrowed(Box::new(storage), a, b));
        }
    }
    drop(storage);
    Ok(Data::Owned(t.flatten_all()?.to_vec1::<f32>()?))
}

/// `dst [m, n] (+)= lhs · rhs` with the columns split in two halves computed side by side,
/// each on one thread: for the recurrence's small-M products, where the `gemm` crate's own
/// threading repacks the whole right operand on every call.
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
    let m = lhs.rows;
    // each half into its own buffer (column blocks of one row-major matrix interleave)
    let block = |c0: usize, w: usize| -> Vec<f32> {
        let mut v = vec![0.0f32; m * w];
        if accumulate {
            for (dst_row, src_row) in v.chunks_exact_mut(w).zip(dst.chunks_exact(n)) {
                dst_row.copy_from_slice(&src_row[c0..c0 + w]);
            }
        }
        v
    };
    let (mut l, mut r) = (block(0, half), block(half, n - half));
    let (a, b) = rayon::join(
        || gemm_on(&mut l, lhs, left, accumulate, false),
        || gemm_on(&mut r, lhs, right, accumulate, false),
    );
    for ((row, lr), rr) in dst
        .chunks_exact_mut(n)
        .zip(l.chunks_exact(half))
        .zip(r.chunks_exact(n - half))
    {
        row[..half].copy_from_slice(lr);
        row[half..].copy_from_slice(rr);
    }
    a.and(b)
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
