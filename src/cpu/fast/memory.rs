//! Large zeroed buffers whose pages are faulted in by the kernels that first write them.
//!
//! A 64×2048 frame touches ~650 MiB of tensors and packed weights. `vec![V16::zero(); n]` wrote
//! every byte on one thread before use, faulting in ~170,000 4 KiB pages serially, and a
//! single-scan `fidnet segment` pays that on its only frame. Memory from `calloc` (what a zeroed
//! `Vec<f32>` uses) is already zero from the operating system and left untouched, so the page faults
//! happen inside the parallel kernels instead, split across the threads, with no separate zeroing
//! pass. (Transparent huge pages were measured too: 3.6× fewer faults but 5× the system time here.)

use super::simd::V16;
use std::ops::{Deref, DerefMut};

/// `n` zero [`V16`]s, 64-byte aligned, in memory obtained zeroed from the allocator.
pub struct ZeroedBuf {
    raw: Vec<f32>,
    /// Floats skipped at the front of `raw` to reach a 64-byte boundary.
    skip: usize,
    n: usize,
}

impl ZeroedBuf {
    /// `n` zero vectors.
    pub fn new(n: usize) -> ZeroedBuf {
        // 15 spare floats cover any 4-byte-aligned start.
        let raw = vec![0.0f32; n * 16 + 15];
        let skip = raw.as_ptr().align_offset(std::mem::align_of::<V16>());
        assert!(skip < 16, "f32 buffer not 4-byte aligned");
        ZeroedBuf { raw, skip, n }
    }
}

impl Deref for ZeroedBuf {
    type Target = [V16];
    fn deref(&self) -> &[V16] {
        // SAFETY: raw[skip..] is 64-byte aligned and holds ≥ 16·n initialised floats; V16 is
        // repr(C) of 16 f32.
        unsafe {
            std::slice::from_raw_parts(self.raw.as_ptr().add(self.skip) as *const V16, self.n)
        }
    }
}

impl DerefMut for ZeroedBuf {
    fn deref_mut(&mut self) -> &mut [V16] {
        // SAFETY: as in `deref`, borrowed mutably through `self`.
        unsafe {
            std::slice::from_raw_parts_mut(self.raw.as_mut_ptr().add(self.skip) as *mut V16, self.n)
        }
    }
}

impl Clone for ZeroedBuf {
    fn clone(&self) -> ZeroedBuf {
        let mut c = ZeroedBuf::new(self.n);
        c.copy_from_slice(self);
        c
    }
}

impl std::fmt::Debug for ZeroedBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ZeroedBuf({} × V16)", self.n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_zero_aligned_and_sized() {
        for n in [0, 1, 1000, 300_000] {
            let mut v = ZeroedBuf::new(n);
            assert_eq!(v.len(), n);
            assert_eq!(v.as_ptr() as usize % 64, 0);
            assert!(v.iter().all(|x| *x == V16::zero()));
            if n > 0 {
                v[n - 1] = V16::splat(1.0);
                assert_eq!(v.clone()[n - 1], V16::splat(1.0));
            }
        }
    }
}
