//! Softmax over the channels of every pixel (`F.softmax(logits, dim=1)`) and its backward.

use crate::error::Result;
use crate::train::dims::{check_len, Dims};
use crate::train::float::Float;

/// The channel values of pixel `q` of image `n`: their indices in a `[B][C][H][W]` tensor.
pub fn pixel_indices(dims: Dims, n: usize, q: usize) -> impl Iterator<Item = usize> {
    (0..dims.channels).map(move |c| dims.plane_offset(n, c) + q)
}

/// `p_c = exp(z_c − max) / Σ_k exp(z_k − max)` per pixel.
pub fn softmax_forward<T: Float>(z: &[T], dims: Dims) -> Result<Vec<T>> {
    check_len("softmax input", dims.len(), z.len())?;
    let mut p = vec![T::ZERO; z.len()];
    for n in 0..dims.batch {
        for q in 0..dims.plane() {
            let top = pixel_indices(dims, n, q)
                .map(|i| z[i])
                .fold(z[dims.plane_offset(n, 0) + q], T::max);
            let mut sum = T::ZERO;
            for i in pixel_indices(dims, n, q) {
                p[i] = (z[i] - top).exp();
                sum += p[i];
            }
            pixel_indices(dims, n, q).for_each(|i| p[i] /= sum);
        }
    }
    Ok(p)
}

/// `dz_c = p_c · (dp_c − Σ_k p_k · dp_k)` per pixel, from the softmax output `p`.
pub fn softmax_backward<T: Float>(p: &[T], dp: &[T], dims: Dims) -> Result<Vec<T>> {
    check_len("softmax output", dims.len(), p.len())?;
    check_len("softmax output gradient", dims.len(), dp.len())?;
    let mut dz = vec![T::ZERO; p.len()];
    for n in 0..dims.batch {
        for q in 0..dims.plane() {
            let dot: T = pixel_indices(dims, n, q).map(|i| p[i] * dp[i]).sum();
            pixel_indices(dims, n, q).for_each(|i| dz[i] = p[i] * (dp[i] - dot));
        }
    }
    Ok(dz)
}
