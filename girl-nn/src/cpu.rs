//! Scalar building blocks of the fused CPU ops: branch-free activations that vectorise inside
//! [`simd_fn!`](crate::simd_fn) loops, column sums, and the slice helpers a custom op reads its
//! inputs with.

use candle_core::{CpuStorage, Layout, Tensor};

pub use crate::simd::exp;

/// The logistic function `1 / (1 + e^{−x})` on the branch-free [`exp`].
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh x = 2 σ(2x) − 1` (absolute error about 10⁻⁷).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    2.0 * sigmoid(2.0 * x) - 1.0
}

/// ELU with α = 1, branch-free (`max(x, 0) + e^{min(x, 0)} − 1`): a branch on the sign
/// mispredicts on half the elements of a layer and keeps the loop from vectorising.
#[inline(always)]
pub fn elu(x: f32) -> f32 {
    x.max(0.0) + (exp(x.min(0.0)) - 1.0)
}

/// `elu′` from the output `y = elu(x)`: 1 for `y > 0`, else `y + 1` (which is ≤ 1).
#[inline(always)]
pub fn elu_slope(y: f32) -> f32 {
    (y + 1.0).min(1.0)
}

/// `erf` as a rational function on [−4, 4] (Eigen's float `erf`, a few ulp; |erf| rounds to 1
/// beyond 4). No `exp` and no branches, so GELU's loop vectorises.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = x2 * -2.726_142_3e-10 + 2.770_681_4e-8;
    p = x2 * p - 2.101_024e-6;
    p = x2 * p - 5.692_506_4e-5;
    p = x2 * p - 7.349_906_3e-4;
    p = x2 * p - 2.954_6e-3;
    p = x2 * p - 1.609_603_3e-2;
    p *= x;
    let mut q = x2 * -1.456_607_2e-5 - 2.133_740_6e-4;
    q = x2 * q - 1.682_827e-3;
    q = x2 * q - 7.373_329_2e-3;
    q = x2 * q - 1.426_474e-2;
    p / q
}

/// Exact GELU `x Φ(x)`, `Φ(x) = (1 + erf(x/√2)) / 2`, on the rational [`erf`].
#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// `gelu′(x) = Φ(x) + x φ(x)` with the normal density `φ` on the branch-free [`exp`].
#[inline(always)]
pub fn gelu_slope(x: f32) -> f32 {
    const INV_SQRT_2PI: f32 = 0.398_942_3;
    0.5 * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2)) + x * INV_SQRT_2PI * exp(-0.5 * x * x)
}

/// The thread count candle gives its matrix products ([`candle_core::utils::get_num_threads`]),
/// read once: candle computes it again on every call, on Linux by reading and parsing
/// `/proc/cpuinfo` unless `RAYON_NUM_THREADS` is set, which cost the small model a few per cent
/// of its update in the many small products the fused ops split by it.
pub fn num_threads() -> usize {
    static N: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *N.get_or_init(candle_core::utils::get_num_threads)
}

/// Rows of `row_len` values per parallel task, so that a task covers about `elements` values
/// (at least one row): the block size of the fused ops' row-wise passes.
pub fn rows_per_task(row_len: usize, elements: usize) -> usize {
    (elements / row_len.max(1)).max(1)
}

/// `acc[j] += Σ_i m[i, j]` for a row-major `m` with `acc.len()` columns.
pub fn col_sums(acc: &mut [f32], m: &[f32]) {
    for row in m.chunks_exact(acc.len()) {
        for (s, v) in acc.iter_mut().zip(row) {
            *s += v;
        }
    }
}

/// The contiguous `f32` data of a custom op's input, checked to hold `len` elements.
pub fn slice<'a>(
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
pub enum Data<'a> {
    /// Borrowed from a contiguous CPU storage.
    Borrowed(crate::simd::CpuSlice<'a>),
    /// A contiguous copy.
    Owned(Vec<f32>),
}

impl Data<'_> {
    /// The values.
    pub fn as_slice(&self) -> &[f32] {
        match self {
            Data::Borrowed(s) => s.as_slice(),
            Data::Owned(v) => v,
        }
    }
}

/// [`Data`] of `t`.
pub fn data(t: &Tensor) -> candle_core::Result<Data<'_>> {
    Ok(match crate::simd::cpu_slice(t) {
        Some(s) => Data::Borrowed(s),
        None => Data::Owned(t.flatten_all()?.to_vec1::<f32>()?),
    })
}

/// The largest elementwise difference of two tensors of one shape, relative to the largest
/// magnitude in `reference` (the fused ops' tests compare against candle-op paths with it).
///
/// Panics when the tensors differ in size or are not `f32`: it is meant for tests.
pub fn max_rel_diff(got: &Tensor, reference: &Tensor) -> f32 {
    let a = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = reference.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(a.len(), b.len(), "tensors of different sizes");
    let scale = b.iter().map(|v| v.abs()).fold(1e-6f32, f32::max);
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs() / scale)
        .fold(0.0, f32::max)
}
