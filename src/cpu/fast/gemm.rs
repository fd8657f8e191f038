//! The GEMM under every fast layer: `C[m × n] = Σ_s A_s[m × k_s] · B_s[k_s × n]`, then a fused
//! epilogue (bias, an addend such as the residual, LeakyReLU) applied to each register block before it
//! is stored. A is row-major activations (pixels × channels, any row stride), B weights pre-packed at
//! load into panels of [`NR`] output channels, `[k][NR]` each, so the microkernel reads them in order.
//!
//! The microkernel keeps an `MR × NR` block of C in registers over the whole K (K ≤ a few thousand:
//! A's rows stay in L1/L2 for one tile, the B panel in L2), so C is written once, already finished.
//! An AVX-512 kernel (12 × 32 blocks), an AVX2 + FMA one (6 × 16: half a panel) and a portable one
//! (`std::arch`, chosen at run time by [`level`]) share the driver.

use super::bf16::{self, Bf16Kernel, Bf16Panels, Bf16Seg};
use super::epilogue::Placed;
#[cfg(target_arch = "x86_64")]
use super::epilogue::{epilogue_avx2, epilogue_avx512, MR_AVX2, NR_AVX2};
/// Re-exported so that callers of [`gemm`] name one module.
pub use super::epilogue::{Epilogue, MR, NR};
use super::memory::ZeroedBuf;
use super::simd::{level, Level, V16};

/// `n` rounded up to a whole number of panels.
pub fn pad_n(n: usize) -> usize {
    n.div_ceil(NR) * NR
}

/// Weights packed for the microkernel: `n / NR` panels, each `[k][NR]`.
#[derive(Clone)]
pub struct PackedB {
    /// Rows (the reduction length).
    pub k: usize,
    /// Columns, a multiple of [`NR`].
    pub n: usize,
    data: ZeroedBuf,
    /// The same weights in bf16 pairs, once [`Self::to_bf16`] has replaced the f32 panels.
    bf16: Option<Bf16Panels>,
}

impl PackedB {
    /// Packs `w(k, n)` (the weight of input row k for output column n) for `k` rows and `n` columns;
    /// columns beyond `n` up to the next panel are zero.
    pub fn new(k: usize, n: usize, w: impl Fn(usize, usize) -> f32) -> PackedB {
        let np = pad_n(n);
        let mut data = ZeroedBuf::new(k * np / 16);
        let flat = super::simd::bytemuck_f32(&mut data);
        for j in 0..np / NR {
            for kk in 0..k {
                for c in 0..NR {
                    let col = j * NR + c;
                    if col < n {
                        flat[(j * k + kk) * NR + c] = w(kk, col);
                    }
                }
            }
        }
        PackedB {
            k,
            n: np,
            data,
            bf16: None,
        }
    }

    /// Zeros of `k` rows and `n` columns (padded to whole panels), to be filled with [`Self::at`].
    pub fn zeroed(k: usize, n: usize) -> PackedB {
        let np = pad_n(n);
        PackedB {
            k,
            n: np,
            data: ZeroedBuf::new(k * np / 16),
            bf16: None,
        }
    }

    /// Replaces the f32 panels by bf16 ones for `kernel` (after which [`gemm`] runs in bf16).
    pub fn to_bf16(&mut self, kernel: Bf16Kernel) {
        let f32s = super::simd::as_f32(&self.data);
        let panels = Bf16Panels::new(kernel, self.k, self.n, |k, col| f32s[self.at(k, col)]);
        self.bf16 = Some(panels);
        self.data = ZeroedBuf::new(0);
    }

    /// The bf16 panels, when the weights are bf16.
    pub fn bf16(&self) -> Option<&Bf16Panels> {
        self.bf16.as_ref()
    }

    /// Offset of element (row `k`, column `col`) from [`Self::base`].
    #[inline(always)]
    pub fn at(&self, k: usize, col: usize) -> usize {
        ((col / NR) * self.k + k) * NR + col % NR
    }

    /// First float, for filling in place (with [`Self::at`]).
    pub fn base(&mut self) -> *mut f32 {
        self.data.as_mut_ptr() as *mut f32
    }

    /// Panel `j`.
    #[inline(always)]
    fn panel(&self, j: usize) -> *const f32 {
        // SAFETY: j < n / NR at every call; the panel lies inside `data`.
        unsafe { (self.data.as_ptr() as *const f32).add(j * self.k * NR) }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * 64 + self.bf16.as_ref().map_or(0, |b| b.bytes())
    }
}

/// One K segment: row `r` of A starts at `a + r·lda`; B is the packed weight slice for it.
#[derive(Clone, Copy)]
pub struct Seg<'a> {
    /// First row of A.
    pub a: *const f32,
    /// Row stride of A in floats.
    pub lda: usize,
    /// Packed weights (`b.k` columns of A are read).
    pub b: &'a PackedB,
}

/// `C[m × n] = epilogue(Σ_s A_s · B_s)` with C's rows `ldc` floats apart. All segments must share
/// one `n`.
///
/// Each microkernel call reduces one segment (one K loop, so the accumulators stay in registers);
/// the segments after the first resume from the partial sums in C, still in L1, and only the last
/// one applies the epilogue.
///
/// # Safety
/// Every A row `r < m` of each segment must be readable for `b.k` floats, C writable for `m` rows of
/// `n` floats, and the epilogue's pointers valid for the same block.
pub unsafe fn gemm(m: usize, segs: &[Seg], c: *mut f32, ldc: usize, epi: &Epilogue) {
    let n = segs[0].b.n;
    debug_assert!(segs.iter().all(|s| s.b.n == n));
    if segs[0].b.bf16.is_some() {
        return bf16_gemm(m, segs, c, ldc, epi);
    }
    let micro = Micro::of(level());
    for j in 0..n / NR {
        for c0 in (0..NR).step_by(micro.cols) {
            let col = j * NR + c0;
            let mut r0 = 0;
            while r0 < m {
                let rows = micro.rows.min(m - r0);
                for (si, s) in segs.iter().enumerate() {
                    let call = Call {
                        a: s.a.add(r0 * s.lda),
                        lda: s.lda,
                        b: s.b.panel(j).add(c0),
                        k: s.b.k,
                        c: c.add(r0 * ldc + col),
                        ldc,
                        resume: si > 0,
                    };
                    let last = si + 1 == segs.len();
                    let epi = last.then_some(Placed { e: epi, r0, col });
                    (micro.run)(rows, &call, epi.as_ref());
                }
                r0 += rows;
            }
        }
    }
}

/// `C[m × n] (+)= A[m × k] · B` for B given as `n / NR` contiguous panels `[k][NR]` at `b` (a
/// panel packed per call, e.g. from activations, rather than a [`PackedB`]); with `accumulate` the
/// products are added to C, else they replace it. No epilogue.
///
/// # Safety
/// Every A row `r < m` (at `a + r·lda`) must be readable for `k` floats, `b` for `n·k` floats, and
/// C writable for `m` rows of `n` floats (`ldc` apart); `n` must be a multiple of [`NR`].
pub unsafe fn gemm_panels(
    m: usize,
    (a, lda): (*const f32, usize),
    b: *const f32,
    (k, n): (usize, usize),
    (c, ldc): (*mut f32, usize),
    accumulate: bool,
) {
    debug_assert_eq!(n % NR, 0);
    let micro = Micro::of(level());
    for j in 0..n / NR {
        for c0 in (0..NR).step_by(micro.cols) {
            let mut r0 = 0;
            while r0 < m {
                let rows = micro.rows.min(m - r0);
                let call = Call {
                    a: a.add(r0 * lda),
                    lda,
                    b: b.add(j * k * NR + c0),
                    k,
                    c: c.add(r0 * ldc + j * NR + c0),
                    ldc,
                    resume: accumulate,
                };
                (micro.run)(rows, &call, None);
                r0 += rows;
            }
        }
    }
}

/// Hands the segments to [`bf16::gemm`] as its own segments (A and the bf16 panels).
unsafe fn bf16_gemm(m: usize, segs: &[Seg], c: *mut f32, ldc: usize, epi: &Epilogue) {
    let segs: Vec<Bf16Seg> = segs
        .iter()
        .map(|s| Bf16Seg {
            a: s.a,
            lda: s.lda,
            k: s.b.k,
            b: s.b
                .bf16
                .as_ref()
                .expect("every segment of a bf16 GEMM is bf16"),
        })
        .collect();
    bf16::gemm(m, &segs, c, ldc, epi)
}

/// One microkernel call: `C[R × cols] (+)= A[R × k] · B[k × cols]`, B's rows [`NR`] floats apart
/// (a panel, or the second half of one).
struct Call {
    a: *const f32,
    lda: usize,
    b: *const f32,
    k: usize,
    c: *mut f32,
    ldc: usize,
    /// Start from the partial sums in C instead of zero.
    resume: bool,
}

/// The microkernel of one [`Level`]: the block of C one call computes, and the call.
struct Micro {
    /// Rows of C (at most).
    rows: usize,
    /// Columns of C: a whole panel, or half of one.
    cols: usize,
    /// Runs a call of `rows` rows (≤ `self.rows`), with the epilogue when given.
    run: unsafe fn(usize, &Call, Option<&Placed>),
}

impl Micro {
    fn of(level: Level) -> Micro {
        match level {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => Micro {
                rows: MR,
                cols: NR,
                run: avx512_dispatch,
            },
            // 16 ymm hold a 6 × 16 block (two FMA pipes, five-cycle latency: 12 independent
            // accumulators keep both busy); a 3 × 32 block also fits but streams twice the B
            // bytes per FMA from L2, which the 64 KiB panels of K = 512 layers do not fit in L1.
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => Micro {
                rows: MR_AVX2,
                cols: NR_AVX2,
                run: avx2_dispatch,
            },
            _ => Micro {
                rows: MR,
                cols: NR,
                run: portable_dispatch,
            },
        }
    }
}

macro_rules! by_rows {
    ($rows:expr, $f:ident, $($arg:expr),*) => {
        match $rows {
            1 => $f::<1>($($arg),*), 2 => $f::<2>($($arg),*), 3 => $f::<3>($($arg),*),
            4 => $f::<4>($($arg),*), 5 => $f::<5>($($arg),*), 6 => $f::<6>($($arg),*),
            7 => $f::<7>($($arg),*), 8 => $f::<8>($($arg),*), 9 => $f::<9>($($arg),*),
            10 => $f::<10>($($arg),*), 11 => $f::<11>($($arg),*), _ => $f::<12>($($arg),*),
        }
    };
}

#[cfg(target_arch = "x86_64")]
unsafe fn avx512_dispatch(rows: usize, call: &Call, epi: Option<&Placed>) {
    by_rows!(rows, kernel_avx512, call, epi)
}

#[cfg(target_arch = "x86_64")]
unsafe fn avx2_dispatch(rows: usize, call: &Call, epi: Option<&Placed>) {
    match rows {
        1 => kernel_avx2::<1>(call, epi),
        2 => kernel_avx2::<2>(call, epi),
        3 => kernel_avx2::<3>(call, epi),
        4 => kernel_avx2::<4>(call, epi),
        5 => kernel_avx2::<5>(call, epi),
        _ => kernel_avx2::<6>(call, epi),
    }
}

unsafe fn portable_dispatch(rows: usize, call: &Call, epi: Option<&Placed>) {
    by_rows!(rows, kernel_portable, call, epi)
}

/// The AVX2 + FMA microkernel: `R` rows × 16 columns accumulated in 2R ymm registers over one K
/// loop, A broadcast from memory, half a B panel streamed in order (one cache line per K step).
/// It sums the same products in the same order as the AVX-512 kernel (one FMA per product, K
/// ascending), so the two paths give the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn kernel_avx2<const R: usize>(call: &Call, epi: Option<&Placed>) {
    use std::arch::x86_64::*;
    let (a, lda, c, ldc) = (call.a, call.lda, call.c, call.ldc);
    let mut acc = [[_mm256_setzero_ps(); 2]; R];
    if call.resume {
        for (r, acc) in acc.iter_mut().enumerate() {
            acc[0] = _mm256_loadu_ps(c.add(r * ldc));
            acc[1] = _mm256_loadu_ps(c.add(r * ldc + 8));
        }
    }
    let mut b = call.b;
    for kk in 0..call.k {
        // As in the AVX-512 kernel: the first row block of a tile finds the panel in L3.
        _mm_prefetch::<_MM_HINT_T0>(b.add(8 * NR) as *const i8);
        let b0 = _mm256_loadu_ps(b);
        let b1 = _mm256_loadu_ps(b.add(8));
        for (r, acc) in acc.iter_mut().enumerate() {
            let av = _mm256_broadcast_ss(&*a.add(r * lda + kk));
            acc[0] = _mm256_fmadd_ps(av, b0, acc[0]);
            acc[1] = _mm256_fmadd_ps(av, b1, acc[1]);
        }
        b = b.add(NR);
    }
    for (r, acc) in acc.iter().enumerate() {
        _mm256_storeu_ps(c.add(r * ldc), acc[0]);
        _mm256_storeu_ps(c.add(r * ldc + 8), acc[1]);
    }
    if let Some(p) = epi {
        epilogue_avx2(R, c, ldc, p);
    }
}

/// The AVX-512 microkernel: `R` rows × 32 columns accumulated in 2R zmm registers over one K loop,
/// A broadcast from memory, the B panel streamed in order.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn kernel_avx512<const R: usize>(call: &Call, epi: Option<&Placed>) {
    use std::arch::x86_64::*;
    let (a, lda, c, ldc) = (call.a, call.lda, call.c, call.ldc);
    let mut acc = [[_mm512_setzero_ps(); 2]; R];
    if call.resume {
        for (r, acc) in acc.iter_mut().enumerate() {
            acc[0] = _mm512_loadu_ps(c.add(r * ldc));
            acc[1] = _mm512_loadu_ps(c.add(r * ldc + 16));
        }
    }
    let mut b = call.b;
    for kk in 0..call.k {
        // The B panel is read once per row block; the first block of a tile finds it in L3, so
        // fetch 8 rows (1 KiB) ahead.
        _mm_prefetch::<_MM_HINT_T0>(b.add(8 * NR) as *const i8);
        _mm_prefetch::<_MM_HINT_T0>(b.add(8 * NR + 16) as *const i8);
        let b0 = _mm512_loadu_ps(b);
        let b1 = _mm512_loadu_ps(b.add(16));
        for (r, acc) in acc.iter_mut().enumerate() {
            let av = _mm512_set1_ps(*a.add(r * lda + kk));
            acc[0] = _mm512_fmadd_ps(av, b0, acc[0]);
            acc[1] = _mm512_fmadd_ps(av, b1, acc[1]);
        }
        b = b.add(NR);
    }
    // Store the raw sums first: a plain, fully unrolled store loop keeps `acc` in registers
    // during the K loop (an epilogue reading `acc` by index made LLVM mirror it on the stack).
    for (r, acc) in acc.iter().enumerate() {
        _mm512_storeu_ps(c.add(r * ldc), acc[0]);
        _mm512_storeu_ps(c.add(r * ldc + 16), acc[1]);
    }
    if let Some(p) = epi {
        epilogue_avx512(R, c, ldc, p);
    }
}

/// The portable microkernel: the same blocking on [`V16`] (LLVM vectorises it for the baseline ISA).
unsafe fn kernel_portable<const R: usize>(call: &Call, epi: Option<&Placed>) {
    let (a, lda, c, ldc) = (call.a, call.lda, call.c, call.ldc);
    let mut acc = [[V16::zero(); 2]; R];
    if call.resume {
        for (r, acc) in acc.iter_mut().enumerate() {
            acc[0] = V16::load(c.add(r * ldc));
            acc[1] = V16::load(c.add(r * ldc + 16));
        }
    }
    let mut b = call.b;
    for kk in 0..call.k {
        let b0 = V16::load(b);
        let b1 = V16::load(b.add(16));
        for (r, acc) in acc.iter_mut().enumerate() {
            let av = *a.add(r * lda + kk);
            acc[0] = acc[0] + b0 * av;
            acc[1] = acc[1] + b1 * av;
        }
        b = b.add(NR);
    }
    for (r, acc) in acc.iter().enumerate() {
        acc[0].store(c.add(r * ldc));
        acc[1].store(c.add(r * ldc + 16));
    }
    let Some(p) = epi else { return };
    for r in 0..R {
        for h in 0..2 {
            let col = p.col + 16 * h;
            let at = c.add(r * ldc + 16 * h);
            let mut v = V16::load(at);
            if let Some(bias) = p.e.bias {
                v = v + V16::load(bias.add(col));
            }
            if let Some((add, ld)) = p.e.addend {
                v = v + V16::load(add.add((p.r0 + r) * ld + col));
            }
            if let Some(slope) = p.e.leaky {
                v = v.leaky(slope);
            }
            v.store(at);
        }
    }
}
