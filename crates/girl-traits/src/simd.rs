//! Vectorisable element-wise math for CPU kernels: a branch-free `exp` and [`simd_fn!`](crate::simd_fn), which
//! compiles a loop for AVX-512, AVX2 + FMA and the baseline and picks the widest at run time.
//! The workspace builds for baseline x86-64 (so that its binaries run on any x86-64 CPU); without
//! this, the element-wise loops of the fused CPU ops get 4-wide SSE2 code.

/// `eˣ` for `x` in about `[−87, 88]` (clamped outside), branch-free so that loops over slices
/// vectorise: `2^k · p(r)` with `k = round(x / ln 2)`, `r = x − k ln 2` and a degree-6 Taylor
/// polynomial on `|r| ≤ ln 2 / 2` (relative error below 2·10⁻⁷; libm's `expf` is a call per
/// element and made the gate loop of the roll 40 % of its forward time).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5·2²³: adding it rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let t = x * std::f32::consts::LOG2_E + MAGIC;
    let k = t - MAGIC;
    let ki = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let r = x - k * 0.693_145_75 - k * 1.428_606_8e-6;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((ki + 127) as u32) << 23)
}

/// Defines `fn name(args)` whose body is compiled three times — for AVX-512, for AVX2 + FMA
/// and for the baseline — and picks the widest the CPU has at run time. The workspace builds
/// for baseline x86-64, where the element-wise loops of the fused ops get 4-wide SSE2 code;
/// no floating-point contraction is enabled, so the three give the same bits.
#[macro_export]
macro_rules! simd_fn {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn body($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn v4($($arg: $ty),*) {
                    body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn v3($($arg: $ty),*) {
                    body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has every feature `v4` is compiled for.
                    #[allow(unsafe_code)]
                    return unsafe { v4($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU has every feature `v3` is compiled for.
                    #[allow(unsafe_code)]
                    return unsafe { v3($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}

#[cfg(test)]
mod tests {
    /// The polynomial `exp` against libm's over the range the kernels use.
    #[test]
    fn exp_is_accurate() {
        for i in -8700..=8800 {
            let x = i as f32 / 100.0;
            let (got, want) = (super::exp(x), x.exp());
            assert!(
                (got - want).abs() <= 3e-7 * want,
                "exp({x}) = {got}, libm {want}"
            );
        }
    }

    crate::simd_fn! {
        fn double(v: &mut [f32]) {
            v.iter_mut().for_each(|x| *x *= 2.0);
        }
    }

    /// A `simd_fn!` function runs (on whichever variant this CPU picks) and computes its body.
    #[test]
    fn simd_fn_runs_its_body() {
        let mut v = vec![1.5f32; 37];
        double(&mut v);
        assert!(v.iter().all(|&x| x == 3.0));
    }
}
