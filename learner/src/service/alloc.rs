//! Keep freed memory in the process instead of handing it back to the OS (glibc only).
//!
//! burn-flex allocates a fresh buffer for nearly every tensor operation. With glibc's default
//! policy, buffers of a few hundred KiB (a `[400, 512]` activation is 800 KiB) are served by
//! `mmap` or trimmed back to the OS when freed, so the next step page-faults and zeroes them
//! again. Measured in `cargo bench -p learner --bench acr_update` on the 2-core machine: the
//! `[400,128]×[128,384]` GEMM went from about 45 to about 100 GFLOP/s and the ACR encoder +
//! model step from about 15.8 to about 14 ms of CPU time when the memory is kept.
//!
//! This is process-wide: call [`retain_freed_memory`] once at the start of `main` of a binary
//! that trains (the learner, benchmarks). It is not called by the pure modules themselves.

/// Sets glibc's `M_MMAP_THRESHOLD` to 32 MiB (its maximum; buffers below it come from the heap),
/// `M_TRIM_THRESHOLD` to `i32::MAX` (never trim the heap top) and `M_TOP_PAD` to 64 MiB.
/// Returns whether all three were accepted; on other C libraries it does nothing and returns
/// `false`.
pub fn retain_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_TOP_PAD: i32 = -2;
        const M_MMAP_THRESHOLD: i32 = -3;
        unsafe extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        // SAFETY: mallopt only changes allocator tunables; it is safe to call at any time.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 * 1024 * 1024) == 1
                && mallopt(M_TRIM_THRESHOLD, i32::MAX) == 1
                && mallopt(M_TOP_PAD, 64 * 1024 * 1024) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
