//! CPU reference convolution and the element-wise pieces around it, on planar `[C][H][W]` f32 tensors.
//!
//! A convolution is an im2col GEMM over bands of output pixels: the bands run in parallel (rayon) and
//! each calls `matrixmultiply::sgemm` (a well-kept, SIMD-dispatching GEMM) single-threaded.

use rayon::prelude::*;

/// LeakyReLU's default negative slope in PyTorch (`nn.LeakyReLU()`), used by every activation.
pub const LEAKY_SLOPE: f32 = 0.01;

/// The shape vocabulary every executor shares (one definition, `model::shape`, a leaf).
pub use crate::model::shape::{conv_out_size, ConvShape};

/// Output pixels per parallel band (bounds the im2col buffer to `cin·k²·BAND` floats).
const BAND: usize = 2048;

/// 2-D convolution of `shape` (padding `(k−1)/2`, zero borders, dilation 1, groups 1).
///
/// `input` is `[cin][h][w]`, `weight` is OIHW `[cout][cin][k][k]`; returns `[cout][oh][ow]` and
/// `(oh, ow)`. `bias` is added per output channel. 3×3 layers run as nine shifted GEMMs per output
/// row over a zero-padded copy of the input (no im2col buffer); 1×1 layers as one GEMM per band.
pub fn conv2d(
    input: &[f32],
    shape: &ConvShape,
    weight: &[f32],
    bias: Option<&[f32]>,
) -> (Vec<f32>, usize, usize) {
    // The GEMMs below index raw pointers from these sizes: check them once, here.
    assert_eq!(input.len(), shape.input_len(), "conv2d input size");
    assert_eq!(weight.len(), shape.weight_len(), "conv2d weight size");
    if let Some(b) = bias {
        assert_eq!(b.len(), shape.cout, "conv2d bias size");
    }
    let layer = Layer {
        input,
        weight,
        bias,
    };
    if shape.kernel == 3 {
        conv3x3_shifted(&layer, shape)
    } else if shape.kernel == 1 && shape.stride == 1 {
        conv1x1(&layer, shape)
    } else {
        conv2d_im2col(&layer, shape)
    }
}

/// The tensors of one convolution (sizes checked by [`conv2d`]).
struct Layer<'a> {
    input: &'a [f32],
    weight: &'a [f32],
    bias: Option<&'a [f32]>,
}

/// A raw pointer that rayon tasks share to write disjoint parts of one output.
#[derive(Clone, Copy)]
struct SharedOut(*mut f32);
// SAFETY: every task writes a disjoint set of elements (one output row per task).
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper, not the raw field).
    fn ptr(&self) -> *mut f32 {
        self.0
    }
}

/// 3×3 convolution (pad 1, stride 1 or 2): for each output row, nine GEMMs
/// `out[:, y, :] += W_tap[cout × cin] · in_pad[:, s·y + ky, kx + s·x]` on a zero-padded input copy,
/// with output rows spread over threads.
fn conv3x3_shifted(layer: &Layer<'_>, shape: &ConvShape) -> (Vec<f32>, usize, usize) {
    let (input, weight, bias) = (layer.input, layer.weight, layer.bias);
    let ConvShape {
        cin,
        cout,
        stride,
        in_h: h,
        in_w: w,
        ..
    } = *shape;
    let (oh, ow) = (shape.out_h(), shape.out_w());
    let (ph, pw) = (h + 2, w + 2);
    // Zero-padded input [cin][h+2][w+2].
    let mut padded = vec![0.0f32; cin * ph * pw];
    padded
        .par_chunks_mut(ph * pw)
        .enumerate()
        .for_each(|(c, plane)| {
            for y in 0..h {
                plane[(y + 1) * pw + 1..(y + 1) * pw + 1 + w]
                    .copy_from_slice(&input[(c * h + y) * w..(c * h + y + 1) * w]);
            }
        });
    // Per-tap weight matrices [tap][cout][cin].
    let mut taps = vec![0.0f32; 9 * cout * cin];
    for o in 0..cout {
        for i in 0..cin {
            for t in 0..9 {
                taps[(t * cout + o) * cin + i] = weight[(o * cin + i) * 9 + t];
            }
        }
    }
    let mut output = vec![0.0f32; cout * oh * ow];
    if let Some(b) = bias {
        output
            .par_chunks_mut(oh * ow)
            .zip(b.par_iter())
            .for_each(|(plane, &v)| plane.fill(v));
    }
    let out = SharedOut(output.as_mut_ptr());
    (0..oh).into_par_iter().for_each(|y| {
        for t in 0..9 {
            let (ky, kx) = (t / 3, t % 3);
            let b0 = (stride * y + ky) * pw + kx;
            // SAFETY: A = taps[t] [cout × cin] row-major; B = padded starting at row s·y+ky, column kx,
            // [cin × ow] with row stride ph·pw and column stride `stride` (inside the padded plane since
            // s·(ow−1) + 2 ≤ w + 1); C = output row y of every channel, [cout × ow] with row stride oh·ow —
            // row y belongs to this task alone.
            unsafe {
                matrixmultiply::sgemm(
                    cout,
                    cin,
                    ow,
                    1.0,
                    taps.as_ptr().add(t * cout * cin),
                    cin as isize,
                    1,
                    padded.as_ptr().add(b0),
                    (ph * pw) as isize,
                    stride as isize,
                    1.0,
                    out.ptr().add(y * ow),
                    (oh * ow) as isize,
                    1,
                );
            }
        }
    });
    (output, oh, ow)
}

/// 1×1 stride-1 convolution: one GEMM `out[cout × P] = W[cout × cin] · in[cin × P]` per band of
/// pixels, each band written in place (bands run in parallel).
fn conv1x1(layer: &Layer<'_>, shape: &ConvShape) -> (Vec<f32>, usize, usize) {
    let (input, weight, bias) = (layer.input, layer.weight, layer.bias);
    let ConvShape {
        cin,
        cout,
        in_h: h,
        in_w: w,
        ..
    } = *shape;
    let npix = h * w;
    let mut output = vec![0.0f32; cout * npix];
    if let Some(b) = bias {
        output
            .par_chunks_mut(npix)
            .zip(b.par_iter())
            .for_each(|(plane, &v)| plane.fill(v));
    }
    let out = SharedOut(output.as_mut_ptr());
    let band = 1024;
    (0..npix.div_ceil(band)).into_par_iter().for_each(|i| {
        let p0 = i * band;
        let np = band.min(npix - p0);
        // SAFETY: A = weight [cout × cin]; B = input columns p0..p0+np of [cin × npix]; C = output
        // columns p0..p0+np of [cout × npix] — a column band owned by this task alone.
        unsafe {
            matrixmultiply::sgemm(
                cout,
                cin,
                np,
                1.0,
                weight.as_ptr(),
                cin as isize,
                1,
                input.as_ptr().add(p0),
                npix as isize,
                1,
                1.0,
                out.ptr().add(p0),
                npix as isize,
                1,
            );
        }
    });
    (output, h, w)
}

/// Convolution as im2col + GEMM over bands of output pixels (1×1 stride-2 shortcuts).
fn conv2d_im2col(layer: &Layer<'_>, shape: &ConvShape) -> (Vec<f32>, usize, usize) {
    let (input, weight, bias) = (layer.input, layer.weight, layer.bias);
    let ConvShape {
        cin,
        cout,
        kernel,
        stride,
        in_h: h,
        in_w: w,
    } = *shape;
    let (oh, ow) = (shape.out_h(), shape.out_w());
    let npix = oh * ow;
    let kk = cin * kernel * kernel;
    let pad = ((kernel - 1) / 2) as isize;
    // Output as [band][cout][band_pixels]: each band owns a disjoint block, then it is scattered.
    let bands: Vec<(usize, usize)> = (0..npix)
        .step_by(BAND)
        .map(|s| (s, (s + BAND).min(npix)))
        .collect();
    let results: Vec<Vec<f32>> = bands
        .par_iter()
        .map(|&(p0, p1)| {
            let np = p1 - p0;
            // im2col block [kk][np] (row = cin·k² + ky·k + kx, matching OIHW's inner order).
            let cols: Vec<f32>;
            let b_ptr: &[f32] = if kernel == 1 && stride == 1 {
                // The input itself is the B matrix: rows = channels, stride h·w.
                &input[p0..]
            } else {
                let mut c = vec![0.0f32; kk * np];
                for ci in 0..cin {
                    let plane = &input[ci * h * w..(ci + 1) * h * w];
                    for ky in 0..kernel {
                        for kx in 0..kernel {
                            let row = (ci * kernel + ky) * kernel + kx;
                            let dst = &mut c[row * np..(row + 1) * np];
                            for (j, d) in dst.iter_mut().enumerate() {
                                let p = p0 + j;
                                let (oy, ox) = (p / ow, p % ow);
                                let iy = (oy * stride) as isize + ky as isize - pad;
                                let ix = (ox * stride) as isize + kx as isize - pad;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    *d = plane[iy as usize * w + ix as usize];
                                }
                            }
                        }
                    }
                }
                cols = c;
                &cols
            };
            let rsb = if kernel == 1 && stride == 1 {
                (h * w) as isize
            } else {
                np as isize
            };
            let mut out = vec![0.0f32; cout * np];
            // SAFETY: the pointers and strides describe matrices inside the slices above:
            // A = weight [cout × kk] row-major, B = [kk × np] with row stride rsb, C = [cout × np].
            unsafe {
                matrixmultiply::sgemm(
                    cout,
                    kk,
                    np,
                    1.0,
                    weight.as_ptr(),
                    kk as isize,
                    1,
                    b_ptr.as_ptr(),
                    rsb,
                    1,
                    0.0,
                    out.as_mut_ptr(),
                    np as isize,
                    1,
                );
            }
            if let Some(b) = bias {
                for (co, row) in out.chunks_mut(np).enumerate() {
                    row.iter_mut().for_each(|v| *v += b[co]);
                }
            }
            out
        })
        .collect();
    let mut output = vec![0.0f32; cout * npix];
    for (&(p0, p1), block) in bands.iter().zip(&results) {
        let np = p1 - p0;
        for co in 0..cout {
            output[co * npix + p0..co * npix + p1].copy_from_slice(&block[co * np..(co + 1) * np]);
        }
    }
    (output, oh, ow)
}

/// `x ← LeakyReLU(x)` with slope 0.01.
pub fn leaky_relu_inplace(x: &mut [f32]) {
    x.par_chunks_mut(1 << 16).for_each(|c| {
        for v in c {
            if *v < 0.0 {
                *v *= LEAKY_SLOPE;
            }
        }
    });
}

/// `x ← x + y`.
pub fn add_inplace(x: &mut [f32], y: &[f32]) {
    assert_eq!(x.len(), y.len());
    x.par_chunks_mut(1 << 16)
        .zip(y.par_chunks(1 << 16))
        .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
}

/// Bilinear resize of `[c][h][w]` to `[c][oh][ow]` with `align_corners=True` (PyTorch
/// `upsample_bilinear2d`): `src = o·(in−1)/(out−1)`, `i1 = min(i0+1, in−1)`, separable blend.
pub fn upsample_bilinear_align_corners(
    x: &[f32],
    c: usize,
    h: usize,
    w: usize,
    oh: usize,
    ow: usize,
) -> Vec<f32> {
    let coords = |o: usize, input: usize, out: usize| -> (usize, usize, f32) {
        if out <= 1 || input <= 1 {
            return (0, 0, 0.0);
        }
        let scale = (input - 1) as f32 / (out - 1) as f32;
        let src = o as f32 * scale;
        let i0 = (src.floor() as usize).min(input - 1);
        let i1 = (i0 + 1).min(input - 1);
        (i0, i1, src - i0 as f32)
    };
    let ys: Vec<_> = (0..oh).map(|o| coords(o, h, oh)).collect();
    let xs: Vec<_> = (0..ow).map(|o| coords(o, w, ow)).collect();
    let mut out = vec![0.0f32; c * oh * ow];
    out.par_chunks_mut(oh * ow)
        .enumerate()
        .for_each(|(ch, dst)| {
            let plane = &x[ch * h * w..(ch + 1) * h * w];
            for (oy, &(y0, y1, ly)) in ys.iter().enumerate() {
                for (ox, &(x0, x1, lx)) in xs.iter().enumerate() {
                    let v00 = plane[y0 * w + x0];
                    let v01 = plane[y0 * w + x1];
                    let v10 = plane[y1 * w + x0];
                    let v11 = plane[y1 * w + x1];
                    // PyTorch: h0lambda*(w0lambda*v00 + w1lambda*v01) + h1lambda*(w0lambda*v10 + w1lambda*v11)
                    dst[oy * ow + ox] = (1.0 - ly) * ((1.0 - lx) * v00 + lx * v01)
                        + ly * ((1.0 - lx) * v10 + lx * v11);
                }
            }
        });
    out
}

/// Index of the largest of `logits[c][p]` over c for every pixel p; the lowest index wins ties.
pub fn argmax_channels(logits: &[f32], classes: usize, npix: usize) -> Vec<u32> {
    (0..npix)
        .into_par_iter()
        .map(|p| {
            let mut best = 0u32;
            let mut best_v = logits[p];
            for c in 1..classes {
                let v = logits[c * npix + p];
                if v > best_v {
                    best_v = v;
                    best = c as u32;
                }
            }
            best
        })
        .collect()
}
