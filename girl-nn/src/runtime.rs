//! Process-level CPU settings for programs that run candle: the allocator ([`crate::alloc`]),
//! candle's thread pool for elementwise ops, and the check of a forced kernel variant
//! ([`crate::simd::Kernel`], `GIRL_CPU_KERNEL`).
//!
//! candle 0.11 runs every elementwise op of ≥ 64 Ki elements on its own barrier pool whose
//! caller spins until every worker is done. When another process (or another test thread) holds
//! the other core, a worker is descheduled and the caller spins through its time slice, which
//! makes an update several times slower (measured in `docs/history/benchmarks-2026.md`,
//! "candle's elementwise thread pool"). Elementwise ops compute each element
//! independently, so the pool's size never changes a result; matrix products keep their own
//! (rayon) threads either way.
//!
//! Programs call [`configure`] at the top of `main` (the `girl` CLI, the examples and the
//! benches do); a library never does on its own.
//!
//! [`set_fused_ops`] switches the calling thread between the fused CPU ops (the default) and
//! the candle-op reference paths that every fused op is checked against, so that a whole
//! update can be run both ways and compared (the reference path is what runs on other
//! devices).

use std::cell::Cell;

/// The variable that turns the fused CPU ops off for a whole process: `GIRL_FUSED=0` runs every
/// op on its candle-op reference path, the one other devices run (read once).
pub const FUSED_VAR: &str = "GIRL_FUSED";

/// The process default of [`fused_ops`]: `false` when `GIRL_FUSED` is `0`, `false`, `off` or
/// `no`, else `true`.
pub fn fused_by_default() -> bool {
    static DEFAULT: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DEFAULT.get_or_init(|| {
        std::env::var(FUSED_VAR).map_or(true, |v| {
            !matches!(
                v.trim().to_ascii_lowercase().as_str(),
                "0" | "false" | "off" | "no"
            )
        })
    })
}

thread_local! {
    static FUSED: Cell<Option<bool>> = const { Cell::new(None) };
}

/// Whether the calling thread runs the fused CPU ops: what [`set_fused_ops`] last set on this
/// thread, else the process default ([`fused_by_default`], `GIRL_FUSED`).
pub fn fused_ops() -> bool {
    FUSED.with(Cell::get).unwrap_or_else(fused_by_default)
}

/// Turns the fused CPU ops on or off for the calling thread; returns the previous setting.
/// Off, every op that has a fused CPU form (girl-nn's dense, bias + activation and NHWC
/// convolutions, girl-rssm's roll, prior heads and member KL) runs its candle-op reference.
pub fn set_fused_ops(on: bool) -> bool {
    FUSED
        .with(|f| f.replace(Some(on)))
        .unwrap_or_else(fused_by_default)
}

/// Whether a fused op runs for a tensor on `device`: a CPU device, with fused ops on for this
/// thread.
pub fn fused_on(device: &candle_core::Device) -> bool {
    device.is_cpu() && fused_ops()
}

/// What [`configure`] applied.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CpuSettings {
    /// [`crate::alloc::retain_freed_memory`] took effect.
    pub retain_freed_memory: bool,
    /// candle's elementwise pool was switched off (`CANDLE_NUM_THREADS=1`); `false` when the
    /// user had set `CANDLE_NUM_THREADS`, which is then left alone.
    pub single_elementwise_thread: bool,
    /// The kernel variant the fused CPU ops run ([`crate::simd::kernel_choice`]).
    pub kernel: crate::simd::Kernel,
}

/// Applies [`crate::alloc::retain_freed_memory`] and, unless `CANDLE_NUM_THREADS` is set
/// already, sets it to 1 so that candle's elementwise ops run on the calling thread; unless
/// `RAYON_NUM_THREADS` is set, sets it to the physical cores, the count candle's matrix
/// products use (so that candle stops reading `/proc/cpuinfo` for it at every product, and
/// rayon's pool, which the fused ops split their work over, has one thread per core). Call it
/// first thing in `main`, before any thread starts and before the first tensor op (candle reads
/// the variable once). Fails, before anything else is set, when `GIRL_CPU_KERNEL` names a
/// variant that is unknown or that this CPU cannot run.
pub fn configure() -> girl_traits::Result<CpuSettings> {
    let kernel = crate::simd::kernel_choice()?;
    let retain = crate::alloc::retain_freed_memory();
    let single = std::env::var_os("CANDLE_NUM_THREADS").is_none();
    if single {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    // candle works out its matrix products' thread count on every product, by reading
    // /proc/cpuinfo unless RAYON_NUM_THREADS is set: set it to that count (the physical
    // cores), which rayon's pool then takes too
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", crate::cpu::num_threads().to_string());
    }
    Ok(CpuSettings {
        retain_freed_memory: retain,
        single_elementwise_thread: single,
        kernel,
    })
}
