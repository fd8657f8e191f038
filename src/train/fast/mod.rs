//! The fast path of the training's f32 steps, twins of the plain references beside it: the
//! convolution's forward and both gradients as GEMMs on the fast executor's microkernel
//! ([`conv`]; the 3×3 stride-1 forward and data gradient as Winograd F(2×2, 3×3), [`winograd`]), and the train-mode BatchNorm, LeakyReLU, the residual add and the upsample over
//! rayon with sums in f64 lanes ([`elementwise`]). [`crate::train::network`] picks them per tape
//! ([`Kernels`]); `tests/train_fast.rs` holds each to its reference.

pub mod conv;
pub mod elementwise;
pub mod gemm;
pub mod ops;
pub mod planes;
pub mod winograd;

use std::any::TypeId;

use crate::train::float::Float;

/// Which implementation of the training's steps a tape runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Kernels {
    /// The plain references (`train::conv`, `train::batchnorm`, …), in any [`Float`].
    Reference,
    /// The GEMM convolutions and parallel element-wise steps of [`crate::train::fast`] for f32
    /// tensors. They exist in f32 only: an f64 tape (the finite-difference checks) runs the
    /// references whichever is asked.
    #[default]
    Fast,
}

impl Kernels {
    /// Whether tensors of `T` take the fast path under this choice.
    pub fn fast_for<T: Float>(self) -> bool {
        self == Kernels::Fast && TypeId::of::<T>() == TypeId::of::<f32>()
    }
}

/// `v` as f32 values, when `T` is f32.
pub fn as_f32<T: Float>(v: &[T]) -> Option<&[f32]> {
    (TypeId::of::<T>() == TypeId::of::<f32>())
        // SAFETY: T is f32, so the slice is one of f32 values.
        .then(|| unsafe { std::slice::from_raw_parts(v.as_ptr() as *const f32, v.len()) })
}

/// `v` as f32 values, when `T` is f32 (mutable).
pub fn as_f32_mut<T: Float>(v: &mut [T]) -> Option<&mut [f32]> {
    (TypeId::of::<T>() == TypeId::of::<f32>())
        // SAFETY: T is f32, so the slice is one of f32 values.
        .then(|| unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr() as *mut f32, v.len()) })
}

/// An f32 vector as `Vec<T>` when `T` is f32.
///
/// # Panics
/// When `T` is not f32 (callers ask [`Kernels::fast_for`] first).
pub fn from_f32<T: Float>(v: Vec<f32>) -> Vec<T> {
    let any: Box<dyn std::any::Any> = Box::new(v);
    *any.downcast::<Vec<T>>()
        .expect("the fast path runs only for f32 tensors")
}

/// `Σ f(v)` over `v` in 16 f64 lanes (vectorised; more accurate than one running f32 sum).
#[inline]
pub fn lane_sum(v: &[f32], f: impl Fn(f32) -> f64) -> f64 {
    let mut lanes = [0.0f64; 16];
    let mut chunks = v.chunks_exact(16);
    for c in &mut chunks {
        for (l, &x) in lanes.iter_mut().zip(c) {
            *l += f(x);
        }
    }
    let tail: f64 = chunks.remainder().iter().map(|&x| f(x)).sum();
    lanes.iter().sum::<f64>() + tail
}
