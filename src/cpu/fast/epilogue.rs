//! The vocabulary every fast GEMM shares (the f32 one in [`super::gemm`], the bf16 ones in
//! [`super::bf16`]): the panel and block sizes, what happens to a finished block of C
//! ([`Epilogue`]), and the AVX-512 and AVX2 epilogues themselves. A leaf, so that both GEMMs import it and neither
//! imports the other's vocabulary back.

/// Output channels per packed panel (two zmm registers).
pub const NR: usize = 32;

/// Rows of C per AVX-512 (and portable, and AVX512-BF16) microkernel call: 12 × 2 accumulators +
/// 2 B vectors + 1 broadcast fit in 32 zmm.
pub const MR: usize = 12;

/// Rows of C per AVX2 microkernel call, which takes half a panel ([`NR_AVX2`] columns): 6 × 2
/// accumulators + 2 B vectors + 1 broadcast fit in 16 ymm.
pub const MR_AVX2: usize = 6;

/// Columns of C per AVX2 microkernel call (two ymm registers; half a panel, one cache line of each
/// packed B row).
pub const NR_AVX2: usize = 16;

/// What happens to a finished block of C before it is stored.
#[derive(Clone, Copy)]
pub struct Epilogue {
    /// Per-column bias (`n` floats), if any.
    pub bias: Option<*const f32>,
    /// A matrix added to C (`addend + r·ld + col`), e.g. the residual, if any.
    pub addend: Option<(*const f32, usize)>,
    /// LeakyReLU slope, if the layer has one.
    pub leaky: Option<f32>,
}

impl Epilogue {
    /// Store the sums as they are.
    pub const NONE: Epilogue = Epilogue {
        bias: None,
        addend: None,
        leaky: None,
    };
}

/// The epilogue with the block's place in the whole matrix (row r0 of the addend, column col).
pub(crate) struct Placed<'a> {
    pub(crate) e: &'a Epilogue,
    pub(crate) r0: usize,
    pub(crate) col: usize,
}

/// Applies the epilogue to an `rows × NR` block of C (just written, in L1).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn epilogue_avx512(rows: usize, c: *mut f32, ldc: usize, p: &Placed) {
    epilogue_from_avx512(rows, c, ldc, c, ldc, p)
}

/// Stores `epilogue(src)` for an `rows × NR` block to C (`src` rows `lds` floats apart; it may be
/// C itself).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn epilogue_from_avx512(
    rows: usize,
    src: *const f32,
    lds: usize,
    c: *mut f32,
    ldc: usize,
    p: &Placed,
) {
    use std::arch::x86_64::*;
    for r in 0..rows {
        for h in 0..2 {
            let col = p.col + 16 * h;
            let mut v = _mm512_loadu_ps(src.add(r * lds + 16 * h));
            if let Some(bias) = p.e.bias {
                v = _mm512_add_ps(v, _mm512_loadu_ps(bias.add(col)));
            }
            if let Some((add, ld)) = p.e.addend {
                v = _mm512_add_ps(v, _mm512_loadu_ps(add.add((p.r0 + r) * ld + col)));
            }
            if let Some(slope) = p.e.leaky {
                v = _mm512_max_ps(v, _mm512_mul_ps(v, _mm512_set1_ps(slope)));
            }
            _mm512_storeu_ps(c.add(r * ldc + 16 * h), v);
        }
    }
}

/// Applies the epilogue to an `rows × NR_AVX2` block of C (just written, in L1), `p.col` being the
/// block's first column.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn epilogue_avx2(rows: usize, c: *mut f32, ldc: usize, p: &Placed) {
    use std::arch::x86_64::*;
    for r in 0..rows {
        for h in 0..2 {
            let col = p.col + 8 * h;
            let at = c.add(r * ldc + 8 * h);
            let mut v = _mm256_loadu_ps(at);
            if let Some(bias) = p.e.bias {
                v = _mm256_add_ps(v, _mm256_loadu_ps(bias.add(col)));
            }
            if let Some((add, ld)) = p.e.addend {
                v = _mm256_add_ps(v, _mm256_loadu_ps(add.add((p.r0 + r) * ld + col)));
            }
            if let Some(slope) = p.e.leaky {
                v = _mm256_max_ps(v, _mm256_mul_ps(v, _mm256_set1_ps(slope)));
            }
            _mm256_storeu_ps(at, v);
        }
    }
}
