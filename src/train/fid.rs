//! The FID decoder's two steps and their backward: the bilinear upsample with `align_corners=True`
//! (the model's `F.interpolate`), whose backward scatters each output gradient to the four input
//! pixels it was blended from with the same weights, and the channel concatenation, whose backward
//! hands each input its slice of channels.

use crate::error::Result;
use crate::train::dims::{check_len, Dims};
use crate::train::float::Float;

/// One output coordinate's two source positions and the weight of the second (PyTorch's
/// `align_corners=True` rule: `src = o · (in − 1)/(out − 1)`, `i1 = min(i0 + 1, in − 1)`), as the
/// CPU reference forward computes it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Blend<T> {
    first: usize,
    second: usize,
    weight_second: T,
}

/// The source step per output coordinate, `(in − 1)/(out − 1)` in `T` (0 where either side has one
/// coordinate); the GPU's upsample backward takes the f32 value from here.
pub fn align_corners_scale<T: Float>(input: usize, out: usize) -> T {
    if out > 1 && input > 1 {
        T::from_usize(input - 1) / T::from_usize(out - 1)
    } else {
        T::ZERO
    }
}

fn blends<T: Float>(input: usize, out: usize) -> Vec<Blend<T>> {
    let scale = align_corners_scale::<T>(input, out);
    (0..out)
        .map(|o| {
            let src = T::from_usize(o) * scale;
            let first = (src.floor().to_f64() as usize).min(input - 1);
            Blend {
                first,
                second: (first + 1).min(input - 1),
                weight_second: src - T::from_usize(first),
            }
        })
        .collect()
}

/// Bilinear resize of `x` (`dims`) to `out_h × out_w`, `align_corners=True`.
pub fn upsample_forward<T: Float>(
    x: &[T],
    dims: Dims,
    out_h: usize,
    out_w: usize,
) -> Result<Vec<T>> {
    check_len("upsample input", dims.len(), x.len())?;
    let (ys, xs) = (
        blends::<T>(dims.height, out_h),
        blends::<T>(dims.width, out_w),
    );
    let mut y = Vec::with_capacity(dims.batch * dims.channels * out_h * out_w);
    for plane in x
        .chunks(dims.plane().max(1))
        .take(dims.batch * dims.channels)
    {
        for by in &ys {
            let (r0, r1) = (
                &plane[by.first * dims.width..],
                &plane[by.second * dims.width..],
            );
            let ly = by.weight_second;
            for bx in &xs {
                let lx = bx.weight_second;
                let top = (T::ONE - lx) * r0[bx.first] + lx * r0[bx.second];
                let bottom = (T::ONE - lx) * r1[bx.first] + lx * r1[bx.second];
                y.push((T::ONE - ly) * top + ly * bottom);
            }
        }
    }
    Ok(y)
}

/// The gradient of [`upsample_forward`]'s input (`dims`) from the output's gradient `dy`
/// (`out_h × out_w`): each `dy` value added to its four source pixels with its blend weights.
pub fn upsample_backward<T: Float>(
    dy: &[T],
    dims: Dims,
    out_h: usize,
    out_w: usize,
) -> Result<Vec<T>> {
    check_len(
        "upsample output gradient",
        dims.batch * dims.channels * out_h * out_w,
        dy.len(),
    )?;
    let (ys, xs) = (
        blends::<T>(dims.height, out_h),
        blends::<T>(dims.width, out_w),
    );
    let mut dx = vec![T::ZERO; dims.len()];
    let out_plane = out_h * out_w;
    for (plane, dout) in dx
        .chunks_mut(dims.plane().max(1))
        .zip(dy.chunks(out_plane.max(1)))
    {
        for (oy, by) in ys.iter().enumerate() {
            let ly = by.weight_second;
            for (ox, bx) in xs.iter().enumerate() {
                let lx = bx.weight_second;
                let g = dout[oy * out_w + ox];
                let (r0, r1) = (by.first * dims.width, by.second * dims.width);
                plane[r0 + bx.first] += (T::ONE - ly) * (T::ONE - lx) * g;
                plane[r0 + bx.second] += (T::ONE - ly) * lx * g;
                plane[r1 + bx.first] += ly * (T::ONE - lx) * g;
                plane[r1 + bx.second] += ly * lx * g;
            }
        }
    }
    Ok(dx)
}

/// Concatenates tensors of one batch and plane size along channels, in the order given; `parts`
/// pairs each tensor with its channel count.
pub fn concat_forward<T: Float>(
    parts: &[(&[T], usize)],
    batch: usize,
    plane: usize,
) -> Result<Vec<T>> {
    for (i, (x, c)) in parts.iter().enumerate() {
        check_len(&format!("concat input {i}"), batch * c * plane, x.len())?;
    }
    let total: usize = parts.iter().map(|p| p.1).sum();
    let mut y = Vec::with_capacity(batch * total * plane);
    for n in 0..batch {
        for (x, c) in parts {
            y.extend_from_slice(&x[n * c * plane..(n + 1) * c * plane]);
        }
    }
    Ok(y)
}

/// The gradient of each input of [`concat_forward`]: its channels of `dy`.
pub fn concat_backward<T: Float>(
    dy: &[T],
    channels: &[usize],
    batch: usize,
    plane: usize,
) -> Result<Vec<Vec<T>>> {
    let total: usize = channels.iter().sum();
    check_len("concat output gradient", batch * total * plane, dy.len())?;
    let mut grads: Vec<Vec<T>> = channels
        .iter()
        .map(|c| Vec::with_capacity(batch * c * plane))
        .collect();
    for image in dy.chunks(total * plane).take(batch) {
        let mut start = 0;
        for (g, c) in grads.iter_mut().zip(channels) {
            g.extend_from_slice(&image[start..start + c * plane]);
            start += c * plane;
        }
    }
    Ok(grads)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// In f32 the forward is the CPU reference's upsample bit for bit.
    #[test]
    fn f32_upsample_is_the_cpu_references() {
        let mut rng = crate::model::random::Rng::new(5);
        for (h, w, oh, ow) in [(3, 4, 5, 7), (8, 16, 64, 128), (1, 3, 4, 9), (4, 4, 4, 4)] {
            let dims = Dims::new(1, 2, h, w);
            let x: Vec<f32> = (0..dims.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let ours = upsample_forward(&x, dims, oh, ow).unwrap();
            let theirs = crate::cpu::conv::upsample_bilinear_align_corners(&x, 2, h, w, oh, ow);
            assert_eq!(ours, theirs, "{h}x{w} -> {oh}x{ow}");
        }
    }

    #[test]
    fn concat_round_trips() {
        let a: Vec<f64> = (0..2 * 2 * 3).map(f64::from).collect();
        let b: Vec<f64> = (100..100 + 2 * 3).map(f64::from).collect();
        let y = concat_forward(&[(&a, 2), (&b, 1)], 2, 3).unwrap();
        assert_eq!(&y[..9], &[0., 1., 2., 3., 4., 5., 100., 101., 102.]);
        let back = concat_backward(&y, &[2, 1], 2, 3).unwrap();
        assert_eq!(back, vec![a, b]);
    }
}
