//! The f32 twins of the element-wise training steps, parallel over planes (rayon) and written so
//! that LLVM vectorises them: train-mode BatchNorm with its statistics and its sums in f64 lanes,
//! LeakyReLU, the residual/gradient add, and the FID upsample (each plane by the reference's own
//! code, the planes in parallel, so the values are the reference's bit for bit).

use rayon::prelude::*;

use super::lane_sum;
use crate::error::{Error, Result};
use crate::model::BN_EPS;
use crate::train::batchnorm::{BatchNormGrads, BatchStats};
use crate::train::dims::{check_len, Dims};
use crate::train::fid;
use crate::train::pointwise::LEAKY_SLOPE;

/// Values per parallel task of the element-wise maps.
const CHUNK: usize = 1 << 16;

/// `Σ_n Σ_p f(n, p)` over channel `c`'s planes, per channel in parallel.
fn per_channel(dims: Dims, f: impl Fn(usize, usize) -> f64 + Sync) -> Vec<f64> {
    (0..dims.channels)
        .into_par_iter()
        .map(|c| (0..dims.batch).map(|n| f(n, dims.plane_offset(n, c))).sum())
        .collect()
}

fn plane(v: &[f32], dims: Dims, at: usize) -> &[f32] {
    &v[at..at + dims.plane()]
}

/// Train-mode BatchNorm's forward: the output and the batch statistics (mean, then the biased
/// variance around it, both summed in f64).
pub fn batch_norm_forward(
    x: &[f32],
    dims: Dims,
    gamma: &[f32],
    beta: &[f32],
) -> Result<(Vec<f32>, BatchStats<f32>)> {
    check_len("batch_norm input", dims.len(), x.len())?;
    check_len("batch_norm weight", dims.channels, gamma.len())?;
    check_len("batch_norm bias", dims.channels, beta.len())?;
    let count = dims.pixels();
    if count < 2 {
        return Err(Error::Training {
            op: "batch_norm_train".into(),
            msg: format!(
                "expected more than 1 value per channel in train mode, got input {}",
                dims.describe()
            ),
        });
    }
    let n = count as f64;
    let mean: Vec<f64> = per_channel(dims, |_, at| lane_sum(plane(x, dims, at), |v| v as f64))
        .into_iter()
        .map(|s| s / n)
        .collect();
    let var: Vec<f64> = per_channel(dims, |_, at| {
        let m = mean[(at / dims.plane()) % dims.channels];
        lane_sum(plane(x, dims, at), |v| (v as f64 - m) * (v as f64 - m))
    })
    .into_iter()
    .map(|s| s / n)
    .collect();
    let stats = BatchStats {
        mean: mean.iter().map(|&m| m as f32).collect(),
        var: var.iter().map(|&v| v as f32).collect(),
        inv_std: var
            .iter()
            .map(|&v| 1.0 / (v as f32 + BN_EPS as f32).sqrt())
            .collect(),
        count,
    };
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(dims.plane())
        .zip(x.par_chunks(dims.plane()))
        .enumerate()
        .for_each(|(p, (out, xs))| {
            let c = p % dims.channels;
            let (m, s, b) = (stats.mean[c], stats.inv_std[c] * gamma[c], beta[c]);
            out.iter_mut()
                .zip(xs)
                .for_each(|(o, &v)| *o = (v - m) * s + b);
        });
    Ok((y, stats))
}

/// Train-mode BatchNorm's backward (the reference's formula, its two sums in f64 lanes).
pub fn batch_norm_backward(
    x: &[f32],
    dims: Dims,
    gamma: &[f32],
    stats: &BatchStats<f32>,
    dy: &[f32],
) -> Result<BatchNormGrads<f32>> {
    check_len("batch_norm input", dims.len(), x.len())?;
    check_len("batch_norm output gradient", dims.len(), dy.len())?;
    check_len("batch_norm weight", dims.channels, gamma.len())?;
    let sum_dy = per_channel(dims, |_, at| lane_sum(plane(dy, dims, at), |v| v as f64));
    let sum_dy_xhat = per_channel(dims, |_, at| {
        let c = (at / dims.plane()) % dims.channels;
        let (m, s) = (stats.mean[c] as f64, stats.inv_std[c] as f64);
        let (xs, ds) = (plane(x, dims, at), plane(dy, dims, at));
        let mut lanes = [0.0f64; 16];
        let (mut xc, mut dc) = (xs.chunks_exact(16), ds.chunks_exact(16));
        for (xv, dv) in (&mut xc).zip(&mut dc) {
            for l in 0..16 {
                lanes[l] += dv[l] as f64 * ((xv[l] as f64 - m) * s);
            }
        }
        let tail: f64 = xc
            .remainder()
            .iter()
            .zip(dc.remainder())
            .map(|(&v, &d)| d as f64 * ((v as f64 - m) * s))
            .sum();
        lanes.iter().sum::<f64>() + tail
    });
    let n = stats.count as f64;
    let mut dx = vec![0.0f32; x.len()];
    dx.par_chunks_mut(dims.plane())
        .zip(x.par_chunks(dims.plane()).zip(dy.par_chunks(dims.plane())))
        .enumerate()
        .for_each(|(p, (out, (xs, ds)))| {
            let c = p % dims.channels;
            // In f64: the bracket cancels most of `n·dy` where the gradient is nearly affine in
            // x̂, and f32 rounding there is what the result would keep.
            let (m, inv) = (stats.mean[c] as f64, stats.inv_std[c] as f64);
            let scale = gamma[c] as f64 * inv / n;
            let (sd, sdx) = (sum_dy[c], sum_dy_xhat[c] * inv);
            for ((o, &v), &d) in out.iter_mut().zip(xs).zip(ds) {
                *o = (scale * (n * d as f64 - sd - (v as f64 - m) * sdx)) as f32;
            }
        });
    Ok(BatchNormGrads {
        input: dx,
        gamma: sum_dy_xhat.iter().map(|&v| v as f32).collect(),
        beta: sum_dy.iter().map(|&v| v as f32).collect(),
    })
}

/// LeakyReLU in place.
pub fn leaky_relu_in_place(x: &mut [f32]) {
    let slope = LEAKY_SLOPE as f32;
    x.par_chunks_mut(CHUNK).for_each(|c| {
        c.iter_mut()
            .for_each(|v| *v = if *v < 0.0 { *v * slope } else { *v })
    });
}

/// LeakyReLU's backward in place on `dy`, from the saved output `y`.
pub fn leaky_relu_backward_in_place(y: &[f32], dy: &mut [f32]) -> Result<()> {
    check_len("leaky_relu output gradient", y.len(), dy.len())?;
    let slope = LEAKY_SLOPE as f32;
    dy.par_chunks_mut(CHUNK)
        .zip(y.par_chunks(CHUNK))
        .for_each(|(d, y)| {
            d.iter_mut()
                .zip(y)
                .for_each(|(d, &v)| *d = if v > 0.0 { *d } else { *d * slope })
        });
    Ok(())
}

/// `a += b`.
pub fn add_assign(a: &mut [f32], b: &[f32]) {
    a.par_chunks_mut(CHUNK)
        .zip(b.par_chunks(CHUNK))
        .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(x, &y)| *x += y));
}

/// Runs `f` on each plane of `x` (`dims`) into the matching `out_plane` floats of the result.
fn per_plane(
    x: &[f32],
    dims: Dims,
    out_plane: usize,
    f: impl Fn(&[f32], Dims) -> Result<Vec<f32>> + Sync,
) -> Result<Vec<f32>> {
    let mut out = vec![0.0f32; dims.batch * dims.channels * out_plane];
    let one = Dims::new(1, 1, dims.height, dims.width);
    out.par_chunks_mut(out_plane.max(1))
        .zip(x.par_chunks(dims.plane().max(1)))
        .try_for_each(|(o, p)| {
            o.copy_from_slice(&f(p, one)?);
            Ok(())
        })?;
    Ok(out)
}

/// [`fid::upsample_forward`], planes in parallel.
pub fn upsample_forward(x: &[f32], dims: Dims, out_h: usize, out_w: usize) -> Result<Vec<f32>> {
    check_len("upsample input", dims.len(), x.len())?;
    per_plane(x, dims, out_h * out_w, |p, d| {
        fid::upsample_forward(p, d, out_h, out_w)
    })
}

/// [`fid::upsample_backward`], planes in parallel.
pub fn upsample_backward(dy: &[f32], dims: Dims, out_h: usize, out_w: usize) -> Result<Vec<f32>> {
    let out = dims.with_plane(out_h, out_w);
    check_len("upsample output gradient", out.len(), dy.len())?;
    per_plane(dy, out, dims.plane(), |g, _| {
        fid::upsample_backward(g, Dims::new(1, 1, dims.height, dims.width), out_h, out_w)
    })
}
