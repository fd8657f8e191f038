//! The three kinds of fast layer, each with its weights prepared at load:
//! - [`Chain`]: consecutive 1×1 stride-1 convolutions run tile by tile (a tile of pixels goes through
//!   every link while it is in L2; only the last link's output reaches memory). A link may read several
//!   inputs: those at its resolution are K segments of one GEMM, coarser ones are convolved at their own
//!   resolution and bilinearly upsampled into the epilogue's addend (exact: both are linear, and the
//!   bilinear weights sum to 1) — the FID head without its 1024-channel concatenation;
//! - [`Strided`]: any other kernel/stride (the stride-2 3×3 and 1×1 layers) as a GEMM over an
//!   im2col tile;
//! - [`Wino`]: 3×3 stride-1 layers with Winograd.

use rayon::prelude::*;

use super::gemm::{gemm, pad_n, Epilogue, PackedB, Seg, NR};
use super::simd::{multiversion, with_scratch, SendConst, SendPtr, V16};
use super::tensor::{Pool, Tensor};
use super::winograd::{self, Bf16V, Nhwc, TileEpilogue, TileRun, WinogradTile};
use crate::model::TensorId;

/// Pixels per GEMM tile: 10 microkernel row blocks; with 512 channels a tile of A is 240 KiB.
pub const TILE_PX: usize = 120;

/// Feature maps by tensor id (None before they are computed and after their last use).
pub type Values = [Option<Tensor>];

fn get(values: &Values, t: TensorId) -> &Tensor {
    values[t].as_ref().expect("input computed before use")
}

/// Bias padded with zeros to `n` floats.
pub fn padded_bias(bias: &[f32], n: usize) -> Vec<f32> {
    let mut b = bias.to_vec();
    b.resize(n, 0.0);
    b
}

/// One 1×1 convolution of a chain.
#[derive(Debug)]
pub struct Link {
    /// Index in `Network::convs`.
    pub conv: usize,
    /// Inputs at the output's resolution with their weight slices (the first link may have several).
    pub sources: Vec<(TensorId, PackedB)>,
    /// Coarser inputs with their weight slices.
    pub coarse: Vec<(TensorId, PackedB)>,
    /// Bias, `cs_out` floats.
    pub bias: Vec<f32>,
    /// Real output channels.
    pub channels: usize,
    /// Output floats per pixel.
    pub cs_out: usize,
    /// Residual added before the activation.
    pub residual: Option<TensorId>,
    /// LeakyReLU slope.
    pub leaky: Option<f32>,
}

impl std::fmt::Debug for PackedB {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PackedB({}×{})", self.k, self.n)
    }
}

/// Packs the columns `k0..k0+cin` of an OIHW 1×1 weight `[cout][cin_total]` as K rows (`k_rows ≥
/// cin`, the extra rows zero: they meet the input's channel padding).
pub fn pack_1x1(
    w: &[f32],
    cout: usize,
    cin_total: usize,
    k0: usize,
    cin: usize,
    k_rows: usize,
) -> PackedB {
    PackedB::new(k_rows, cout, |k, o| {
        if k < cin {
            w[o * cin_total + k0 + k]
        } else {
            0.0
        }
    })
}

/// Consecutive 1×1 stride-1 convolutions, run tile by tile.
#[derive(Debug)]
pub struct Chain {
    /// The links in order; link i+1 reads link i's output only.
    pub links: Vec<Link>,
}

/// Bilinear source coordinates per output index, as PyTorch's `align_corners=True`.
fn coords(input: usize, out: usize) -> Vec<(usize, usize, f32)> {
    (0..out)
        .map(|o| {
            if out <= 1 || input <= 1 {
                return (0, 0, 0.0);
            }
            let src = o as f32 * ((input - 1) as f32 / (out - 1) as f32);
            let i0 = (src.floor() as usize).min(input - 1);
            (i0, (i0 + 1).min(input - 1), src - i0 as f32)
        })
        .collect()
}

/// Where one coarse partial is read for each output row and column.
struct Upsample<'a> {
    p: Nhwc,
    ys: &'a [(usize, usize, f32)],
    xs: &'a [(usize, usize, f32)],
}

multiversion! {
    /// One tile of the head's addend: `dst[q] = Σ_s bilinear(partial_s)` at output pixels
    /// `p0..p0+len` of a grid `ow` wide, all sources in one pass (each output vector written once).
    unsafe fn upsample_tile(srcs: &[Upsample], ow: usize, p0: usize, len: usize, cs: usize, dst: *mut f32) {
        for q in 0..len {
            let (y, x) = ((p0 + q) / ow, (p0 + q) % ow);
            for c0 in (0..cs).step_by(16) {
                let mut acc = V16::zero();
                for (si, u) in srcs.iter().enumerate() {
                    let ((y0, y1, ly), (x0, x1, lx)) = (u.ys[y], u.xs[x]);
                    let at = |yy: usize, xx: usize| V16::load(u.p.p.add((yy * u.p.w + xx) * cs + c0));
                    // PyTorch's order: h0λ·(w0λ·v00 + w1λ·v01) + h1λ·(w0λ·v10 + w1λ·v11).
                    let top = at(y0, x0) * (1.0 - lx) + at(y0, x1) * lx;
                    let bot = at(y1, x0) * (1.0 - lx) + at(y1, x1) * lx;
                    let v = top * (1.0 - ly) + bot * ly;
                    acc = if si == 0 { v } else { acc + v };
                }
                acc.store(dst.add(q * cs + c0));
            }
        }
    }
}

/// `y = x · B` over all pixels of `x` (no bias): a coarse input's share of a head layer.
fn gemm_whole(x: &Tensor, b: &PackedB, pool: &Pool) -> Tensor {
    let mut y = pool.tensor(x.h, x.w, b.n, b.n);
    let (np, cs, n) = (x.h * x.w, x.cs, b.n);
    let (xp, yp) = (SendConst(x.ptr()), SendPtr(y.view().p));
    (0..np.div_ceil(TILE_PX)).into_par_iter().for_each(|i| {
        let (p0, len) = (i * TILE_PX, TILE_PX.min(np - i * TILE_PX));
        let seg = Seg {
            a: unsafe { xp.get().add(p0 * cs) },
            lda: cs,
            b,
        };
        // SAFETY: rows p0..p0+len of x and y exist; this task alone writes those rows of y.
        unsafe { gemm(len, &[seg], yp.get().add(p0 * n), n, &Epilogue::NONE) };
    });
    y
}

impl Chain {
    /// Runs the chain; returns the last link's output.
    pub fn run(&self, values: &Values, pool: &Pool) -> Tensor {
        let l0 = &self.links[0];
        let first = get(values, l0.sources[0].0);
        let (oh, ow) = (first.h, first.w);
        let mut partials: Vec<Tensor> = l0
            .coarse
            .iter()
            .map(|(t, b)| gemm_whole(get(values, *t), b, pool))
            .collect();
        let tables: Vec<_> = partials
            .iter()
            .map(|p| (coords(p.h, oh), coords(p.w, ow)))
            .collect();
        let srcs: Vec<Upsample> = partials
            .iter_mut()
            .zip(&tables)
            .map(|(p, (ys, xs))| Upsample {
                p: p.view(),
                ys,
                xs,
            })
            .collect();
        let last = self.links.last().expect("a chain has a link");
        let mut out = pool.tensor(oh, ow, last.channels, last.cs_out);
        let op = SendPtr(out.view().p);
        let np = oh * ow;
        let addend_len = if l0.coarse.is_empty() {
            0
        } else {
            TILE_PX * l0.cs_out
        };
        let inter: usize = self.links[..self.links.len() - 1]
            .iter()
            .map(|l| TILE_PX * l.cs_out)
            .sum();
        (0..np.div_ceil(TILE_PX)).into_par_iter().for_each(|i| {
            let (p0, len) = (i * TILE_PX, TILE_PX.min(np - i * TILE_PX));
            with_scratch(addend_len + inter, |s| {
                let (addend, rest) = s.split_at_mut(addend_len);
                if !srcs.is_empty() {
                    // SAFETY: `addend` holds TILE_PX·cs_out floats; the partials are live.
                    unsafe { upsample_tile(&srcs, ow, p0, len, l0.cs_out, addend.as_mut_ptr()) };
                }
                let addend = (!srcs.is_empty()).then_some(addend.as_ptr());
                self.tile(values, p0, len, addend, rest, op);
            });
        });
        for p in partials {
            pool.give(p);
        }
        out
    }
}

impl Chain {
    /// Pixels `p0..p0+len` through every link: link i writes its scratch slice of `rest`, the last
    /// link the output tensor at `out`. `addend`, when given, is link 0's upsampled coarse share.
    fn tile(
        &self,
        values: &Values,
        p0: usize,
        len: usize,
        addend: Option<*const f32>,
        mut rest: &mut [f32],
        out: SendPtr,
    ) {
        let mut prev: Option<(*const f32, usize)> = None;
        for (li, l) in self.links.iter().enumerate() {
            let c = if li + 1 == self.links.len() {
                // SAFETY: rows p0..p0+len of the output exist.
                unsafe { out.get().add(p0 * l.cs_out) }
            } else {
                let (buf, r) = std::mem::take(&mut rest).split_at_mut(TILE_PX * l.cs_out);
                rest = r;
                buf.as_mut_ptr()
            };
            let segs: Vec<Seg> = match prev {
                None => l
                    .sources
                    .iter()
                    .map(|(t, b)| {
                        let x = get(values, *t);
                        // SAFETY: same resolution as the output, so row p0 exists.
                        let a = unsafe { x.ptr().add(p0 * x.cs) };
                        Seg { a, lda: x.cs, b }
                    })
                    .collect(),
                Some((a, lda)) => vec![Seg {
                    a,
                    lda,
                    b: &l.sources[0].1,
                }],
            };
            let addend = match (li, addend) {
                (0, Some(a)) => Some((a, l.cs_out)),
                _ => l.residual.map(|r| {
                    let r = get(values, r);
                    // SAFETY: the residual has the output's shape.
                    (unsafe { r.ptr().add(p0 * r.cs) }, r.cs)
                }),
            };
            let epi = Epilogue {
                bias: Some(l.bias.as_ptr()),
                addend,
                leaky: l.leaky,
            };
            // SAFETY: A rows p0..p0+len exist in every source; C is this task's scratch or its own
            // rows of the output; the addend has len rows.
            unsafe { gemm(len, &segs, c, l.cs_out, &epi) };
            prev = Some((c as *const f32, l.cs_out));
        }
    }
}

/// A convolution of any kernel and stride as a GEMM over im2col tiles.
#[derive(Debug)]
pub struct Strided {
    /// Index in `Network::convs`.
    pub conv: usize,
    /// Input.
    pub src: TensorId,
    /// Kernel side (padding `(k−1)/2`).
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Weights, K = k²·cs_in rows ordered (tap, channel).
    pub w: PackedB,
    /// Bias, `cs_out` floats.
    pub bias: Vec<f32>,
    /// Real output channels.
    pub channels: usize,
    /// Residual.
    pub residual: Option<TensorId>,
    /// LeakyReLU slope.
    pub leaky: Option<f32>,
}

impl Strided {
    /// Packs an OIHW weight for input tensors of `cs_in` floats per pixel.
    pub fn pack(w: &[f32], cout: usize, cin: usize, k: usize, cs_in: usize) -> PackedB {
        PackedB::new(k * k * cs_in, cout, |row, o| {
            let (tap, ci) = (row / cs_in, row % cs_in);
            if ci < cin {
                w[(o * cin + ci) * k * k + tap]
            } else {
                0.0
            }
        })
    }

    /// Runs the layer on output size `oh × ow`.
    pub fn run(&self, values: &Values, oh: usize, ow: usize, pool: &Pool) -> Tensor {
        let x = get(values, self.src);
        let n = self.w.n;
        let mut out = pool.tensor(oh, ow, self.channels, n);
        let op = SendPtr(out.view().p);
        let (np, kk) = (oh * ow, self.w.k);
        let res = self.residual.map(|r| SendConst(get(values, r).ptr()));
        (0..np.div_ceil(TILE_PX)).into_par_iter().for_each(|i| {
            let (p0, len) = (i * TILE_PX, TILE_PX.min(np - i * TILE_PX));
            with_scratch(TILE_PX * kk, |cols| {
                self.im2col(x, p0, len, ow, cols);
                let seg = Seg {
                    a: cols.as_ptr(),
                    lda: kk,
                    b: &self.w,
                };
                let addend = res.map(|r| (unsafe { r.get().add(p0 * n) }, n));
                let epi = Epilogue {
                    bias: Some(self.bias.as_ptr()),
                    addend,
                    leaky: self.leaky,
                };
                // SAFETY: `cols` holds len rows of kk floats; rows p0..p0+len of out are this task's.
                unsafe { gemm(len, &[seg], op.get().add(p0 * n), n, &epi) };
            });
        });
        out
    }

    /// Rows `p0..p0+len` of the im2col matrix: per output pixel, the k² input pixels' channels.
    fn im2col(&self, x: &Tensor, p0: usize, len: usize, ow: usize, cols: &mut [f32]) {
        let (k, s, cs) = (self.kernel, self.stride, x.cs);
        let pad = (k - 1) / 2;
        let src = x.as_slice();
        for q in 0..len {
            let (oy, ox) = ((p0 + q) / ow, (p0 + q) % ow);
            for tap in 0..k * k {
                let dst = &mut cols[(q * k * k + tap) * cs..(q * k * k + tap + 1) * cs];
                let iy = (oy * s + tap / k).wrapping_sub(pad);
                let ix = (ox * s + tap % k).wrapping_sub(pad);
                if iy < x.h && ix < x.w {
                    dst.copy_from_slice(&src[(iy * x.w + ix) * cs..(iy * x.w + ix + 1) * cs]);
                } else {
                    dst.fill(0.0);
                }
            }
        }
    }
}

/// Which Winograd variant a 3×3 stride-1 layer uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WinoKind {
    /// F(2×2, 3×3).
    F2,
    /// F(4×4, 3×3).
    F4,
    /// F(6×6, 3×3).
    F6,
}

impl WinoKind {
    /// (output tile side, input tile side).
    pub fn sides(self) -> (usize, usize) {
        match self {
            WinoKind::F2 => (winograd::F2::M, winograd::F2::N),
            WinoKind::F4 => (winograd::F4::M, winograd::F4::N),
            WinoKind::F6 => (winograd::F6::M, winograd::F6::N),
        }
    }
}

/// A 3×3 stride-1 convolution with Winograd.
#[derive(Debug)]
pub struct Wino {
    /// Index in `Network::convs`.
    pub conv: usize,
    /// Input.
    pub src: TensorId,
    /// Variant.
    pub kind: WinoKind,
    /// Transformed weights, one K = cs_in × N = cs_out matrix per transform point ξ.
    pub u: Vec<PackedB>,
    /// Bias, `cs_out` floats.
    pub bias: Vec<f32>,
    /// Real output channels.
    pub channels: usize,
    /// Residual.
    pub residual: Option<TensorId>,
    /// LeakyReLU slope.
    pub leaky: Option<f32>,
    /// Tiles per run (one task's working set: N²·tiles·(cs_in + cs_out) floats).
    pub tiles: usize,
}

impl Wino {
    /// Transforms an OIHW 3×3 weight once: `U_ξ[ci][o] = (G g_{o,ci} Gᵀ)[ξ]`.
    pub fn pack(kind: WinoKind, w: &[f32], cout: usize, cin: usize, cs_in: usize) -> Vec<PackedB> {
        let n = kind.sides().1;
        let mut u: Vec<PackedB> = (0..n * n).map(|_| PackedB::zeroed(cs_in, cout)).collect();
        let bases: Vec<SendPtr> = u.iter_mut().map(|b| SendPtr(b.base())).collect();
        let layout = &u[0];
        // One task per panel of NR output channels writes, for each input channel, each ξ's NR values
        // as one contiguous row of its panel (written in place, no intermediate copy: preparation is
        // part of every command; one kernel at a time, the 36 stores per kernel each hit another line).
        (0..cout.div_ceil(NR)).into_par_iter().for_each(|j| {
            let (o0, o1) = (j * NR, ((j + 1) * NR).min(cout));
            let mut rows = [[0.0f32; NR]; 64];
            for ci in 0..cin {
                for o in o0..o1 {
                    let g = &w[(o * cin + ci) * 9..(o * cin + ci) * 9 + 9];
                    let t = match kind {
                        WinoKind::F2 => winograd::transform_kernel::<winograd::F2>(g),
                        WinoKind::F4 => winograd::transform_kernel::<winograd::F4>(g),
                        WinoKind::F6 => winograd::transform_kernel::<winograd::F6>(g),
                    };
                    for (row, v) in rows.iter_mut().zip(&t).take(n * n) {
                        row[o - o0] = *v as f32;
                    }
                }
                let at = layout.at(ci, o0);
                for (b, row) in bases.iter().zip(&rows) {
                    // SAFETY: row `ci` of panel `j` (NR floats from `at`) lies inside every ξ's
                    // buffer (same shape) and is this task's alone.
                    unsafe {
                        std::ptr::copy_nonoverlapping(row.as_ptr(), b.get().add(at), o1 - o0)
                    };
                }
            }
        });
        u
    }

    /// Runs the layer (output size = input size). With `residual_buffer` (the residual tensor, which
    /// dies here) the output is written over it: each output pixel is stored by the task that has
    /// just read the residual at that pixel.
    pub fn run(&self, values: &Values, pool: &Pool, residual_buffer: Option<Tensor>) -> Tensor {
        let x = get(values, self.src);
        let (m, n) = self.kind.sides();
        let (cs_in, cs_out) = (x.cs, self.u[0].n);
        let (mut out, residual) = match residual_buffer {
            Some(t) => {
                // The model's validation makes every residual the output's shape.
                debug_assert_eq!((t.h, t.w, t.cs), (x.h, x.w, cs_out));
                let p = t.ptr();
                (t, Some(p))
            }
            None => (
                pool.tensor(x.h, x.w, self.channels, cs_out),
                self.residual.map(|r| get(values, r).ptr()),
            ),
        };
        let yv = out.view();
        let xv = Nhwc {
            p: x.ptr() as *mut f32,
            h: x.h,
            w: x.w,
            cs: cs_in,
        };
        let (th, tw) = (x.h.div_ceil(m), x.w.div_ceil(m));
        let runs: Vec<TileRun> = (0..th)
            .flat_map(|ty| {
                (0..tw).step_by(self.tiles).map(move |tx0| TileRun {
                    ty,
                    tx0,
                    nt: self.tiles.min(tw - tx0),
                })
            })
            .collect();
        let epi = TileEpilogue {
            bias: self.bias.as_ptr(),
            residual,
            leaky: self.leaky,
        };
        // bf16 weights over whole K pairs: the input transform writes V in bf16 straight away.
        let bf16_v = self.u[0].bf16().is_some_and(|b| 2 * b.kp == cs_in);
        runs.par_iter().for_each(|run| {
            let rows = n * n * run.nt;
            // A bf16 V takes half the floats, plus 32 rows of slack: AMX computes whole
            // 32-row blocks and drops the rows past the last tile.
            let vl = match bf16_v {
                true => (rows + 32) * cs_in / 2,
                false => rows * cs_in,
            };
            with_scratch(vl + rows * cs_out, |s| {
                let (v, mb) = s.split_at_mut(vl);
                // SAFETY: v and mb are sized as above; x is live and read-only; the output
                // pixels of this run's tiles are written by this task alone.
                unsafe {
                    match bf16_v {
                        true => self.products_bf16(&xv, run, v, mb),
                        false => self.products(&xv, run, v, mb),
                    }
                    self.output(mb.as_ptr(), run, &yv, &epi);
                }
            });
        });
        out
    }

    /// `M_ξ = V_ξ · U_ξ` for every transform point ξ of one tile run (V in f32).
    unsafe fn products(&self, x: &Nhwc, run: &TileRun, v: &mut [f32], mb: &mut [f32]) {
        let (cs_in, cs_out) = (x.cs, self.u[0].n);
        self.input(x, run, v.as_mut_ptr());
        for (xi, u) in self.u.iter().enumerate() {
            let seg = Seg {
                a: v.as_ptr().add(xi * run.nt * cs_in),
                lda: cs_in,
                b: u,
            };
            let c = mb.as_mut_ptr().add(xi * run.nt * cs_out);
            gemm(run.nt, &[seg], c, cs_out, &Epilogue::NONE);
        }
    }

    /// [`Self::products`] with V written in bf16 pairs by the input transform.
    unsafe fn products_bf16(&self, x: &Nhwc, run: &TileRun, v: &mut [f32], mb: &mut [f32]) {
        let (kp, cs_out) = (x.cs / 2, self.u[0].n);
        let vb = v.as_mut_ptr() as *mut u16;
        match self.kind {
            WinoKind::F2 => winograd::input_f2_bf16(x, run, Bf16V(vb)),
            WinoKind::F4 => winograd::input_f4_bf16(x, run, Bf16V(vb)),
            WinoKind::F6 => winograd::input_f6_bf16(x, run, Bf16V(vb)),
        }
        for (xi, u) in self.u.iter().enumerate() {
            let a = (vb as *const u32).add(xi * run.nt * kp);
            let c = mb.as_mut_ptr().add(xi * run.nt * cs_out);
            super::bf16::gemm_pairs(
                run.nt,
                a,
                u.bf16().expect("bf16 weights"),
                c,
                cs_out,
                &Epilogue::NONE,
            );
        }
    }

    unsafe fn input(&self, x: &Nhwc, run: &TileRun, v: *mut f32) {
        match self.kind {
            WinoKind::F2 => winograd::input_f2(x, run, v),
            WinoKind::F4 => winograd::input_f4(x, run, v),
            WinoKind::F6 => winograd::input_f6(x, run, v),
        }
    }

    unsafe fn output(&self, mb: *const f32, run: &TileRun, y: &Nhwc, e: &TileEpilogue) {
        match self.kind {
            WinoKind::F2 => winograd::output_f2(mb, run, y, e),
            WinoKind::F4 => winograd::output_f4(mb, run, y, e),
            WinoKind::F6 => winograd::output_f6(mb, run, y, e),
        }
    }
}

/// Floats per pixel of a conv output with `c` channels.
pub fn cs_of(c: usize) -> usize {
    pad_n(c)
}
