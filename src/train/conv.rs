//! The plain convolution and its backward, with the model's conventions ([`ConvShape`]: square
//! kernel, padding `(k − 1) / 2` with zeros, one stride for both axes, dilation 1, groups 1; an
//! optional bias per output channel), over a batch of planar images.
//!
//! Every output value is a sum over taps; the backward visits the same (output, input) pairs:
//! `dx[i] += w · dy[o]`, `dw += x[i] · dy[o]`, `db = Σ dy`. Planes are independent, so the passes
//! run in parallel over output planes (forward, weight) or input planes (data).

use rayon::prelude::*;

use crate::error::Result;
use crate::model::shape::ConvShape;
use crate::train::dims::check_len;
use crate::train::float::Float;

/// The gradients of one convolution.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvGrads<T> {
    /// Of the input, `[batch][cin][in_h][in_w]`.
    pub input: Vec<T>,
    /// Of the OIHW weight.
    pub weight: Vec<T>,
    /// Of the bias (`Σ dy` per output channel; unused by a layer without bias).
    pub bias: Vec<T>,
}

/// The output positions `lo..hi` along one axis whose input position `stride·o + tap − pad`
/// falls inside `0..in_len`.
fn tap_span(tap: usize, shape: &ConvShape, in_len: usize, out_len: usize) -> (usize, usize) {
    let (pad, stride) = (shape.pad(), shape.stride);
    let lo = if tap >= pad {
        0
    } else {
        (pad - tap).div_ceil(stride)
    };
    let hi = if in_len + pad > tap {
        ((in_len - 1 + pad - tap) / stride + 1).min(out_len)
    } else {
        0
    };
    (lo, hi.max(lo))
}

/// Calls `visit(output index, input index)` for every pair of plane positions that tap `(ky, kx)`
/// connects.
fn for_each_tap_pair(shape: &ConvShape, ky: usize, kx: usize, mut visit: impl FnMut(usize, usize)) {
    let (oh, ow) = (shape.out_h(), shape.out_w());
    let (y0, y1) = tap_span(ky, shape, shape.in_h, oh);
    let (x0, x1) = tap_span(kx, shape, shape.in_w, ow);
    let (pad, s) = (shape.pad(), shape.stride);
    for oy in y0..y1 {
        let iy = s * oy + ky - pad;
        for ox in x0..x1 {
            let ix = s * ox + kx - pad;
            visit(oy * ow + ox, iy * shape.in_w + ix);
        }
    }
}

/// Index of `weight[o][i][ky][kx]` in OIHW.
fn weight_index(shape: &ConvShape, o: usize, i: usize, ky: usize, kx: usize) -> usize {
    ((o * shape.cin + i) * shape.kernel + ky) * shape.kernel + kx
}

fn check_sizes<T>(x: &[T], batch: usize, shape: &ConvShape, weight: &[T]) -> Result<()> {
    check_len("conv input", batch * shape.input_len(), x.len())?;
    check_len("conv weight", shape.weight_len(), weight.len())
}

/// `y = conv(x, weight) + bias` for a batch: `x` is `[batch][cin][in_h][in_w]`, the result
/// `[batch][cout][out_h][out_w]`.
pub fn conv2d_forward<T: Float>(
    x: &[T],
    batch: usize,
    shape: &ConvShape,
    weight: &[T],
    bias: Option<&[T]>,
) -> Result<Vec<T>> {
    check_sizes(x, batch, shape, weight)?;
    if let Some(b) = bias {
        check_len("conv bias", shape.cout, b.len())?;
    }
    let (in_plane, out_plane) = (shape.in_h * shape.in_w, shape.out_h() * shape.out_w());
    let mut y = vec![T::ZERO; batch * shape.output_len()];
    y.par_chunks_mut(out_plane)
        .enumerate()
        .for_each(|(plane, out)| {
            let (n, o) = (plane / shape.cout, plane % shape.cout);
            out.fill(bias.map_or(T::ZERO, |b| b[o]));
            for i in 0..shape.cin {
                let xin = &x[(n * shape.cin + i) * in_plane..][..in_plane];
                for ky in 0..shape.kernel {
                    for kx in 0..shape.kernel {
                        let w = weight[weight_index(shape, o, i, ky, kx)];
                        for_each_tap_pair(shape, ky, kx, |po, pi| out[po] += w * xin[pi]);
                    }
                }
            }
        });
    Ok(y)
}

/// The gradients of [`conv2d_forward`] given the output's gradient `dy`.
pub fn conv2d_backward<T: Float>(
    x: &[T],
    batch: usize,
    shape: &ConvShape,
    weight: &[T],
    dy: &[T],
) -> Result<ConvGrads<T>> {
    check_sizes(x, batch, shape, weight)?;
    check_len("conv output gradient", batch * shape.output_len(), dy.len())?;
    Ok(ConvGrads {
        input: input_gradient(batch, shape, weight, dy),
        weight: weight_gradient(x, batch, shape, dy),
        bias: bias_gradient(batch, shape, dy),
    })
}

/// `dx[n][i] = Σ_o Σ_taps w[o][i][tap] · dy[n][o]` (scattered back through each tap).
fn input_gradient<T: Float>(batch: usize, shape: &ConvShape, weight: &[T], dy: &[T]) -> Vec<T> {
    let (in_plane, out_plane) = (shape.in_h * shape.in_w, shape.out_h() * shape.out_w());
    let mut dx = vec![T::ZERO; batch * shape.input_len()];
    dx.par_chunks_mut(in_plane)
        .enumerate()
        .for_each(|(plane, din)| {
            let (n, i) = (plane / shape.cin, plane % shape.cin);
            for o in 0..shape.cout {
                let dout = &dy[(n * shape.cout + o) * out_plane..][..out_plane];
                for ky in 0..shape.kernel {
                    for kx in 0..shape.kernel {
                        let w = weight[weight_index(shape, o, i, ky, kx)];
                        for_each_tap_pair(shape, ky, kx, |po, pi| din[pi] += w * dout[po]);
                    }
                }
            }
        });
    dx
}

/// `dw[o][i][tap] = Σ_n Σ_pairs x[n][i][pi] · dy[n][o][po]`.
fn weight_gradient<T: Float>(x: &[T], batch: usize, shape: &ConvShape, dy: &[T]) -> Vec<T> {
    let (in_plane, out_plane) = (shape.in_h * shape.in_w, shape.out_h() * shape.out_w());
    let per_out = shape.cin * shape.taps();
    let mut dw = vec![T::ZERO; shape.weight_len()];
    dw.par_chunks_mut(per_out).enumerate().for_each(|(o, dwo)| {
        for n in 0..batch {
            let dout = &dy[(n * shape.cout + o) * out_plane..][..out_plane];
            for i in 0..shape.cin {
                let xin = &x[(n * shape.cin + i) * in_plane..][..in_plane];
                for ky in 0..shape.kernel {
                    for kx in 0..shape.kernel {
                        let mut sum = T::ZERO;
                        for_each_tap_pair(shape, ky, kx, |po, pi| sum += xin[pi] * dout[po]);
                        dwo[(i * shape.kernel + ky) * shape.kernel + kx] += sum;
                    }
                }
            }
        }
    });
    dw
}

/// `db[o] = Σ_n Σ_p dy[n][o][p]`.
fn bias_gradient<T: Float>(batch: usize, shape: &ConvShape, dy: &[T]) -> Vec<T> {
    let out_plane = shape.out_h() * shape.out_w();
    (0..shape.cout)
        .map(|o| {
            (0..batch)
                .map(|n| {
                    dy[(n * shape.cout + o) * out_plane..][..out_plane]
                        .iter()
                        .copied()
                        .sum::<T>()
                })
                .sum()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(kernel: usize, stride: usize, in_h: usize, in_w: usize) -> ConvShape {
        ConvShape {
            cin: 3,
            cout: 4,
            kernel,
            stride,
            in_h,
            in_w,
        }
    }

    /// The f32 forward agrees with the CPU reference's GEMM convolution (a different summation
    /// order, so to rounding).
    #[test]
    fn forward_matches_the_cpu_reference() {
        let mut rng = crate::model::random::Rng::new(3);
        for (k, s, h, w) in [(1, 1, 5, 7), (1, 2, 5, 7), (3, 1, 6, 5), (3, 2, 7, 9)] {
            let sh = shape(k, s, h, w);
            let x: Vec<f32> = (0..sh.input_len())
                .map(|_| rng.uniform(-1.0, 1.0))
                .collect();
            let wt: Vec<f32> = (0..sh.weight_len())
                .map(|_| rng.uniform(-1.0, 1.0))
                .collect();
            let b: Vec<f32> = (0..sh.cout).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let ours = conv2d_forward(&x, 1, &sh, &wt, Some(&b)).unwrap();
            let (theirs, _, _) = crate::cpu::conv::conv2d(&x, &sh, &wt, Some(&b));
            for (a, b) in ours.iter().zip(&theirs) {
                assert!((a - b).abs() < 1e-5, "k{k} s{s}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn spans_cover_exactly_the_inside_taps() {
        for (k, s, n) in [(3, 1, 5), (3, 2, 5), (3, 2, 6), (1, 2, 7), (3, 1, 1)] {
            let sh = shape(k, s, n, n);
            let out = sh.out_h();
            for tap in 0..k {
                let (lo, hi) = tap_span(tap, &sh, n, out);
                for o in 0..out {
                    let i = (s * o + tap) as isize - sh.pad() as isize;
                    let inside = i >= 0 && (i as usize) < n;
                    assert_eq!(
                        inside,
                        (lo..hi).contains(&o),
                        "k{k} s{s} n{n} tap{tap} o{o}"
                    );
                }
            }
        }
    }
}
