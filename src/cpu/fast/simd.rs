//! A 16-lane f32 vector written as plain array code, and run-time CPU feature dispatch.
//!
//! The transforms (Winograd, upsampling, layout changes) are written once on [`V16`]; each hot entry
//! point is compiled three times, inside an `avx512f` function (where LLVM turns every `V16` operation
//! into one zmm instruction), an `avx2,fma` one (two ymm instructions) and as portable code, and
//! [`level`] picks one at run time: the widest this CPU runs, unless [`PATH_VAR`] or [`force_level`]
//! asks for a narrower one.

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

/// The vector instruction sets the fast kernels are compiled for, narrowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// Plain code for the baseline ISA (SSE2 on x86_64).
    Portable,
    /// AVX2 with FMA: 16 ymm registers (Zen 2/3, Haswell and later).
    Avx2,
    /// AVX-512F: 32 zmm registers.
    Avx512,
}

/// The environment variable that forces a narrower path (`portable`, `avx2` or `avx512`).
pub const PATH_VAR: &str = "FIDNET_CPU_PATH";

impl Level {
    /// Every level, narrowest first.
    pub const ALL: [Level; 3] = [Level::Portable, Level::Avx2, Level::Avx512];

    /// The spelling [`PATH_VAR`] takes.
    pub fn name(self) -> &'static str {
        match self {
            Level::Portable => "portable",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    /// Name for reports.
    pub fn describe(self) -> &'static str {
        match self {
            Level::Portable => "portable",
            Level::Avx2 => "AVX2+FMA",
            Level::Avx512 => "AVX-512",
        }
    }

    /// The level spelled `s` ([`Self::name`]).
    pub fn parse(s: &str) -> Option<Level> {
        Level::ALL.into_iter().find(|l| l.name() == s)
    }

    /// Whether this CPU runs the level's instructions.
    pub fn supported(self) -> bool {
        self.lacks().is_none()
    }

    /// The CPU features the level needs and this CPU lacks (`None` when it has them all).
    pub fn lacks(self) -> Option<&'static str> {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            match self {
                Level::Portable => None,
                Level::Avx2 if !(has!("avx2") && has!("fma")) => Some("AVX2 and FMA"),
                Level::Avx2 => None,
                Level::Avx512 if !(has!("avx512f") && has!("avx2") && has!("fma")) => {
                    Some("AVX-512F")
                }
                Level::Avx512 => None,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        match self {
            Level::Portable => None,
            Level::Avx2 => Some("AVX2 and FMA (not an x86_64 CPU)"),
            Level::Avx512 => Some("AVX-512F (not an x86_64 CPU)"),
        }
    }

    /// The widest level this CPU runs.
    pub fn best() -> Level {
        *Level::ALL
            .iter()
            .rev()
            .find(|l| l.supported())
            .unwrap_or(&Level::Portable)
    }

    fn from_u8(v: u8) -> Option<Level> {
        Level::ALL.get(v as usize).copied()
    }
}

/// What [`PATH_VAR`] held when it was read.
#[derive(Clone, Debug)]
enum Asked {
    Unset,
    Level(Level),
    /// Not the name of a level.
    Unknown(String),
    /// A level this CPU cannot run, and the features it lacks.
    Lacking(String, &'static str),
}

/// The level [`PATH_VAR`] asks for (`Ok(None)` when it is unset), checked against this CPU; read once.
pub fn requested() -> crate::error::Result<Option<Level>> {
    static ASKED: std::sync::OnceLock<Asked> = std::sync::OnceLock::new();
    let asked = ASKED.get_or_init(|| {
        let Ok(v) = std::env::var(PATH_VAR) else {
            return Asked::Unset;
        };
        match Level::parse(v.trim()) {
            None => Asked::Unknown(v),
            Some(l) => match l.lacks() {
                Some(f) => Asked::Lacking(v, f),
                None => Asked::Level(l),
            },
        }
    });
    match asked {
        Asked::Unset => Ok(None),
        Asked::Level(l) => Ok(Some(*l)),
        Asked::Unknown(v) => Err(crate::error::Error::InvalidSetting(format!(
            "{PATH_VAR}={v:?}: expected one of portable, avx2, avx512"
        ))),
        Asked::Lacking(v, f) => Err(crate::error::Error::MissingFeature {
            adapter: "this CPU".into(),
            feature: (*f).into(),
            needed_for: format!("{PATH_VAR}={v}"),
        }),
    }
}

/// The level the kernels run at: forced by [`force_level`], else asked for by [`PATH_VAR`], else the
/// widest this CPU has. An invalid [`PATH_VAR`] is reported by [`requested`] (every executor
/// checks it when it is prepared); here it falls back to the widest level, never to one the CPU
/// lacks.
#[inline]
pub fn level() -> Level {
    match Level::from_u8(ACTIVE.load(std::sync::atomic::Ordering::Relaxed)) {
        Some(l) => l,
        None => {
            let l = requested().ok().flatten().unwrap_or_else(Level::best);
            ACTIVE.store(l as u8, std::sync::atomic::Ordering::Relaxed);
            l
        }
    }
}

/// The level in force (see [`level`]), or [`UNSET`] before the first use.
static ACTIVE: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(UNSET);
const UNSET: u8 = u8::MAX;

/// Forces the kernels of the whole process onto `l` (to test and time a narrower path on a wider
/// CPU); `None` returns to [`PATH_VAR`] or the widest level. A level this CPU cannot run is an
/// error and changes nothing.
pub fn force_level(l: Option<Level>) -> crate::error::Result<()> {
    if let Some(f) = l.and_then(Level::lacks) {
        return Err(crate::error::Error::MissingFeature {
            adapter: "this CPU".into(),
            feature: f.into(),
            needed_for: format!("the {} CPU kernels", l.map_or("", Level::name)),
        });
    }
    ACTIVE.store(
        l.map_or(UNSET, |l| l as u8),
        std::sync::atomic::Ordering::Relaxed,
    );
    Ok(())
}

/// Defines `pub fn $name(args)` that runs `$body` compiled for AVX-512, for AVX2 + FMA or as
/// portable code, by [`level`] (the body is written once; LLVM lowers each [`V16`] operation to one
/// zmm instruction or two ymm ones).
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis unsafe fn $name:ident($($a:ident: $t:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        $vis unsafe fn $name($($a: $t),*) {
            #[inline(always)]
            unsafe fn body($($a: $t),*) $body
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx2,fma")]
            unsafe fn wide($($a: $t),*) { body($($a),*) }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2($($a: $t),*) { body($($a),*) }
            #[cfg(target_arch = "x86_64")]
            match $crate::cpu::fast::simd::level() {
                $crate::cpu::fast::simd::Level::Avx512 => return wide($($a),*),
                $crate::cpu::fast::simd::Level::Avx2 => return avx2($($a),*),
                $crate::cpu::fast::simd::Level::Portable => {}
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
