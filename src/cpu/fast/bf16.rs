//! The reduced-precision GEMM: bf16 inputs and weights, f32 accumulation, the f32 epilogue.
//!
//! Two kernels, chosen by the caller (never silently), each only where the CPU has it:
//! - [`Bf16Kernel::Amx`]: Intel AMX tiles (`tdpbf16ps`: a 16×16 f32 tile += 16×32 · 32×16 bf16 in one
//!   instruction), written with `asm!` because the AMX intrinsics are not stable;
//! - [`Bf16Kernel::Avx512Bf16`]: `vdpbf16ps` (16 lanes × a pair of products) in the f32 kernel's
//!   12×32 register blocking.
//!
//! Both read the same weight layout, packed once at load: per panel of [`NR`] output channels,
//! `[k/2][NR]` 32-bit words, each the bf16 pair (row 2p in the low half, 2p+1 in the high half) —
//! AVX512-BF16's pair layout and AMX's "VNNI" B-tile rows alike. K is padded with zero rows to a
//! multiple of 32 (one AMX tile depth). Activations are rounded to bf16 (to nearest even) when a
//! GEMM call copies its A rows into a per-thread panel of the same pair layout.

use std::sync::OnceLock;

#[cfg(target_arch = "x86_64")]
use super::epilogue::epilogue_from_avx512;
use super::epilogue::{Epilogue, Placed, MR, NR};
use super::simd::V16;

/// K values per AMX tile step (64 bytes of bf16); weights and activations are padded to it.
pub const K_STEP: usize = 32;

/// Which bf16 matrix kernel runs the GEMMs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bf16Kernel {
    /// AMX-BF16 tiles.
    Amx,
    /// AVX512-BF16 `vdpbf16ps`.
    Avx512Bf16,
}

impl Bf16Kernel {
    /// Whether this CPU (and, for AMX, the OS) can run it, and the AVX-512 path is in force (its
    /// transforms are AVX-512 code: a narrower forced path has no bf16 kernel).
    pub fn available(self) -> bool {
        if super::simd::level() != super::simd::Level::Avx512 {
            return false;
        }
        match self {
            Bf16Kernel::Amx => amx_ready(),
            Bf16Kernel::Avx512Bf16 => avx512_bf16(),
        }
    }

    /// The fastest kernel this CPU has (AMX, then AVX512-BF16), or `None`.
    pub fn best() -> Option<Bf16Kernel> {
        [Bf16Kernel::Amx, Bf16Kernel::Avx512Bf16]
            .into_iter()
            .find(|k| k.available())
    }

    /// Name for reports.
    pub fn name(self) -> &'static str {
        match self {
            Bf16Kernel::Amx => "AMX-BF16",
            Bf16Kernel::Avx512Bf16 => "AVX512-BF16",
        }
    }
}

fn avx512_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
            && std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// AMX-TILE and AMX-BF16 in CPUID, and the kernel's permission to use the tile state (Linux grants
/// it per process on request; without it the first tile instruction faults). Asked once.
fn amx_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| cpu_has_amx() && request_tile_permission() && avx512_bf16())
}

#[cfg(target_arch = "x86_64")]
fn cpu_has_amx() -> bool {
    // Leaf 7 exists when the highest leaf is at least 7.
    if std::arch::x86_64::__cpuid(0).eax < 7 {
        return false;
    }
    let edx = std::arch::x86_64::__cpuid_count(7, 0).edx;
    let (amx_bf16, amx_tile) = (edx >> 22 & 1 == 1, edx >> 24 & 1 == 1);
    amx_bf16 && amx_tile
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has_amx() -> bool {
    false
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_tile_permission() -> bool {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with these arguments only changes this process's permitted xstate.
    let r = unsafe {
        libc::syscall(
            libc::SYS_arch_prctl,
            ARCH_REQ_XCOMP_PERM,
            XFEATURE_XTILEDATA,
        )
    };
    r == 0
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn request_tile_permission() -> bool {
    false
}

/// `k` rounded up to whole AMX tile steps.
pub fn pad_k(k: usize) -> usize {
    k.div_ceil(K_STEP) * K_STEP
}

/// 32-bit words in 64-byte-aligned storage: a tile row that straddles two cache lines loads at
/// half speed (plain `Vec<u32>` buffers from the allocator are only 16-byte aligned).
#[derive(Clone, Default)]
struct Words(Vec<V16>);

impl Words {
    fn zeroed(n: usize) -> Words {
        Words(vec![V16::zero(); n.div_ceil(16)])
    }

    fn len(&self) -> usize {
        self.0.len() * 16
    }

    fn as_mut_slice(&mut self) -> &mut [u32] {
        // SAFETY: V16 is 64 bytes of plain data; every bit pattern is a valid u32.
        unsafe { std::slice::from_raw_parts_mut(self.0.as_mut_ptr() as *mut u32, self.len()) }
    }

    fn as_ptr(&self) -> *const u32 {
        self.0.as_ptr() as *const u32
    }
}

/// Weights in bf16 pairs: `n / NR` panels of `[kp][NR]` words (`kp = pad_k(k) / 2`).
#[derive(Clone)]
pub struct Bf16Panels {
    /// The kernel these weights are for.
    pub kernel: Bf16Kernel,
    /// Word rows per panel (K pairs, padded).
    pub kp: usize,
    /// Columns (a multiple of [`NR`]).
    n: usize,
    data: Words,
}

/// The bf16 pair word of two f32 (rounded to nearest even), `lo` in the low half.
fn pair(lo: f32, hi: f32) -> u32 {
    let b = |v: f32| u32::from(half::bf16::from_f32(v).to_bits());
    b(lo) | b(hi) << 16
}

impl Bf16Panels {
    /// Packs `w(k, col)` for `k` rows and `n` columns (`n` a multiple of [`NR`]).
    pub fn new(kernel: Bf16Kernel, k: usize, n: usize, w: impl Fn(usize, usize) -> f32) -> Self {
        let kp = pad_k(k) / 2;
        let mut words = Words::zeroed(kp * n);
        let data = words.as_mut_slice();
        let at = |r: usize| if r < k { Some(r) } else { None };
        for j in 0..n / NR {
            for p in 0..kp {
                for c in 0..NR {
                    let v = |r: Option<usize>| r.map_or(0.0, |r| w(r, j * NR + c));
                    data[(j * kp + p) * NR + c] = pair(v(at(2 * p)), v(at(2 * p + 1)));
                }
            }
        }
        Bf16Panels {
            kernel,
            kp,
            n,
            data: words,
        }
    }

    /// Panel `j`.
    fn panel(&self, j: usize) -> *const u32 {
        // SAFETY: j < n / NR, so the panel lies inside the kp·n words.
        unsafe { self.data.as_ptr().add(j * self.kp * NR) }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * 4
    }
}

thread_local! {
    static PANEL_A: std::cell::RefCell<Words> = const { std::cell::RefCell::new(Words(Vec::new())) };
}

/// Rows of A per AMX block (two 16-row tiles); A panels are padded to it.
const AMX_ROWS: usize = 32;

/// `C[m × n] = epilogue(Σ_s A_s · B_s)` in bf16 with f32 sums, as the f32 GEMM (which
/// calls this when the segments' weights are bf16).
///
/// # Safety
/// As the f32 GEMM's; every segment's weights must be [`Bf16Panels`] of one kernel, which the
/// CPU has.
pub unsafe fn gemm(m: usize, segs: &[Bf16Seg], c: *mut f32, ldc: usize, epi: &Epilogue) {
    let kernel = segs[0].b.kernel;
    let rows = m.div_ceil(AMX_ROWS) * AMX_ROWS;
    let words: usize = segs.iter().map(|s| rows * s.b.kp).sum();
    PANEL_A.with(|buf| {
        let mut buf = buf.borrow_mut();
        if buf.len() < words {
            *buf = Words::zeroed(words);
        }
        let buf = buf.as_mut_slice();
        let mut panels = Vec::with_capacity(segs.len());
        let mut off = 0;
        for s in segs {
            let a = buf[off..].as_mut_ptr();
            to_pairs(m, s, a);
            panels.push((a as *const u32, s.b.kp, s.b));
            off += rows * s.b.kp;
        }
        match kernel {
            Bf16Kernel::Amx => amx::gemm(m, &panels, c, ldc, epi),
            Bf16Kernel::Avx512Bf16 => dp::gemm(m, &panels, c, ldc, epi),
        }
    });
}

/// One K segment of a bf16 GEMM: row `r` of A (f32) starts at `a + r·lda`, `k` floats of it are
/// read against the bf16 weight panels `b`.
#[derive(Clone, Copy)]
pub struct Bf16Seg<'a> {
    /// First row of A.
    pub a: *const f32,
    /// Row stride of A in floats.
    pub lda: usize,
    /// Columns of A read (the weights' rows).
    pub k: usize,
    /// The weights.
    pub b: &'a Bf16Panels,
}

/// `C[m × n] = epilogue(A · B)` with A already in bf16 pairs (`kp` words a row, as
/// [`Bf16Panels::kp`] of `b`), e.g. written so by the Winograd input transform.
///
/// # Safety
/// As [`gemm`]; A must be readable for `m` rows rounded up to 32 (the AMX kernel computes whole
/// 32-row blocks and drops the rows past `m`).
pub unsafe fn gemm_pairs(
    m: usize,
    a: *const u32,
    b: &Bf16Panels,
    c: *mut f32,
    ldc: usize,
    epi: &Epilogue,
) {
    let panels = [(a, b.kp, b)];
    match b.kernel {
        Bf16Kernel::Amx => amx::gemm(m, &panels, c, ldc, epi),
        Bf16Kernel::Avx512Bf16 => dp::gemm(m, &panels, c, ldc, epi),
    }
}

/// One segment as the kernels read it: A pairs (`kp` words a row), the weights.
type Panel<'a> = (*const u32, usize, &'a Bf16Panels);

/// Rows `0..m` of a segment's A, rounded to bf16 pairs, `kp` words a row (K padding zeroed).
unsafe fn to_pairs(m: usize, s: &Bf16Seg, dst: *mut u32) {
    let kp = s.b.kp;
    #[cfg(target_arch = "x86_64")]
    if avx512_bf16() {
        return to_pairs_avx512(m, s, kp, dst);
    }
    for r in 0..m {
        for p in 0..kp {
            let at = |k: usize| {
                if k < s.k {
                    *s.a.add(r * s.lda + k)
                } else {
                    0.0
                }
            };
            *dst.add(r * kp + p) = pair(at(2 * p), at(2 * p + 1));
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16,avx512bw")]
unsafe fn to_pairs_avx512(m: usize, s: &Bf16Seg, kp: usize, dst: *mut u32) {
    use std::arch::x86_64::*;
    let k = s.k;
    debug_assert!(
        k.is_multiple_of(16),
        "K is a multiple of 16 (channels are padded)"
    );
    for r in 0..m {
        let (src, out) = (s.a.add(r * s.lda), dst.add(r * kp) as *mut u16);
        let mut c = 0;
        while c + 32 <= k {
            let v = _mm512_cvtne2ps_pbh(
                _mm512_loadu_ps(src.add(c + 16)),
                _mm512_loadu_ps(src.add(c)),
            );
            _mm512_storeu_si512(
                out.add(c) as *mut _,
                std::mem::transmute::<__m512bh, __m512i>(v),
            );
            c += 32;
        }
        if c < k {
            let v = _mm512_cvtneps_pbh(_mm512_loadu_ps(src.add(c)));
            _mm256_storeu_si256(
                out.add(c) as *mut _,
                std::mem::transmute::<__m256bh, __m256i>(v),
            );
            c += 16;
        }
        // Zero the K padding: stale values there would meet the weights' zero rows (NaN · 0 = NaN).
        for i in c..2 * kp {
            *out.add(i) = 0;
        }
    }
}

/// The AVX512-BF16 kernel: the f32 kernel's driver and blocking with `vdpbf16ps`.
mod dp {
    use super::*;

    pub unsafe fn gemm(m: usize, panels: &[Panel], c: *mut f32, ldc: usize, epi: &Epilogue) {
        let n = panels[0].2.n;
        for j in 0..n / NR {
            let mut r0 = 0;
            while r0 < m {
                let rows = MR.min(m - r0);
                for (si, &(a, kp, b)) in panels.iter().enumerate() {
                    let call = Call {
                        a: a.add(r0 * kp),
                        b: b.panel(j),
                        kp,
                        c: c.add(r0 * ldc + j * NR),
                        ldc,
                        resume: si > 0,
                    };
                    let last = si + 1 == panels.len();
                    let placed = last.then_some(Placed {
                        e: epi,
                        r0,
                        col: j * NR,
                    });
                    dispatch(rows, &call, placed.as_ref());
                }
                r0 += rows;
            }
        }
    }

    /// One microkernel call: `C[R × NR] (+)= A[R × 2kp] · B_panel[2kp × NR]`.
    pub struct Call {
        a: *const u32,
        b: *const u32,
        kp: usize,
        c: *mut f32,
        ldc: usize,
        resume: bool,
    }

    unsafe fn dispatch(rows: usize, call: &Call, epi: Option<&Placed>) {
        #[cfg(target_arch = "x86_64")]
        match rows {
            1 => kernel::<1>(call, epi),
            2 => kernel::<2>(call, epi),
            3 => kernel::<3>(call, epi),
            4 => kernel::<4>(call, epi),
            5 => kernel::<5>(call, epi),
            6 => kernel::<6>(call, epi),
            7 => kernel::<7>(call, epi),
            8 => kernel::<8>(call, epi),
            9 => kernel::<9>(call, epi),
            10 => kernel::<10>(call, epi),
            11 => kernel::<11>(call, epi),
            _ => kernel::<12>(call, epi),
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!(
            "bf16 kernels exist on x86_64 only ({rows} rows, {:?})",
            epi.is_some()
        );
    }

    /// `R` rows × 32 columns in 2R zmm accumulators; each step reads one pair word of A per row
    /// (broadcast) and two B vectors, and adds two products per lane.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bf16")]
    unsafe fn kernel<const R: usize>(call: &Call, epi: Option<&Placed>) {
        use std::arch::x86_64::*;
        let (a, kp, c, ldc) = (call.a, call.kp, call.c, call.ldc);
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        if call.resume {
            for (r, acc) in acc.iter_mut().enumerate() {
                acc[0] = _mm512_loadu_ps(c.add(r * ldc));
                acc[1] = _mm512_loadu_ps(c.add(r * ldc + 16));
            }
        }
        let bh = |v: __m512i| std::mem::transmute::<__m512i, __m512bh>(v);
        let mut b = call.b;
        for p in 0..kp {
            _mm_prefetch::<_MM_HINT_T0>(b.add(8 * NR) as *const i8);
            _mm_prefetch::<_MM_HINT_T0>(b.add(8 * NR + 16) as *const i8);
            let b0 = bh(_mm512_loadu_si512(b as *const _));
            let b1 = bh(_mm512_loadu_si512(b.add(16) as *const _));
            for (r, acc) in acc.iter_mut().enumerate() {
                let av = bh(_mm512_set1_epi32(*a.add(r * kp + p) as i32));
                acc[0] = _mm512_dpbf16_ps(acc[0], av, b0);
                acc[1] = _mm512_dpbf16_ps(acc[1], av, b1);
            }
            b = b.add(NR);
        }
        for (r, acc) in acc.iter().enumerate() {
            _mm512_storeu_ps(c.add(r * ldc), acc[0]);
            _mm512_storeu_ps(c.add(r * ldc + 16), acc[1]);
        }
        if let Some(p) = epi {
            super::super::epilogue::epilogue_avx512(R, c, ldc, p);
        }
    }
}

/// The AMX kernel: blocks of 32 rows × 32 columns in four 16×16 f32 tiles (tmm0–3), A in tmm4–5,
/// B in tmm6–7; all segments accumulate in the tiles, which are stored once per block.
mod amx {
    use super::*;

    /// The tile configuration (palette 1): every tile 16 rows of 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig([u8; 64]);

    fn config() -> TileConfig {
        let mut t = [0u8; 64];
        t[0] = 1;
        for i in 0..8 {
            t[16 + 2 * i..18 + 2 * i].copy_from_slice(&64u16.to_le_bytes());
            t[48 + i] = 16;
        }
        TileConfig(t)
    }

    /// Column panels outer, row blocks inner: a weight panel (≤ 32 KiB for K ≤ 512) stays in L1
    /// while every row block of A passes it; A (≤ 120 KiB) is read from L2 once per panel.
    pub unsafe fn gemm(m: usize, panels: &[Panel], c: *mut f32, ldc: usize, epi: &Epilogue) {
        let n = panels[0].2.n;
        let cfg = config();
        tiles::load_config(&cfg.0);
        let mut block = [V16::zero(); AMX_ROWS * NR / 16];
        let block = block.as_mut_ptr() as *mut f32;
        let plain = epi.bias.is_none() && epi.addend.is_none() && epi.leaky.is_none();
        for j in 0..n / NR {
            for r0 in (0..m).step_by(AMX_ROWS) {
                let rows = AMX_ROWS.min(m - r0);
                tiles::zero_c();
                for &(a, kp, b) in panels {
                    let (a, bp) = (a.add(r0 * kp), b.panel(j));
                    for s in 0..kp / (K_STEP / 2) {
                        // A: 16 rows of 32 bf16 (kp words apart); B: 16 pair rows of 32 columns.
                        let (a0, bs) = (a.add(s * K_STEP / 2), bp.add(s * K_STEP / 2 * NR));
                        tiles::step(a0, kp * 4, bs, rows > 16);
                    }
                }
                let at = c.add(r0 * ldc + j * NR);
                if plain && rows == AMX_ROWS {
                    // Nothing to add (the Winograd GEMMs): the tiles go straight to C.
                    tiles::store_c(at, ldc);
                    continue;
                }
                tiles::store_c(block, NR);
                let placed = Placed {
                    e: epi,
                    r0,
                    col: j * NR,
                };
                epilogue_from_avx512(rows, block, NR, at, ldc, &placed);
            }
        }
        tiles::release();
    }

    /// The tile instructions (register names are fixed in the text, hence one function each).
    #[cfg(target_arch = "x86_64")]
    mod tiles {
        use super::super::NR;
        use std::arch::asm;

        pub unsafe fn load_config(cfg: &[u8; 64]) {
            asm!("ldtilecfg [{}]", in(reg) cfg.as_ptr(), options(nostack));
        }

        pub unsafe fn release() {
            asm!("tilerelease", options(nostack, nomem));
        }

        pub unsafe fn zero_c() {
            asm!(
                "tilezero tmm0",
                "tilezero tmm1",
                "tilezero tmm2",
                "tilezero tmm3",
                options(nostack, nomem)
            );
        }

        /// One K step: tmm0..3 += A(rows 0–15, 16–31) · B(columns 0–15, 16–31). `lda` in bytes.
        /// With `two` false only the first 16 rows are computed.
        pub unsafe fn step(a: *const u32, lda: usize, b: *const u32, two: bool) {
            let ldb = NR * 4;
            asm!(
                "tileloadd tmm4, [{a} + {lda}*1]",
                "tileloadd tmm6, [{b} + {ldb}*1]",
                "tileloadd tmm7, [{b1} + {ldb}*1]",
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm1, tmm4, tmm7",
                a = in(reg) a,
                lda = in(reg) lda,
                b = in(reg) b,
                b1 = in(reg) b.add(16),
                ldb = in(reg) ldb,
                options(nostack, readonly)
            );
            if two {
                asm!(
                    "tileloadd tmm5, [{a} + {lda}*1]",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    a = in(reg) a.byte_add(16 * lda),
                    lda = in(reg) lda,
                    options(nostack, readonly)
                );
            }
        }

        /// Stores the four C tiles as a 32×32 f32 block at `c`, rows `ldc` floats apart.
        pub unsafe fn store_c(c: *mut f32, ldc: usize) {
            let ld = ldc * 4;
            asm!(
                "tilestored [{p0} + {ld}*1], tmm0",
                "tilestored [{p1} + {ld}*1], tmm1",
                "tilestored [{p2} + {ld}*1], tmm2",
                "tilestored [{p3} + {ld}*1], tmm3",
                p0 = in(reg) c,
                p1 = in(reg) c.add(16),
                p2 = in(reg) c.add(16 * ldc),
                p3 = in(reg) c.add(16 * ldc + 16),
                ld = in(reg) ld,
                options(nostack)
            );
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    mod tiles {
        pub unsafe fn load_config(_: &[u8; 64]) {}
        pub unsafe fn release() {}
        pub unsafe fn zero_c() {}
        pub unsafe fn step(_: *const u32, _: usize, _: *const u32, _: bool) {
            unreachable!("AMX exists on x86_64 only")
        }
        pub unsafe fn store_c(_: *mut f32, _: usize) {}
    }
}
