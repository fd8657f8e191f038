//! BatchNorm in train mode, as PyTorch's `nn.BatchNorm2d` computes it after `model.train()`: each
//! channel is normalised by the mean and the biased variance of its `batch · height · width`
//! values, then scaled by γ and shifted by β; the running statistics move towards the batch's by
//! `momentum` (0.1), the running variance towards the **unbiased** batch variance (`n / (n − 1)`).

use crate::error::{Error, Result};
use crate::model::BN_EPS;
use crate::train::dims::{check_len, Dims};
use crate::train::float::Float;

/// PyTorch's default BatchNorm momentum (`running = (1 − m) · running + m · batch`).
pub const BN_MOMENTUM: f64 = 0.1;

/// What the train-mode forward keeps for the backward and the running-statistics update.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchStats<T> {
    /// Per channel mean of the batch.
    pub mean: Vec<T>,
    /// Per channel biased variance of the batch.
    pub var: Vec<T>,
    /// Per channel `1 / √(var + ε)`.
    pub inv_std: Vec<T>,
    /// Values per channel (`batch · height · width`).
    pub count: usize,
}

/// The gradients of one train-mode BatchNorm.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNormGrads<T> {
    /// Of the input.
    pub input: Vec<T>,
    /// Of γ (`weight`).
    pub gamma: Vec<T>,
    /// Of β (`bias`).
    pub beta: Vec<T>,
}

/// Every plane of `x` in order, with its channel.
fn planes<T>(x: &[T], dims: Dims) -> impl Iterator<Item = (usize, &[T])> {
    x.chunks(dims.plane().max(1))
        .enumerate()
        .map(move |(p, plane)| (p % dims.channels, plane))
}

/// Refuses a batch with fewer than 2 values per channel (PyTorch's train-mode error).
pub fn check_train_batch(dims: Dims) -> Result<()> {
    if dims.pixels() >= 2 {
        return Ok(());
    }
    Err(Error::Training {
        op: "batch_norm_train".into(),
        msg: format!(
            "expected more than 1 value per channel in train mode, got input {}",
            dims.describe()
        ),
    })
}

/// Mean and biased variance of each channel (two passes, as PyTorch's CPU kernel).
pub fn batch_stats<T: Float>(x: &[T], dims: Dims) -> Result<BatchStats<T>> {
    check_len("batch_norm input", dims.len(), x.len())?;
    check_train_batch(dims)?;
    let count = dims.pixels();
    let n = T::from_usize(count);
    let mut mean = vec![T::ZERO; dims.channels];
    for (c, plane) in planes(x, dims) {
        mean[c] += plane.iter().copied().sum::<T>();
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![T::ZERO; dims.channels];
    for (c, plane) in planes(x, dims) {
        var[c] += plane
            .iter()
            .map(|&v| (v - mean[c]) * (v - mean[c]))
            .sum::<T>();
    }
    var.iter_mut().for_each(|v| *v /= n);
    let eps = T::from_f64(BN_EPS);
    let inv_std = var.iter().map(|&v| T::ONE / (v + eps).sqrt()).collect();
    Ok(BatchStats {
        mean,
        var,
        inv_std,
        count,
    })
}

/// `y = γ · (x − mean) / √(var + ε) + β` with the batch's statistics; returns `y` and the statistics.
pub fn batch_norm_train_forward<T: Float>(
    x: &[T],
    dims: Dims,
    gamma: &[T],
    beta: &[T],
) -> Result<(Vec<T>, BatchStats<T>)> {
    check_len("batch_norm weight", dims.channels, gamma.len())?;
    check_len("batch_norm bias", dims.channels, beta.len())?;
    let stats = batch_stats(x, dims)?;
    let mut y = Vec::with_capacity(x.len());
    for (c, plane) in planes(x, dims) {
        let (m, s) = (stats.mean[c], stats.inv_std[c] * gamma[c]);
        y.extend(plane.iter().map(|&v| (v - m) * s + beta[c]));
    }
    Ok((y, stats))
}

/// Moves the running statistics towards the batch's: `mean ← (1 − m)·mean + m·batch_mean`,
/// `var ← (1 − m)·var + m·batch_var·n/(n − 1)` (PyTorch's unbiased running variance).
pub fn update_running_stats<T: Float>(
    running_mean: &mut [T],
    running_var: &mut [T],
    stats: &BatchStats<T>,
    momentum: f64,
) -> Result<()> {
    check_len(
        "batch_norm running_mean",
        stats.mean.len(),
        running_mean.len(),
    )?;
    check_len("batch_norm running_var", stats.var.len(), running_var.len())?;
    let m = T::from_f64(momentum);
    let keep = T::from_f64(1.0 - momentum);
    let n = stats.count as f64;
    let unbias = T::from_f64(n / (n - 1.0));
    for (r, &b) in running_mean.iter_mut().zip(&stats.mean) {
        *r = m * b + keep * *r;
    }
    for (r, &b) in running_var.iter_mut().zip(&stats.var) {
        *r = m * (b * unbias) + keep * *r;
    }
    Ok(())
}

/// The gradients of [`batch_norm_train_forward`] (the batch statistics depend on `x` too):
/// `dx = γ·inv_std/n · (n·dy − Σdy − x̂·Σ(dy·x̂))`, `dγ = Σ dy·x̂`, `dβ = Σ dy`.
pub fn batch_norm_train_backward<T: Float>(
    x: &[T],
    dims: Dims,
    gamma: &[T],
    stats: &BatchStats<T>,
    dy: &[T],
) -> Result<BatchNormGrads<T>> {
    check_len("batch_norm input", dims.len(), x.len())?;
    check_len("batch_norm output gradient", dims.len(), dy.len())?;
    check_len("batch_norm weight", dims.channels, gamma.len())?;
    let normalised = |c: usize, v: T| (v - stats.mean[c]) * stats.inv_std[c];
    let mut sum_dy = vec![T::ZERO; dims.channels];
    let mut sum_dy_xhat = vec![T::ZERO; dims.channels];
    for ((c, xs), (_, ds)) in planes(x, dims).zip(planes(dy, dims)) {
        for (&v, &d) in xs.iter().zip(ds) {
            sum_dy[c] += d;
            sum_dy_xhat[c] += d * normalised(c, v);
        }
    }
    let n = T::from_usize(stats.count);
    let mut dx = Vec::with_capacity(x.len());
    for ((c, xs), (_, ds)) in planes(x, dims).zip(planes(dy, dims)) {
        let scale = gamma[c] * stats.inv_std[c] / n;
        dx.extend(
            xs.iter()
                .zip(ds)
                .map(|(&v, &d)| scale * (n * d - sum_dy[c] - normalised(c, v) * sum_dy_xhat[c])),
        );
    }
    Ok(BatchNormGrads {
        input: dx,
        gamma: sum_dy_xhat,
        beta: sum_dy,
    })
}
