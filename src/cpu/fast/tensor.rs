//! NHWC feature maps with channels padded to a multiple of 16 floats (one cache line, one zmm), and
//! the pool that recycles their memory across layers and frames.

use super::memory::ZeroedBuf;
use super::simd::{as_f32, bytemuck_f32, SendPtr};
use super::winograd::Nhwc;
use crate::cpu::FeatureMap;
use rayon::prelude::*;

/// A feature map `[h][w][cs]`; channels `channels..cs` are zero padding.
#[derive(Debug)]
pub struct Tensor {
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
    /// Real channels.
    pub channels: usize,
    /// Floats per pixel (a multiple of 16).
    pub cs: usize,
    /// At least `h·w·cs` floats (a pooled buffer may be longer).
    pub data: ZeroedBuf,
}

impl Tensor {
    /// The `h·w·cs` floats.
    pub fn as_slice(&self) -> &[f32] {
        &as_f32(&self.data)[..self.h * self.w * self.cs]
    }

    /// Raw view for the kernels.
    pub fn view(&mut self) -> Nhwc {
        Nhwc {
            p: bytemuck_f32(&mut self.data).as_mut_ptr(),
            h: self.h,
            w: self.w,
            cs: self.cs,
        }
    }

    /// Pointer to the first float.
    pub fn ptr(&self) -> *const f32 {
        self.data.as_ptr() as *const f32
    }

    /// Planar `[C][H][W]` copy of the real channels.
    pub fn to_planar(&self) -> FeatureMap {
        let (np, cs) = (self.h * self.w, self.cs);
        let src = self.as_slice();
        let mut data = vec![0.0f32; self.channels * np];
        data.par_chunks_mut(np).enumerate().for_each(|(c, plane)| {
            for (p, v) in plane.iter_mut().enumerate() {
                *v = src[p * cs + c];
            }
        });
        FeatureMap {
            channels: self.channels,
            height: self.h,
            width: self.w,
            data,
        }
    }
}

/// Free buffers kept for reuse: a layer's output usually takes the memory of a tensor that just
/// died, already faulted in, instead of fresh pages from the kernel (which cost a page fault per 4 KiB
/// on first touch, ~10 ms per 64 MiB).
#[derive(Debug, Default)]
pub struct Pool {
    free: std::sync::Mutex<Vec<ZeroedBuf>>,
}

impl Pool {
    /// A tensor of the given shape; contents unspecified (every user writes all of it).
    pub fn tensor(&self, h: usize, w: usize, channels: usize, cs: usize) -> Tensor {
        let n = (h * w * cs).div_ceil(16);
        let mut free = self.free.lock().expect("pool lock");
        // Best fit: the smallest free buffer that is large enough, and not over twice the size: a
        // quarter-resolution tensor in a full-resolution buffer would hold that buffer's pages from
        // the full-resolution tensors that come later (the head's), which then fault in fresh ones.
        let best = free
            .iter()
            .enumerate()
            .filter(|(_, b)| b.len() >= n && b.len() <= 2 * n)
            .min_by_key(|(_, b)| b.len())
            .map(|(i, _)| i);
        let data = match best {
            Some(i) => free.swap_remove(i),
            None => ZeroedBuf::new(n),
        };
        Tensor {
            h,
            w,
            channels,
            cs,
            data,
        }
    }

    /// Returns a tensor's memory.
    pub fn give(&self, t: Tensor) {
        self.free.lock().expect("pool lock").push(t.data);
    }

    /// Bytes held by free buffers.
    pub fn bytes(&self) -> usize {
        self.free
            .lock()
            .expect("pool lock")
            .iter()
            .map(|b| b.len() * 64)
            .sum()
    }
}

/// Planar `[c][h][w]` → NHWC with `cs` floats per pixel (padding zeroed).
pub fn from_planar(x: &[f32], c: usize, h: usize, w: usize, cs: usize, pool: &Pool) -> Tensor {
    let mut t = pool.tensor(h, w, c, cs);
    let np = h * w;
    let out = SendPtr(bytemuck_f32(&mut t.data).as_mut_ptr());
    (0..h).into_par_iter().for_each(|y| {
        for x0 in 0..w {
            let p = y * w + x0;
            for ch in 0..cs {
                let v = if ch < c { x[ch * np + p] } else { 0.0 };
                // SAFETY: pixel p (row y) is written by this task alone; p·cs + ch < h·w·cs.
                unsafe { *out.get().add(p * cs + ch) = v };
            }
        }
    });
    t
}
