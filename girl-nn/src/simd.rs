//! Vectorisable element-wise math for CPU kernels: a branch-free `exp`, [`simd_fn!`](crate::simd_fn),
//! which compiles a loop for AVX-512, AVX2 + FMA and the baseline, and the [`Kernel`] choice
//! between them: the widest the CPU has, or the one `GIRL_CPU_KERNEL` forces.
//! The workspace builds for baseline x86-64 (so that its binaries run on any x86-64 CPU); without
//! this, the element-wise loops of the fused CPU ops get 4-wide SSE2 code.

use std::sync::OnceLock;

/// The environment variable that forces a [`Kernel`]: `scalar`, `avx2` or `avx512` (read once,
/// at the first kernel call).
pub const KERNEL_VAR: &str = "GIRL_CPU_KERNEL";

/// A CPU kernel variant of the workspace's own loops: what [`simd_fn!`](crate::simd_fn) bodies
/// are compiled for and which packed-GEMM kernel girl-rssm's recurrence runs.
///
/// The `gemm` crate behind candle's matmul and [`crate::gemm()`] picks its own kernel from the CPU's
/// features and cannot be forced: a forced variant changes our loops, not its products.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Kernel {
    /// Baseline x86-64 code (SSE2 on x86-64; plain code elsewhere); the packed products go
    /// through the `gemm` crate.
    Scalar,
    /// AVX2 + FMA.
    Avx2,
    /// AVX-512F (with AVX2 + FMA).
    Avx512,
}

impl Kernel {
    /// Every variant, narrowest first.
    pub const ALL: [Kernel; 3] = [Kernel::Scalar, Kernel::Avx2, Kernel::Avx512];

    /// The name `GIRL_CPU_KERNEL` takes.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Scalar => "scalar",
            Kernel::Avx2 => "avx2",
            Kernel::Avx512 => "avx512",
        }
    }

    /// The CPU features a variant's code enables (`#[target_feature(enable = ...)]` of
    /// [`simd_fn!`](crate::simd_fn) and the packed GEMM): every one must be present to run it.
    pub fn needs(self) -> &'static [Feature] {
        match self {
            Kernel::Scalar => &[],
            Kernel::Avx2 => &[Feature::Avx2, Feature::Fma],
            Kernel::Avx512 => &[Feature::Avx512f, Feature::Avx2, Feature::Fma],
        }
    }

    /// Whether a CPU with `features` can run the variant.
    pub fn supported_by(self, features: CpuFeatures) -> bool {
        self.needs().iter().all(|&f| features.has(f))
    }

    /// The widest variant a CPU with `features` can run: pure, so every combination is
    /// unit-tested, not only this machine's.
    pub fn choose(features: CpuFeatures) -> Kernel {
        Self::ALL
            .into_iter()
            .rev()
            .find(|k| k.supported_by(features))
            .unwrap_or(Kernel::Scalar)
    }

    /// Whether this CPU can run the variant.
    pub fn supported(self) -> bool {
        self.supported_by(CpuFeatures::detect())
    }

    /// The variants this CPU can run, narrowest first.
    pub fn supported_kernels() -> Vec<Kernel> {
        Self::ALL.into_iter().filter(|k| k.supported()).collect()
    }

    /// The widest variant this CPU can run.
    pub fn detected() -> Kernel {
        Self::choose(CpuFeatures::detect())
    }

    /// The variant a `GIRL_CPU_KERNEL` value asks for: an error if the name is unknown or the
    /// CPU lacks the variant. An empty value (or `auto`) is [`Kernel::detected`].
    pub fn from_request(value: &str) -> girl_traits::Result<Kernel> {
        let v = value.trim().to_ascii_lowercase();
        if v.is_empty() || v == "auto" {
            return Ok(Self::detected());
        }
        let Some(k) = Self::ALL.into_iter().find(|k| k.name() == v) else {
            return Err(girl_traits::Error::invalid(
                KERNEL_VAR,
                format!("{value:?} is not one of scalar, avx2, avx512, auto"),
            ));
        };
        if !k.supported() {
            let have: Vec<_> = Self::supported_kernels().iter().map(|k| k.name()).collect();
            return Err(girl_traits::Error::invalid(
                KERNEL_VAR,
                format!(
                    "this CPU cannot run the {} kernels (it supports {})",
                    k.name(),
                    have.join(", ")
                ),
            ));
        }
        Ok(k)
    }
}

/// A CPU feature a kernel variant enables.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Feature {
    /// AVX-512 Foundation.
    Avx512f,
    /// AVX2.
    Avx2,
    /// Fused multiply-add (FMA3).
    Fma,
}

/// The features of a CPU that the kernel variants need ([`CpuFeatures::detect`] reads this
/// one's).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct CpuFeatures {
    /// AVX-512F.
    pub avx512f: bool,
    /// AVX2.
    pub avx2: bool,
    /// FMA3.
    pub fma: bool,
}

impl CpuFeatures {
    /// This CPU's features (none off x86-64).
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            Self {
                avx512f: std::arch::is_x86_feature_detected!("avx512f"),
                avx2: std::arch::is_x86_feature_detected!("avx2"),
                fma: std::arch::is_x86_feature_detected!("fma"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Self::default()
    }

    /// Whether the feature is present.
    pub fn has(self, f: Feature) -> bool {
        match f {
            Feature::Avx512f => self.avx512f,
            Feature::Avx2 => self.avx2,
            Feature::Fma => self.fma,
        }
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Kernel {
    type Err = girl_traits::Error;

    fn from_str(s: &str) -> girl_traits::Result<Kernel> {
        Kernel::from_request(s)
    }
}

/// `GIRL_CPU_KERNEL` as read at the first call: the variant, or why the request was refused.
fn choice() -> &'static Result<Kernel, String> {
    static CHOICE: OnceLock<Result<Kernel, String>> = OnceLock::new();
    CHOICE.get_or_init(|| {
        let value = std::env::var(KERNEL_VAR).unwrap_or_default();
        Kernel::from_request(&value).map_err(|e| match e {
            girl_traits::Error::Invalid { reason, .. } => reason,
            e => e.to_string(),
        })
    })
}

/// The kernel variant of this process: `GIRL_CPU_KERNEL` if set (read once), else the widest
/// the CPU has. An invalid request is an error here; programs check it before their first
/// update (`runtime::configure`, `girl`'s trainer), so that a forced variant is never ignored
/// silently.
pub fn kernel_choice() -> girl_traits::Result<Kernel> {
    choice()
        .clone()
        .map_err(|reason| girl_traits::Error::invalid(KERNEL_VAR, reason))
}

/// The kernel variant the loops run: [`kernel_choice`], or [`Kernel::detected`] when the
/// request was refused (with a warning, once). Always a variant this CPU supports, which is
/// what makes [`simd_fn!`](crate::simd_fn)'s dispatch sound.
#[inline]
pub fn kernel() -> Kernel {
    match choice() {
        Ok(k) => *k,
        Err(reason) => {
            static WARNED: std::sync::Once = std::sync::Once::new();
            WARNED.call_once(|| {
                eprintln!(
                    "warning: {KERNEL_VAR} refused ({reason}); the CPU kernels run {}",
                    Kernel::detected()
                )
            });
            Kernel::detected()
        }
    }
}

/// `eˣ` for `x` in about `[−87, 88]` (clamped outside), branch-free so that loops over slices
/// vectorise: `2^k · p(r)` with `k = round(x / ln 2)`, `r = x − k ln 2` and a degree-6 Taylor
/// polynomial on `|r| ≤ ln 2 / 2` (relative error below 2·10⁻⁷; libm's `expf` is a call per
/// element, which keeps a loop from vectorising).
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
/// and for the baseline — and runs the one [`kernel`](crate::simd::kernel) picks (the widest
/// the CPU has, or the one `GIRL_CPU_KERNEL` forces). The workspace builds for baseline
/// x86-64, where the element-wise loops of the fused ops get 4-wide SSE2 code; no
/// floating-point contraction is enabled, so the three give the same bits.
#[macro_export]
macro_rules! simd_fn {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v4($($arg: $ty),*) {
                    body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v3($($arg: $ty),*) {
                    body($($arg),*)
                }
                match $crate::simd::kernel() {
                    // SAFETY: `kernel()` only returns variants the CPU supports.
                    #[allow(unsafe_code)]
                    $crate::simd::Kernel::Avx512 => return unsafe { v4($($arg),*) },
                    // SAFETY: as above.
                    #[allow(unsafe_code)]
                    $crate::simd::Kernel::Avx2 => return unsafe { v3($($arg),*) },
                    $crate::simd::Kernel::Scalar => {}
                }
            }
            body($($arg),*)
        }
    };
}

/// The values of a contiguous `f32` CPU tensor, borrowed from its storage (the storage's read
/// lock is held while this lives).
pub struct CpuSlice<'a> {
    guard: Box<dyn std::ops::Deref<Target = candle_core::Storage> + 'a>,
    range: std::ops::Range<usize>,
}

impl CpuSlice<'_> {
    /// The tensor's values.
    pub fn as_slice(&self) -> &[f32] {
        match &**self.guard {
            candle_core::Storage::Cpu(cpu) => cpu
                .as_slice::<f32>()
                .map(|s| &s[self.range.clone()])
                .unwrap_or(&[]),
            _ => &[],
        }
    }
}

/// [`CpuSlice`] of `t`; `None` unless `t` is a contiguous `f32` tensor on the CPU.
pub fn cpu_slice(t: &candle_core::Tensor) -> Option<CpuSlice<'_>> {
    let (storage, layout) = t.storage_and_layout();
    let (a, b) = layout.contiguous_offsets()?;
    match &*storage {
        candle_core::Storage::Cpu(cpu) if cpu.as_slice::<f32>().is_ok() => Some(CpuSlice {
            guard: Box::new(storage),
            range: a..b,
        }),
        _ => None,
    }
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

    /// The kernel request is read and checked: every supported name parses to itself, unknown
    /// names and variants the CPU lacks are errors, and this process's request (the suite runs
    /// once per forced variant in CI) is one this CPU can honour.
    #[test]
    fn kernel_requests_are_checked() {
        use super::Kernel;
        for k in Kernel::ALL {
            match Kernel::from_request(k.name()) {
                Ok(got) => assert!(k.supported() && got == k),
                Err(e) => assert!(!k.supported() && e.to_string().contains(k.name()), "{e}"),
            }
        }
        assert_eq!(Kernel::from_request("").unwrap(), Kernel::detected());
        assert_eq!(Kernel::from_request(" AUTO ").unwrap(), Kernel::detected());
        assert!(Kernel::from_request("sse9").is_err());
        assert!(Kernel::Scalar.supported());
        let k = super::kernel_choice().expect("GIRL_CPU_KERNEL names a variant this CPU has");
        assert_eq!(super::kernel(), k);
        if let Ok(v) = std::env::var(super::KERNEL_VAR) {
            if !v.trim().is_empty() && v.trim() != "auto" {
                assert_eq!(k.name(), v.trim().to_ascii_lowercase());
            }
        }
    }

    /// The choice is the widest variant whose every feature is present, for every combination
    /// of the three features (a CPU with AVX-512F but no FMA gets no AVX-512 code, and so on).
    #[test]
    fn choose_checks_every_feature_a_variant_enables() {
        use super::{CpuFeatures, Kernel};
        for bits in 0..8u8 {
            let f = CpuFeatures {
                avx512f: bits & 1 != 0,
                avx2: bits & 2 != 0,
                fma: bits & 4 != 0,
            };
            let want = if f.avx512f && f.avx2 && f.fma {
                Kernel::Avx512
            } else if f.avx2 && f.fma {
                Kernel::Avx2
            } else {
                Kernel::Scalar
            };
            assert_eq!(Kernel::choose(f), want, "{f:?}");
            for k in Kernel::ALL {
                assert_eq!(k.supported_by(f), k <= want, "{k} {f:?}");
            }
        }
        // the variants' `#[target_feature]` lists are the ones `needs` checks
        let src = include_str!("simd.rs");
        assert!(src.contains(concat!("enable = \"", "avx512f,avx2,fma\"")));
        assert!(src.contains(concat!("enable = \"", "avx2,fma\"")));
        assert_eq!(Kernel::detected(), Kernel::choose(CpuFeatures::detect()));
    }

    /// A `simd_fn!` function runs (on whichever variant this process runs) and computes its body.
    #[test]
    fn simd_fn_runs_its_body() {
        let mut v = vec![1.5f32; 37];
        double(&mut v);
        assert!(v.iter().all(|&x| x == 3.0));
    }
}
