//! A 16-lane f32 vector written as plain array code, and run-time CPU feature dispatch.
//!
//! The transforms (Winograd, upsampling, layout changes) are written once on [`V16`]; each hot entry
//! point is compiled twice, inside an `avx512f` function (where LLVM turns every `V16` operation
//! into one zmm instruction) and as portable code, and [`avx512`] picks one at run time.

use std::ops::{Add, Mul, Sub};

/// Sixteen f32 lanes: one AVX-512 register, one 64-byte cache line.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub struct V16(pub [f32; 16]);

impl V16 {
    /// All lanes zero.
    #[inline(always)]
    pub fn zero() -> V16 {
        V16([0.0; 16])
    }

    /// All lanes `v`.
    #[inline(always)]
    pub fn splat(v: f32) -> V16 {
        V16([v; 16])
    }

    /// Loads 16 floats from `p`.
    ///
    /// # Safety
    /// `p..p+16` must be readable.
    #[inline(always)]
    pub unsafe fn load(p: *const f32) -> V16 {
        V16(std::ptr::read_unaligned(p as *const [f32; 16]))
    }

    /// Stores 16 floats at `p`.
    ///
    /// # Safety
    /// `p..p+16` must be writable.
    #[inline(always)]
    pub unsafe fn store(self, p: *mut f32) {
        std::ptr::write_unaligned(p as *mut [f32; 16], self.0)
    }

    /// LeakyReLU with `slope` < 1: `max(x, slope·x)` equals `x < 0 ? slope·x : x` for finite x.
    #[inline(always)]
    pub fn leaky(self, slope: f32) -> V16 {
        let mut o = self;
        for v in &mut o.0 {
            *v = v.max(*v * slope);
        }
        o
    }
}

impl Add for V16 {
    type Output = V16;
    #[inline(always)]
    fn add(self, b: V16) -> V16 {
        let mut o = self;
        for (x, y) in o.0.iter_mut().zip(b.0) {
            *x += y;
        }
        o
    }
}

impl Sub for V16 {
    type Output = V16;
    #[inline(always)]
    fn sub(self, b: V16) -> V16 {
        let mut o = self;
        for (x, y) in o.0.iter_mut().zip(b.0) {
            *x -= y;
        }
        o
    }
}

impl Mul<f32> for V16 {
    type Output = V16;
    #[inline(always)]
    fn mul(self, s: f32) -> V16 {
        let mut o = self;
        for x in &mut o.0 {
            *x *= s;
        }
        o
    }
}

/// Whether this CPU runs AVX-512F (checked once; `is_x86_feature_detected!` caches it).
#[inline]
pub fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f") && !force_portable()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

static PORTABLE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Forces the portable kernels on or off (to test and time the fallback on an AVX-512 machine).
pub fn force_portable_kernels(on: bool) {
    PORTABLE.store(on, std::sync::atomic::Ordering::Relaxed);
}

fn force_portable() -> bool {
    PORTABLE.load(std::sync::atomic::Ordering::Relaxed)
}

/// Defines `pub fn $name(args)` that runs `$body` compiled for AVX-512 when the CPU has it and as
/// portable code otherwise (the body is written once).
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis unsafe fn $name:ident($($a:ident: $t:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        $vis unsafe fn $name($($a: $t),*) {
            #[inline(always)]
            unsafe fn body($($a: $t),*) $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx2,fma")]
            unsafe fn fast($($a: $t),*) { body($($a),*) }
            #[cfg(target_arch = "x86_64")]
            if $crate::cpu::fast::simd::avx512() {
                return fast($($a),*);
            }
            body($($a),*)
        }
    };
}
pub(crate) use multiversion;

/// A raw pointer that parallel tasks share to write disjoint parts of one buffer.
#[derive(Clone, Copy, Debug)]
pub struct SendPtr(pub *mut f32);
// SAFETY: every user writes a disjoint set of elements (documented at each use).
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper).
    #[inline(always)]
    pub fn get(&self) -> *mut f32 {
        self.0
    }
}

/// A read-only raw pointer shared by parallel tasks.
#[derive(Clone, Copy, Debug)]
pub struct SendConst(pub *const f32);
// SAFETY: only read while no task writes the same elements.
unsafe impl Send for SendConst {}
unsafe impl Sync for SendConst {}

impl SendConst {
    /// The pointer.
    #[inline(always)]
    pub fn get(&self) -> *const f32 {
        self.0
    }
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Vec<V16>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `f` on this thread's scratch buffer of at least `floats` floats (64-byte aligned, contents
/// unspecified). It is kept between calls, so tiles reuse the same warm, already faulted-in memory.
pub fn with_scratch<R>(floats: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        let n = floats.div_ceil(16);
        if s.len() < n {
            s.resize(n, V16::zero());
        }
        let flat: &mut [f32] = bytemuck_f32(&mut s[..n]);
        f(flat)
    })
}

/// `[V16]` viewed as `[f32]`.
pub fn bytemuck_f32(v: &mut [V16]) -> &mut [f32] {
    // SAFETY: V16 is repr(C) of 16 f32 with no padding (size 64 = 16·4).
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr() as *mut f32, v.len() * 16) }
}

/// `[V16]` viewed as `[f32]` (shared).
pub fn as_f32(v: &[V16]) -> &[f32] {
    // SAFETY: as in `bytemuck_f32`.
    unsafe { std::slice::from_raw_parts(v.as_ptr() as *const f32, v.len() * 16) }
}
