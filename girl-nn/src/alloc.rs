//! Allocator tuning for programs that run candle on the CPU.
//!
//! candle allocates a fresh buffer for every tensor op. glibc serves buffers above its mmap
//! threshold (128 KiB, rising to at most 32 MiB) with a fresh `mmap` and unmaps them on free, so
//! every large activation is faulted in and zeroed by the kernel again on every step (the
//! DINOv2 forward pass's share of page faults is in `docs/benchmarks.md`).
//! [`retain_freed_memory`] makes glibc keep freed memory in its heap for reuse instead.
//!
//! [`crate::runtime::configure`] calls it at the top of `main` in the `girl` CLI, the examples
//! and the benches. A library never calls it on its own: the allocator belongs to the program.

/// On Linux with glibc, stops `malloc` from serving large requests with `mmap` and from trimming
/// freed memory back to the OS (below 2 GiB of free heap), so the buffers of one training step
/// are reused by the next without page faults. The process's resident memory then stays at its
/// peak. Returns whether the settings were applied (always `false` on other platforms, where it
/// does nothing).
pub fn retain_freed_memory() -> bool {
    imp::retain_freed_memory()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[allow(unsafe_code)]
mod imp {
    pub(super) fn retain_freed_memory() -> bool {
        // SAFETY: `mallopt` only changes malloc's tuning parameters; it is safe to call at any
        // time from any thread (glibc takes the arena locks itself).
        unsafe {
            libc::mallopt(libc::M_MMAP_MAX, 0) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
mod imp {
    pub(super) fn retain_freed_memory() -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn settings_apply_and_large_buffers_still_allocate() {
        assert!(super::retain_freed_memory());
        // a buffer far above the old mmap threshold still comes from the heap and is usable
        let mut v = vec![1u8; 256 << 20];
        v[(256 << 20) - 1] = 7;
        assert_eq!(v.iter().map(|&b| b as u64).sum::<u64>(), (256 << 20) + 6);
    }
}
