//! The allocator setting a training process wants.
//!
//! A step's tape is hundreds of tensors, most over glibc's mmap threshold (32 MiB at most), and
//! glibc hands each such block back to the system when it is freed, so every step faults its whole
//! tape in again: perf put a fifth of a 64×2048 step in page faults. [`keep_freed_memory`] makes
//! malloc keep freed memory for the next step instead.

/// Tells glibc's malloc to serve large blocks from its heap and never to trim it, so that a step
/// reuses the pages of the one before. Process-wide: `fidnet train` calls it at start; an
/// application that trains in its own process may call it too. A no-op off glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes the allocator's thresholds; it is safe to call at any time.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}
