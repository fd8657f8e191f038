//! Winograd minimal filtering F(m×m, 3×3): a 3×3 stride-1 convolution as `(m+2)²` independent GEMMs
//! in the transformed domain, `Y = Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A` per `m×m` output tile.
//!
//! Weights are transformed once at load (in f64, rounded once). The input and output transforms run
//! on 16 channels at a time ([`V16`]) straight from and to the NHWC tensors, so they are vector code
//! with no layout change; the output transform also adds the bias and the residual and applies the
//! LeakyReLU, so a layer's output is written once, finished.

use super::simd::{multiversion, V16};
pub use crate::cpu::winograd::{transform_kernel, WinogradTile, F2, F4, F6};

/// The 1-D transforms of one Winograd variant on 16 channels at a time (its matrices are the
/// reference's, [`WinogradTile`]).
pub trait WinoTile: WinogradTile {
    /// `o[i] = Σ_k Bᵀ[i][k] d[k]` for i < N. The default is the dense product with zero terms skipped
    /// (the constants fold once the loops are unrolled); variants may write a shorter sequence.
    #[inline(always)]
    fn input_1d(d: &[V16; 8], o: &mut [V16; 8]) {
        dense::<8>(Self::BT, Self::N, Self::N, d, o)
    }

    /// `o[i] = Σ_k Aᵀ[i][k] m[k]` for i < M.
    #[inline(always)]
    fn output_1d(m: &[V16; 8], o: &mut [V16; 8]) {
        dense::<8>(Self::AT, Self::M, Self::N, m, o)
    }
}

#[inline(always)]
fn dense<const L: usize>(mat: &[f64], rows: usize, cols: usize, x: &[V16; L], o: &mut [V16; L]) {
    for i in 0..rows {
        let mut acc: Option<V16> = None;
        for k in 0..cols {
            let c = mat[i * cols + k] as f32;
            if c == 0.0 {
                continue;
            }
            let t = if c == 1.0 { x[k] } else { x[k] * c };
            acc = Some(match acc {
                None => t,
                Some(a) => a + t,
            });
        }
        o[i] = acc.unwrap_or_default();
    }
}

impl WinoTile for F2 {}

impl WinoTile for F4 {
    /// `Bᵀ d` with the shared sums factored out (12 adds, 6 scalings instead of 20 + 14).
    #[inline(always)]
    fn input_1d(d: &[V16; 8], o: &mut [V16; 8]) {
        o[0] = d[0] * 4.0 - d[2] * 5.0 + d[4];
        o[1] = (d[3] + d[4]) - (d[1] + d[2]) * 4.0;
        o[2] = (d[4] - d[3]) + (d[1] - d[2]) * 4.0;
        o[3] = (d[4] - d[2]) + (d[3] - d[1]) * 2.0;
        o[4] = (d[4] - d[2]) + (d[1] - d[3]) * 2.0;
        o[5] = d[1] * 4.0 - d[3] * 5.0 + d[5];
    }

    /// `Aᵀ m` with the symmetric pairs shared.
    #[inline(always)]
    fn output_1d(m: &[V16; 8], o: &mut [V16; 8]) {
        let (a, b) = (m[1] + m[2], m[1] - m[2]);
        let (c, d) = (m[3] + m[4], m[3] - m[4]);
        o[0] = m[0] + a + c;
        o[1] = b + d * 2.0;
        o[2] = a + c * 4.0;
        o[3] = b + d * 8.0 + m[5];
    }
}

impl WinoTile for F6 {
    /// `Bᵀ d` with the symmetric pairs shared (as NNPACK factors it): 26 adds, 14 scalings instead
    /// of the dense 40 + 34.
    #[inline(always)]
    fn input_1d(d: &[V16; 8], o: &mut [V16; 8]) {
        o[0] = (d[0] - d[6]) + (d[4] - d[2]) * 5.25;
        o[7] = (d[7] - d[1]) + (d[3] - d[5]) * 5.25;
        let (t1, t2) = (d[2] + d[6] - d[4] * 4.25, d[1] + d[5] - d[3] * 4.25);
        (o[1], o[2]) = (t1 + t2, t1 - t2);
        let t1 = d[6] + d[2] * 0.25 - d[4] * 1.25;
        let t2 = d[1] * 0.5 - d[3] * 2.5 + d[5] * 2.0;
        (o[3], o[4]) = (t1 + t2, t1 - t2);
        let t1 = d[6] + (d[2] - d[4] * 1.25) * 4.0;
        let t2 = d[1] * 2.0 - d[3] * 2.5 + d[5] * 0.5;
        (o[5], o[6]) = (t1 + t2, t1 - t2);
    }

    /// `Aᵀ m` with the symmetric pairs shared.
    #[inline(always)]
    fn output_1d(m: &[V16; 8], o: &mut [V16; 8]) {
        let (a, b) = (m[1] + m[2], m[1] - m[2]);
        let (c, d) = (m[3] + m[4], m[3] - m[4]);
        let (e, f) = (m[5] + m[6], m[5] - m[6]);
        o[0] = m[0] + a + c + e;
        o[1] = b + d * 2.0 + f * 0.5;
        o[2] = a + c * 4.0 + e * 0.25;
        o[3] = b + d * 8.0 + f * 0.125;
        o[4] = a + c * 16.0 + e * 0.0625;
        o[5] = b + d * 32.0 + f * 0.03125 + m[7];
    }
}

/// A run of `nt` tiles along tile row `ty`, starting at tile column `tx0`.
#[derive(Clone, Copy, Debug)]
pub struct TileRun {
    /// Tile row.
    pub ty: usize,
    /// First tile column.
    pub tx0: usize,
    /// Tiles.
    pub nt: usize,
}

/// An NHWC tensor seen through a raw pointer: `h × w` pixels of `cs` floats (cs a multiple of 16).
#[derive(Clone, Copy, Debug)]
pub struct Nhwc {
    /// First float.
    pub p: *mut f32,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
    /// Floats per pixel.
    pub cs: usize,
}

// SAFETY: a view is shared by tasks that read it, or write disjoint pixels of it (see each use).
unsafe impl Send for Nhwc {}
unsafe impl Sync for Nhwc {}

/// What the output transform adds before it stores.
#[derive(Clone, Copy, Debug)]
pub struct TileEpilogue {
    /// Bias, `cs` floats.
    pub bias: *const f32,
    /// Residual tensor of the output's shape, if any.
    pub residual: Option<*const f32>,
    /// LeakyReLU slope, if any.
    pub leaky: Option<f32>,
}

// SAFETY: bias and residual are only read.
unsafe impl Send for TileEpilogue {}
unsafe impl Sync for TileEpilogue {}

/// Where the input transform writes `V`: element `at` of an f32 or a bf16 buffer (same layout).
pub trait VOut: Copy {
    /// Writes 16 channels at element `at`.
    ///
    /// # Safety
    /// Elements `at..at+16` must be writable.
    unsafe fn put(self, at: usize, v: V16);
}

impl VOut for *mut f32 {
    #[inline(always)]
    unsafe fn put(self, at: usize, v: V16) {
        v.store(self.add(at))
    }
}

/// A bf16 `V` for the bf16 GEMMs (channel pairs are the GEMM's K pairs, so the layout is the f32
/// one at half the bytes and needs no conversion pass).
#[derive(Clone, Copy)]
pub struct Bf16V(pub *mut u16);

impl VOut for Bf16V {
    /// Rounds to nearest even (`vcvtneps2bf16`; its callers are compiled with AVX512-BF16, which
    /// every CPU with a bf16 kernel has).
    #[inline(always)]
    unsafe fn put(self, at: usize, v: V16) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::*;
            let h = _mm512_cvtneps_pbh(_mm512_loadu_ps(v.0.as_ptr()));
            _mm256_storeu_si256(
                self.0.add(at) as *mut __m256i,
                std::mem::transmute::<__m256bh, __m256i>(h),
            );
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("no bf16 kernel outside x86_64 ({at}, {:?})", v.0[0]);
    }
}

/// `V[ξ][t][c] = (Bᵀ d_t B)[ξ]` for the tiles of `run` (ξ planes `nt·cs` elements apart); pixels
/// outside the image read as zero (the convolution's padding).
#[inline(always)]
unsafe fn input_tiles<W: WinoTile>(x: &Nhwc, run: &TileRun, v: impl VOut) {
    let (m, n, cs) = (W::M, W::N, x.cs);
    let plane = run.nt * cs;
    for t in 0..run.nt {
        let oy = (run.ty * m) as isize - 1;
        let ox = ((run.tx0 + t) * m) as isize - 1;
        prefetch_next_tile(x, oy, ox + m as isize, m, n);
        for c0 in (0..cs).step_by(16) {
            // Column pass straight from the tensor (out-of-image pixels read as zero), into an
            // uninitialised tile: zero-filling 4 KiB per tile was a visible memset in profiles.
            let mut tmp = std::mem::MaybeUninit::<[V16; 64]>::uninit();
            let tp = tmp.as_mut_ptr() as *mut V16;
            let (mut col, mut o) = ([V16::zero(); 8], [V16::zero(); 8]);
            for j in 0..n {
                let ix = ox + j as isize;
                let col_ok = ix >= 0 && ix < x.w as isize;
                for (k, ck) in col.iter_mut().enumerate().take(n) {
                    let iy = oy + k as isize;
                    *ck = if col_ok && iy >= 0 && iy < x.h as isize {
                        V16::load(x.p.add((iy as usize * x.w + ix as usize) * cs + c0))
                    } else {
                        V16::zero()
                    };
                }
                W::input_1d(&col, &mut o);
                for (i, &oi) in o.iter().enumerate().take(n) {
                    tp.add(i * 8 + j).write(oi);
                }
            }
            for i in 0..n {
                for (k, ck) in col.iter_mut().enumerate().take(n) {
                    *ck = tp.add(i * 8 + k).read();
                }
                W::input_1d(&col, &mut o);
                for (j, oj) in o.iter().enumerate().take(n) {
                    v.put((i * n + j) * plane + t * cs + c0, *oj);
                }
            }
        }
    }
}

/// Asks for the `m` pixel columns that the next tile adds (columns `ox + 2 ..`, rows `oy .. oy + n`)
/// while this tile is transformed: they are in L3 or memory, and the tile's 2-D pattern of 64-byte
/// loads is not one the hardware prefetcher follows.
#[inline(always)]
unsafe fn prefetch_next_tile(x: &Nhwc, oy: isize, ox: isize, m: usize, n: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        for k in 0..n as isize {
            let iy = oy + k;
            if iy < 0 || iy >= x.h as isize {
                continue;
            }
            let c0 = (ox + 2).max(0) as usize;
            let c1 = ((ox + 2) as usize + m).min(x.w);
            if c0 >= c1 {
                continue;
            }
            let row = x.p.add((iy as usize * x.w + c0) * x.cs) as *const i8;
            for line in (0..(c1 - c0) * x.cs * 4).step_by(64) {
                _mm_prefetch::<_MM_HINT_T0>(row.add(line));
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (x, oy, ox, m, n);
}

/// `y = epilogue(Aᵀ M_t A)` for the tiles of `run`, from `M[ξ][t][c]` (ξ planes `nt·cs` apart);
/// the parts of edge tiles outside the image are not stored.
#[inline(always)]
unsafe fn output_tiles<W: WinoTile>(mb: *const f32, run: &TileRun, y: &Nhwc, e: &TileEpilogue) {
    let (m, n, cs) = (W::M, W::N, y.cs);
    let plane = run.nt * cs;
    for t in 0..run.nt {
        let (oy, ox) = (run.ty * m, (run.tx0 + t) * m);
        for c0 in (0..cs).step_by(16) {
            let mut tmp = std::mem::MaybeUninit::<[V16; 64]>::uninit();
            let tp = tmp.as_mut_ptr() as *mut V16;
            let (mut col, mut o) = ([V16::zero(); 8], [V16::zero(); 8]);
            for j in 0..n {
                for (k, ck) in col.iter_mut().enumerate().take(n) {
                    *ck = V16::load(mb.add((k * n + j) * plane + t * cs + c0));
                }
                W::output_1d(&col, &mut o);
                for (i, &oi) in o.iter().enumerate().take(m) {
                    tp.add(i * 8 + j).write(oi);
                }
            }
            let bias = V16::load(e.bias.add(c0));
            for i in 0..m.min(y.h - oy) {
                for (k, ck) in col.iter_mut().enumerate().take(n) {
                    *ck = tp.add(i * 8 + k).read();
                }
                W::output_1d(&col, &mut o);
                for (j, &oj) in o.iter().enumerate().take(m.min(y.w - ox)) {
                    let at = ((oy + i) * y.w + ox + j) * cs + c0;
                    let mut v = oj + bias;
                    if let Some(r) = e.residual {
                        v = v + V16::load(r.add(at));
                    }
                    if let Some(s) = e.leaky {
                        v = v.leaky(s);
                    }
                    v.store(y.p.add(at));
                }
            }
        }
    }
}

macro_rules! variant_entry_points {
    ($w:ty, $inp:ident, $inp_bf16:ident, $out:ident) => {
        multiversion! {
            /// The input transform of one tile run (see `input_tiles`).
            ///
            /// # Safety
            /// `x` must describe a live tensor and `v` hold `N²·nt·cs` floats.
            pub unsafe fn $inp(x: &Nhwc, run: &TileRun, v: *mut f32) {
                input_tiles::<$w>(x, run, v)
            }
        }
        /// The input transform of one tile run into a bf16 `V` (see `input_tiles`).
        ///
        /// # Safety
        /// `x` must describe a live tensor and `v` hold `N²·nt·cs` bf16; the CPU must have
        /// AVX512-BF16.
        #[cfg_attr(
            target_arch = "x86_64",
            target_feature(enable = "avx512f,avx512bf16,avx2,fma")
        )]
        pub unsafe fn $inp_bf16(x: &Nhwc, run: &TileRun, v: Bf16V) {
            input_tiles::<$w>(x, run, v)
        }
        multiversion! {
            /// The output transform of one tile run (see `output_tiles`).
            ///
            /// # Safety
            /// `mb` must hold `N²·nt·cs` floats; `y` (and the residual) describe live tensors of
            /// which this run's pixels are written by nobody else meanwhile.
            pub unsafe fn $out(mb: *const f32, run: &TileRun, y: &Nhwc, e: &TileEpilogue) {
                output_tiles::<$w>(mb, run, y, e)
            }
        }
    };
}

variant_entry_points!(F2, input_f2, input_f2_bf16, output_f2);
variant_entry_points!(F4, input_f4, input_f4_bf16, output_f4);
variant_entry_points!(F6, input_f6, input_f6_bf16, output_f6);

#[cfg(test)]
mod tests {
    use super::*;

    /// `Aᵀ [(G g) ⊙ (Bᵀ d)] = correlation of d with g`, in 1-D, for each variant.
    fn check_1d<W: WinoTile>() {
        let (m, n) = (W::M, W::N);
        let d: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin() + 0.1).collect();
        let g = [0.3, -0.7, 1.1];
        let gg: Vec<f64> = (0..n)
            .map(|i| (0..3).map(|k| W::G[i * 3 + k] * g[k]).sum())
            .collect();
        let bd: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|k| W::BT[i * n + k] * d[k]).sum())
            .collect();
        for i in 0..m {
            let y: f64 = (0..n).map(|k| W::AT[i * n + k] * gg[k] * bd[k]).sum();
            let want: f64 = (0..3).map(|k| d[i + k] * g[k]).sum();
            assert!((y - want).abs() < 1e-9, "{} output {i}: {y} vs {want}", m);
        }
    }

    #[test]
    fn matrices_compute_a_correlation() {
        check_1d::<F2>();
        check_1d::<F4>();
        check_1d::<F6>();
    }

    /// The hand-factored 1-D transforms equal the dense products of their matrices.
    fn factored_equals_dense<W: WinoTile>() {
        let (m, n) = (W::M, W::N);
        let x: [V16; 8] = std::array::from_fn(|i| V16::splat((i as f32 * 0.77).cos()));
        let (mut a, mut b) = ([V16::zero(); 8], [V16::zero(); 8]);
        W::input_1d(&x, &mut a);
        dense::<8>(W::BT, n, n, &x, &mut b);
        for i in 0..n {
            assert!((a[i].0[0] - b[i].0[0]).abs() < 1e-5, "Bᵀ row {i}");
        }
        W::output_1d(&x, &mut a);
        dense::<8>(W::AT, m, n, &x, &mut b);
        for i in 0..m {
            assert!((a[i].0[0] - b[i].0[0]).abs() < 1e-5, "Aᵀ row {i}");
        }
    }

    #[test]
    fn f4_factored_equals_dense() {
        factored_equals_dense::<F4>();
    }

    #[test]
    fn f6_factored_equals_dense() {
        factored_equals_dense::<F6>();
    }
}
