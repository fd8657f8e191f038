//! The convolution's forward, data gradient and weight gradient as GEMMs on the fast executor's
//! microkernel (`cpu::fast::gemm::gemm_panels`), on the training's planar `[B][C][H][W]` f32
//! tensors. All three are one shape of sum, a *tap convolution*: for each output row `a` and
//! column `b`,
//!
//! `out[r][a][b] = Σ_taps Σ_i w[r][tap][i] · src[i][s·a + dy_tap][s·b + dx_tap]`
//!
//! over a zero-padded source, so that every read is inside it:
//! - the forward is one, with the kernel's taps over the input padded by the model's padding;
//! - the data gradient at stride 1 is one over the output gradient padded by `k − 1 − pad`, with
//!   the transposed, flipped weights; at stride 2 it splits the input gradient by the parity of
//!   its row and column, and each of the four parities is a tap convolution with the taps that
//!   reach it (written at every other row and column);
//! - the weight gradient is the same pairs summed the other way: `dw[r][tap][i] = Σ dy[r][a][b] ·
//!   src[i][s·a + dy][s·b + dx]`, a GEMM whose reduction runs along output rows.
//!
//! The GEMM packs what it streams (32 output columns of the im2col matrix, or 32 output channels
//! of the transposed output gradient) per task, so packing costs one pass over the data per
//! 12 output rows of the product; rayon runs the tasks over output rows.

use rayon::prelude::*;

use crate::cpu::fast::gemm::{gemm_panels, NR};
use crate::cpu::fast::simd::{with_scratch, SendPtr};
use crate::model::shape::ConvShape;
use crate::train::fast::gemm::gemm_chunked;
use crate::train::fast::planes::Planes;
use crate::train::fast::winograd;

/// Output columns per task of a tap convolution (whole panels of [`NR`]).
const COLUMNS_PER_TASK: usize = 8 * NR;

/// Pixels of one reduction chunk of the weight gradient (the packed output gradient's rows).
const WEIGHT_CHUNK: usize = 256;

/// The source planes of a convolution of `x` (a pointwise shape as one row of pixels), zero-padded
/// into `store` when the shape pads; and the output's (rows, columns) in the same arrangement.
fn source_planes<'a>(
    x: &'a [f32],
    batch: usize,
    shape: &ConvShape,
    store: &'a mut Vec<f32>,
) -> (Planes<'a>, (usize, usize)) {
    let (oh, ow) = (shape.out_h(), shape.out_w());
    let (src_hw, out) = match is_pointwise(shape) {
        true => ((1, shape.in_h * shape.in_w), (1, oh * ow)),
        false => ((shape.in_h, shape.in_w), (oh, ow)),
    };
    let input = Planes {
        data: x,
        batch,
        channels: shape.cin,
        h: src_hw.0,
        w: src_hw.1,
    };
    let pad = shape.pad();
    if pad == 0 {
        return (input, out);
    }
    *store = padded(input, pad);
    let src = Planes {
        data: store.as_slice(),
        h: input.h + 2 * pad,
        w: input.w + 2 * pad,
        ..input
    };
    (src, out)
}

/// `x` with `pad` zero rows and columns on every side.
pub fn padded(x: Planes, pad: usize) -> Vec<f32> {
    let (ph, pw) = (x.h + 2 * pad, x.w + 2 * pad);
    let mut out = vec![0.0f32; x.batch * x.channels * ph * pw];
    out.par_chunks_mut(ph * pw)
        .enumerate()
        .for_each(|(plane, dst)| {
            let (n, c) = (plane / x.channels, plane % x.channels);
            for y in 0..x.h {
                let at = (y + pad) * pw + pad;
                dst[at..at + x.w].copy_from_slice(x.row(n, c, y));
            }
        });
    out
}

/// The geometry of one tap convolution: the taps' offsets into the source, the source stride, the
/// output grid, and where its values land in the destination.
#[derive(Clone, Debug)]
pub struct TapConv<'a> {
    /// `(row, column)` offset of each tap in the source.
    pub taps: &'a [(usize, usize)],
    /// `[rows][taps][source channels]`.
    pub weights: &'a [f32],
    /// Output channels.
    pub rows: usize,
    /// Source stride.
    pub stride: usize,
    /// Output rows and columns of this convolution.
    pub out: (usize, usize),
    /// The destination's spacing and first row and column: value `(a, b)` goes to
    /// `(step·a + first.0, step·b + first.1)`.
    pub step: usize,
    /// See [`TapConv::step`].
    pub first: (usize, usize),
}

/// A destination `[batch][rows][h][w]` written by parallel tasks, each to its own output rows.
#[derive(Clone, Copy)]
pub struct Dest {
    /// First float.
    pub ptr: SendPtr,
    /// Rows of a destination plane.
    pub h: usize,
    /// Columns of a destination plane.
    pub w: usize,
}

/// Packs 32 output columns `b0..b0 + valid` of the im2col matrix (`[taps·cin][NR]`, zero past
/// `valid`) for output row `a` of image `n`.
fn pack_columns(
    src: Planes,
    tc: &TapConv,
    (n, a, b0, valid): (usize, usize, usize, usize),
    panel: &mut [f32],
) {
    let s = tc.stride;
    for (t, &(dy, dx)) in tc.taps.iter().enumerate() {
        for i in 0..src.channels {
            let dst = &mut panel[(t * src.channels + i) * NR..][..NR];
            let row = src.row(n, i, s * a + dy);
            let from = s * b0 + dx;
            if s == 1 {
                dst[..valid].copy_from_slice(&row[from..from + valid]);
            } else {
                for (j, d) in dst[..valid].iter_mut().enumerate() {
                    *d = row[from + s * j];
                }
            }
            dst[valid..].fill(0.0);
        }
    }
}

/// Runs `tc` over every image of `src`, writing `bias + sums` into `dest`.
///
/// Each task is one output row's run of up to `COLUMNS_PER_TASK` columns: per panel of 32
/// columns it packs the im2col panel and multiplies the whole weight matrix by it into a tile,
/// then stores the tile's valid columns at their places.
pub fn tap_conv(src: Planes, tc: &TapConv, bias: Option<&[f32]>, dest: Dest) {
    let (oh, ow) = tc.out;
    if tc.taps.is_empty() || oh == 0 || ow == 0 {
        return;
    }
    let k = tc.taps.len() * src.channels;
    debug_assert_eq!(tc.weights.len(), tc.rows * k);
    let runs = ow.div_ceil(COLUMNS_PER_TASK);
    (0..src.batch * oh * runs).into_par_iter().for_each(|task| {
        let (n, rest) = (task / (oh * runs), task % (oh * runs));
        let (a, run) = (rest / runs, rest % runs);
        with_scratch(k * NR + 2 * tc.rows * NR, |scratch| {
            let (panel, tiles) = scratch.split_at_mut(k * NR);
            let (tile, part) = tiles.split_at_mut(tc.rows * NR);
            let end = ((run + 1) * COLUMNS_PER_TASK).min(ow);
            let mut b0 = run * COLUMNS_PER_TASK;
            while b0 < end {
                let valid = NR.min(end - b0);
                pack_columns(src, tc, (n, a, b0, valid), panel);
                gemm_chunked(tc.rows, (tc.weights, k), panel, k, tile, part, false);
                store_tile(tile, tc, bias, dest, (n, a, b0, valid));
                b0 += valid;
            }
        })
    });
}

/// Writes a tile's first `valid` columns (plus the bias) to their places in `dest`.
fn store_tile(
    tile: &[f32],
    tc: &TapConv,
    bias: Option<&[f32]>,
    dest: Dest,
    (n, a, b0, valid): (usize, usize, usize, usize),
) {
    let y = tc.step * a + tc.first.0;
    for r in 0..tc.rows {
        let add = bias.map_or(0.0, |b| b[r]);
        let row = ((n * tc.rows + r) * dest.h + y) * dest.w;
        for (j, &v) in tile[r * NR..r * NR + valid].iter().enumerate() {
            let x = tc.step * (b0 + j) + tc.first.1;
            // SAFETY: (y, x) lies in the destination plane; this task alone writes output row a
            // of this convolution, and the destination rows of different `a` differ.
            unsafe { *dest.ptr.get().add(row + x) = v + add };
        }
    }
}

/// The taps of a `k×k` kernel in OIHW order, `(ty, tx)`.
fn kernel_taps(k: usize) -> Vec<(usize, usize)> {
    (0..k * k).map(|t| (t / k, t % k)).collect()
}

/// Whether the convolution runs as Winograd F(2×2, 3×3) (3×3, stride 1, padding 1).
fn is_winograd(shape: &ConvShape) -> bool {
    shape.kernel == 3 && shape.stride == 1 && shape.pad() == 1
}

/// The OIHW `[cin][cout][3][3]` weight of the data gradient of a 3×3 stride-1 convolution:
/// `w'[i][o][ty][tx] = w[o][i][2 − ty][2 − tx]`.
fn flipped_transpose(weight: &[f32], shape: &ConvShape) -> Vec<f32> {
    let (cin, cout) = (shape.cin, shape.cout);
    let mut w = vec![0.0f32; weight.len()];
    for o in 0..cout {
        for i in 0..cin {
            for t in 0..9 {
                w[(i * cout + o) * 9 + t] = weight[(o * cin + i) * 9 + 8 - t];
            }
        }
    }
    w
}

/// Whether the convolution is a plain matrix product over each image's pixels (1×1, stride 1),
/// so that an image can be taken as one row of `h·w` pixels.
fn is_pointwise(shape: &ConvShape) -> bool {
    shape.kernel == 1 && shape.stride == 1
}

/// `y = conv(x, weight) + bias` (OIHW weight, `[batch][cin][h][w]` in, `[batch][cout][oh][ow]` out).
pub fn forward(
    x: &[f32],
    batch: usize,
    shape: &ConvShape,
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    if is_winograd(shape) {
        let x = Planes {
            data: x,
            batch,
            channels: shape.cin,
            h: shape.in_h,
            w: shape.in_w,
        };
        return winograd::conv3x3(x, weight, shape.cout, bias);
    }
    let (oh, ow) = (shape.out_h(), shape.out_w());
    let mut y = vec![0.0f32; batch * shape.cout * oh * ow];
    // [cout][taps][cin] from OIHW.
    let taps = kernel_taps(shape.kernel);
    let mut w = vec![0.0f32; weight.len()];
    for o in 0..shape.cout {
        for i in 0..shape.cin {
            for t in 0..taps.len() {
                w[(o * taps.len() + t) * shape.cin + i] =
                    weight[(o * shape.cin + i) * taps.len() + t];
            }
        }
    }
    let mut store = vec![];
    let (src, out) = source_planes(x, batch, shape, &mut store);
    let tc = TapConv {
        taps: &taps,
        weights: &w,
        rows: shape.cout,
        stride: shape.stride,
        out,
        step: 1,
        first: (0, 0),
    };
    let dest = Dest {
        ptr: SendPtr(y.as_mut_ptr()),
        h: out.0,
        w: out.1,
    };
    tap_conv(src, &tc, bias, dest);
    y
}

/// The gradient of [`forward`]'s input from the output's gradient `dy`.
pub fn input_gradient(dy: &[f32], batch: usize, shape: &ConvShape, weight: &[f32]) -> Vec<f32> {
    if is_winograd(shape) {
        let grad = Planes {
            data: dy,
            batch,
            channels: shape.cout,
            h: shape.out_h(),
            w: shape.out_w(),
        };
        return winograd::conv3x3(grad, &flipped_transpose(weight, shape), shape.cin, None);
    }
    let (oh, ow) = (shape.out_h(), shape.out_w());
    let (k, s, p) = (shape.kernel, shape.stride, shape.pad());
    let mut dx = vec![0.0f32; batch * shape.input_len()];
    let (dy_hw, dx_hw) = match is_pointwise(shape) {
        true => ((1, oh * ow), (1, shape.in_h * shape.in_w)),
        false => ((oh, ow), (shape.in_h, shape.in_w)),
    };
    let grad = Planes {
        data: dy,
        batch,
        channels: shape.cout,
        h: dy_hw.0,
        w: dy_hw.1,
    };
    // Output gradient padded so that every tap's offset is ≥ 0 and every read inside.
    let pd = k - 1 - p;
    let store;
    let src = if pd == 0 {
        grad
    } else {
        store = padded(grad, pd);
        Planes {
            data: &store,
            h: grad.h + 2 * pd,
            w: grad.w + 2 * pd,
            ..grad
        }
    };
    let dest = Dest {
        ptr: SendPtr(dx.as_mut_ptr()),
        h: dx_hw.0,
        w: dx_hw.1,
    };
    // One tap convolution per parity (ry, rx) of the input position; at stride 1 the one parity.
    for ry in 0..s {
        for rx in 0..s {
            // Input row s·a + ry is reached by tap ty from output row a + (ry + p − ty)/s.
            let reach = |r: usize, t: usize| {
                let d = (r + p) as isize - t as isize;
                (d.rem_euclid(s as isize) == 0).then(|| (d / s as isize + pd as isize) as usize)
            };
            let mut taps = vec![];
            let mut which = vec![];
            for (t, (ty, tx)) in kernel_taps(k).into_iter().enumerate() {
                if let (Some(oy), Some(ox)) = (reach(ry, ty), reach(rx, tx)) {
                    taps.push((oy, ox));
                    which.push(t);
                }
            }
            // [cin][taps][cout]: the transposed weights of the taps that reach this parity.
            let mut w = vec![0.0f32; shape.cin * which.len() * shape.cout];
            for i in 0..shape.cin {
                for (j, &t) in which.iter().enumerate() {
                    for o in 0..shape.cout {
                        w[(i * which.len() + j) * shape.cout + o] =
                            weight[(o * shape.cin + i) * k * k + t];
                    }
                }
            }
            let tc = TapConv {
                taps: &taps,
                weights: &w,
                rows: shape.cin,
                stride: 1,
                out: ((dx_hw.0 + s - 1 - ry) / s, (dx_hw.1 + s - 1 - rx) / s),
                step: s,
                first: (ry, rx),
            };
            tap_conv(src, &tc, None, dest);
        }
    }
    dx
}

/// The source of the weight gradient's GEMM: each tap's A rows (one per input channel) read
/// contiguously along output columns. At stride 1 that is the padded input itself; at stride 2
/// the padded input is split by row and column parity first, so that tap `(dy, dx)` reads parity
/// `(dy % 2, dx % 2)` at `(a + dy/2, b + dx/2)`.
struct Phases<'a> {
    data: std::borrow::Cow<'a, [f32]>,
    /// Rows and columns of one phase plane.
    h: usize,
    w: usize,
    stride: usize,
    batch: usize,
    channels: usize,
}

impl<'a> Phases<'a> {
    fn new(src: Planes<'a>, stride: usize) -> Phases<'a> {
        let (h, w) = (src.h.div_ceil(stride), src.w.div_ceil(stride));
        let (batch, channels) = (src.batch, src.channels);
        if stride == 1 {
            let data = std::borrow::Cow::Borrowed(src.data);
            return Phases {
                data,
                h,
                w,
                stride,
                batch,
                channels,
            };
        }
        let planes = batch * channels;
        let mut data = vec![0.0f32; stride * stride * planes * h * w];
        data.par_chunks_mut(h * w)
            .enumerate()
            .for_each(|(idx, dst)| {
                let (phase, plane) = (idx / planes, idx % planes);
                let (py, px) = (phase / stride, phase % stride);
                let (n, c) = (plane / channels, plane % channels);
                for (u, out) in dst.chunks_mut(w).enumerate() {
                    let y = stride * u + py;
                    if y >= src.h {
                        break;
                    }
                    let row = src.row(n, c, y);
                    for (v, o) in out.iter_mut().enumerate() {
                        if let Some(&val) = row.get(stride * v + px) {
                            *o = val;
                        }
                    }
                }
            });
        let data = std::borrow::Cow::Owned(data);
        Phases {
            data,
            h,
            w,
            stride,
            batch,
            channels,
        }
    }

    /// The first float of tap `(dy, dx)`'s A row for channel 0 of image `n`, output row `a`,
    /// column `b0`; channel `i` is `i · plane()` further.
    fn at(&self, (dy, dx): (usize, usize), n: usize, a: usize, b0: usize) -> usize {
        let s = self.stride;
        let phase = (dy % s) * s + dx % s;
        let plane0 = (phase * self.batch + n) * self.channels;
        plane0 * self.plane() + (a + dy / s) * self.w + b0 + dx / s
    }

    fn plane(&self) -> usize {
        self.h * self.w
    }
}

/// Packs `dy[n][·][a][b0..b0 + kc]` transposed into panels `[cout_pad / NR][kc][NR]` (zero past
/// the real channels).
fn pack_grad_rows(dy: Planes, (n, a, b0, kc): (usize, usize, usize, usize), panels: &mut [f32]) {
    let cp = panels.len() / kc;
    for j in 0..cp / NR {
        let panel = &mut panels[j * kc * NR..][..kc * NR];
        for l in 0..NR {
            let o = j * NR + l;
            if o >= dy.channels {
                panel[l..].iter_mut().step_by(NR).for_each(|v| *v = 0.0);
                continue;
            }
            let row = &dy.row(n, o, a)[b0..b0 + kc];
            for (kk, &v) in row.iter().enumerate() {
                panel[kk * NR + l] = v;
            }
        }
    }
}

/// The gradients of [`forward`]'s OIHW weight and of its bias (`Σ dy` per output channel).
pub fn weight_gradient(
    x: &[f32],
    batch: usize,
    shape: &ConvShape,
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let mut store = vec![];
    let (src, out) = source_planes(x, batch, shape, &mut store);
    let phases = Phases::new(src, shape.stride);
    let grad = Planes {
        data: dy,
        batch,
        channels: shape.cout,
        h: out.0,
        w: out.1,
    };
    let taps = kernel_taps(shape.kernel);
    let cp = shape.cout.div_ceil(NR) * NR;
    let acc_len = taps.len() * shape.cin * cp;
    // Chunks of one output row's columns, in order; each group of chunks sums into its own copy.
    let chunks_per_row = out.1.div_ceil(WEIGHT_CHUNK);
    let chunks = batch * out.0 * chunks_per_row;
    let groups = (2 * rayon::current_num_threads()).min(chunks).max(1);
    let acc = (0..groups)
        .into_par_iter()
        .map(|g| {
            let mut acc = vec![0.0f32; acc_len];
            let mut part = vec![0.0f32; acc_len];
            let mut panels = vec![0.0f32; WEIGHT_CHUNK * cp];
            for chunk in g * chunks / groups..(g + 1) * chunks / groups {
                let (row, c) = (chunk / chunks_per_row, chunk % chunks_per_row);
                let (n, a) = (row / out.0, row % out.0);
                let b0 = c * WEIGHT_CHUNK;
                let kc = WEIGHT_CHUNK.min(out.1 - b0);
                let panels = &mut panels[..kc * cp];
                pack_grad_rows(grad, (n, a, b0, kc), panels);
                for (t, &tap) in taps.iter().enumerate() {
                    let a0 = phases.at(tap, n, a, b0);
                    // SAFETY: rows i < cin of A start `i·plane` after a0 and hold kc floats
                    // inside the phase plane (the forward's reads, shifted by whole phases); the
                    // panels hold cp·kc floats; the partial sums cin rows of cp floats per tap.
                    unsafe {
                        gemm_panels(
                            shape.cin,
                            (phases.data.as_ptr().add(a0), phases.plane()),
                            panels.as_ptr(),
                            (kc, cp),
                            (part.as_mut_ptr().add(t * shape.cin * cp), cp),
                            false,
                        )
                    };
                }
                // Each chunk's sums added apart (shorter f32 sums; their length here did not
                // change the errors measured, the forward's did).
                acc.iter_mut().zip(&part).for_each(|(s, &p)| *s += p);
            }
            acc
        })
        .reduce_with(|mut a, b| {
            a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
            a
        })
        .unwrap_or_else(|| vec![0.0; acc_len]);
    let mut dw = vec![0.0f32; shape.weight_len()];
    for o in 0..shape.cout {
        for i in 0..shape.cin {
            for t in 0..taps.len() {
                dw[(o * shape.cin + i) * taps.len() + t] = acc[(t * shape.cin + i) * cp + o];
            }
        }
    }
    (dw, bias_gradient(grad))
}

/// `Σ_n Σ_p dy[n][o][p]` per channel, in f64 lanes.
fn bias_gradient(dy: Planes) -> Vec<f32> {
    (0..dy.channels)
        .into_par_iter()
        .map(|o| {
            (0..dy.batch)
                .map(|n| {
                    let start = (n * dy.channels + o) * dy.plane();
                    super::lane_sum(&dy.data[start..start + dy.plane()], |v| v as f64)
                })
                .sum::<f64>() as f32
        })
        .collect()
}
