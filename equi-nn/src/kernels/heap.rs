//! The process heap's policy for the CPU backends' tensor buffers.
//!
//! burn allocates and frees tensors at every operation. glibc's `malloc` serves large blocks
//! with fresh `mmap`ed pages and gives freed memory at the top of the heap back to the system,
//! so the next tensor of the same size comes back as new pages: a zeroing page fault per 4 KiB
//! on first touch, every layer, every step. At the paper-size U-Net that is half of a batch-1
//! chunk's time. [`keep_freed_memory`] keeps freed memory in the heap for the next tensor
//! instead. It sets process-wide allocator state, so the library leaves the call to the
//! program: `mimicgen_policy` and the benchmarks make it first thing.

/// Serves every allocation from the heap and keeps freed memory there for reuse (glibc's
/// `M_MMAP_THRESHOLD` and `M_TRIM_THRESHOLD` at their maximum). The resident set stays at its
/// peak rather than shrinking after a large tensor is freed. On threads other than the main
/// one glibc still maps blocks above its 64 MiB arena size afresh. Returns whether the
/// allocator took the settings: false off glibc, where it does nothing.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes glibc's thresholds; it is safe to call at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, libc::c_int::MAX) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bytes glibc holds in `mmap`ed blocks (0 off glibc).
    fn mapped() -> usize {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: mallinfo2 only reads the allocator's statistics.
        return unsafe { libc::mallinfo2() }.hblkhd;
        #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
        0
    }

    #[test]
    fn a_large_tensor_buffer_comes_from_the_heap() {
        let taken = keep_freed_memory();
        assert_eq!(taken, cfg!(all(target_os = "linux", target_env = "gnu")));
        // 40 MiB, above glibc's default mmap threshold (at most 32 MiB) and below the 64 MiB
        // of a thread's arena (tests run on threads): with the setting it is not mapped on its
        // own, and it holds what is written to it.
        let before = mapped();
        let v = vec![7.0f32; 10 << 20];
        assert!(mapped() < before + (32 << 20), "{} bytes mapped, {} before", mapped(), before);
        assert!(v.iter().step_by(1024).all(|&x| x == 7.0));
    }
}
