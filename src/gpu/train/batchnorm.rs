//! Train-mode BatchNorm on the GPU: the batch statistics (a per-channel reduction in tiles of
//! [`BN_TILE`] values, then a per-channel merge: no float atomics, the same sums on every run), the
//! normalised output, the running statistics' update and the backward (dγ, dβ by the same two-pass
//! reduction, then dx). Kernels `bn_*.wgsl`; CPU twins in `crate::train::batchnorm`.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::device::dispatch::Workgroups;
use crate::gpu::train::dispatches::{check_region, count_u32, fixed_grid, row_len, Dispatches};
use crate::gpu::train::kernels::{TrainKernel, BN_TILE};
use crate::gpu::{GpuContext, Region};
use crate::model::BN_EPS;
use crate::train::batchnorm::check_train_batch;
use crate::train::dims::Dims;

/// `Params` of every `bn_*.wgsl` (`bn_common.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BnParams {
    batch: u32,
    channels: u32,
    plane: u32,
    count: u32,
    tiles: u32,
    row_len: u32,
    eps: f32,
    momentum: f32,
    keep: f32,
    unbias: f32,
    _pad0: u32,
    _pad1: u32,
}

/// One channel's batch statistics as the kernels write them (`ChannelStats`, 4 f32).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct ChannelStats {
    /// Mean.
    pub mean: f32,
    /// Biased variance.
    pub variance: f32,
    /// `1 / √(var + ε)`.
    pub inv_std: f32,
    /// Values it is over.
    pub count: f32,
}

/// One tile's moments (`TileMoments`: scratch between the two passes).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TileMoments {
    count: f32,
    mean: f32,
    m2: f32,
    _pad: f32,
}

/// One tile's backward sums (`GradSums`: scratch between the two passes).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GradSums {
    sum_dy: f32,
    sum_dy_xhat: f32,
}

crate::gpu::shader::host_struct::host_struct!(
    bn_params_layout,
    BnParams {
        batch,
        channels,
        plane,
        count,
        tiles,
        row_len,
        eps,
        momentum,
        keep,
        unbias,
        _pad0,
        _pad1
    }
);
crate::gpu::shader::host_struct::host_struct!(
    channel_stats_layout,
    ChannelStats {
        mean,
        variance,
        inv_std,
        count
    }
);
crate::gpu::shader::host_struct::host_struct!(
    tile_moments_layout,
    TileMoments {
        count,
        mean,
        m2,
        _pad
    }
);
crate::gpu::shader::host_struct::host_struct!(
    grad_sums_layout,
    GradSums {
        sum_dy,
        sum_dy_xhat
    }
);

/// Tiles per channel.
fn tiles(dims: Dims) -> usize {
    dims.pixels().div_ceil(BN_TILE as usize)
}

/// Bytes of the scratch buffer the statistics and the backward need between their passes.
pub fn scratch_bytes(dims: Dims) -> u64 {
    (dims.channels * tiles(dims) * std::mem::size_of::<TileMoments>()) as u64
}

/// Values (4-byte) of the statistics buffer: one [`ChannelStats`] per channel.
pub fn stats_values(dims: Dims) -> usize {
    dims.channels * 4
}

fn params(dims: Dims, momentum: f64) -> Result<BnParams> {
    check_train_batch(dims)?;
    channel_params(dims, momentum)
}

/// The parameter block of a per-channel pass over `dims` (no batch-size rule: the bias gradient's
/// too).
fn channel_params(dims: Dims, momentum: f64) -> Result<BnParams> {
    let count = dims.pixels() as f64;
    Ok(BnParams {
        batch: count_u32("batch", dims.batch)?,
        channels: count_u32("channels", dims.channels)?,
        plane: count_u32("plane", dims.plane())?,
        count: count_u32("values per channel", dims.pixels())?,
        tiles: count_u32("tiles", tiles(dims))?,
        row_len: row_len(dims.len().max(dims.channels)),
        eps: BN_EPS as f32,
        momentum: momentum as f32,
        keep: (1.0 - momentum) as f32,
        unbias: (count / (count - 1.0)) as f32,
        _pad0: 0,
        _pad1: 0,
    })
}

/// One workgroup per (tile, channel).
fn per_tile(dims: Dims) -> Result<Workgroups> {
    fixed_grid("BatchNorm tiles", [tiles(dims), dims.channels, 1])
}

/// One workgroup per channel.
fn per_channel(dims: Dims) -> Result<Workgroups> {
    fixed_grid("BatchNorm channels", [dims.channels, 1, 1])
}

/// The batch statistics of `x` (`dims`) into `stats` ([`ChannelStats`] per channel).
pub fn batch_stats(
    ctx: &GpuContext,
    x: Region<'_>,
    dims: Dims,
    scratch: Region<'_>,
    stats: Region<'_>,
) -> Result<Dispatches> {
    check_region("batch_norm input", &x, dims.len())?;
    check_region("batch_norm scratch", &scratch, scratch_bytes(dims) as usize / 4)?;
    check_region("batch_norm statistics", &stats, stats_values(dims))?;
    let p = params(dims, 0.0)?;
    let mut out = Dispatches::default();
    let first = [("x", x), ("tiles", scratch)];
    out.add(ctx, TrainKernel::BnStatsTiles, &p, &first, per_tile(dims)?)?;
    let second = [("tiles", scratch), ("stats", stats)];
    out.add(ctx, TrainKernel::BnStatsMerge, &p, &second, per_channel(dims)?)?;
    Ok(out)
}

/// The running statistics moved towards the batch's `stats` by `momentum` (unbiased variance).
pub fn update_running_stats(
    ctx: &GpuContext,
    stats: Region<'_>,
    running_mean: Region<'_>,
    running_var: Region<'_>,
    dims: Dims,
    momentum: f64,
) -> Result<Dispatches> {
    check_region("batch_norm statistics", &stats, stats_values(dims))?;
    check_region("batch_norm running_mean", &running_mean, dims.channels)?;
    check_region("batch_norm running_var", &running_var, dims.channels)?;
    let p = BnParams {
        row_len: row_len(dims.channels),
        ..params(dims, momentum)?
    };
    let storage = [
        ("stats", stats),
        ("running_mean", running_mean),
        ("running_var", running_var),
    ];
    let mut out = Dispatches::default();
    let grid = Workgroups::invocations(dims.channels);
    out.add(ctx, TrainKernel::BnRunningStats, &p, &storage, grid)?;
    Ok(out)
}

/// The per-channel parameters γ and β.
#[derive(Clone, Copy)]
pub struct Affine<'a> {
    /// γ (`weight`).
    pub gamma: Region<'a>,
    /// β (`bias`).
    pub beta: Region<'a>,
}

/// `y = (x − mean) · γ / √(var + ε) + β` with the batch's `stats`.
pub fn normalise(
    ctx: &GpuContext,
    x: Region<'_>,
    stats: Region<'_>,
    affine: Affine<'_>,
    y: Region<'_>,
    dims: Dims,
) -> Result<Dispatches> {
    check_region("batch_norm input", &x, dims.len())?;
    check_region("batch_norm statistics", &stats, stats_values(dims))?;
    check_region("batch_norm weight", &affine.gamma, dims.channels)?;
    check_region("batch_norm bias", &affine.beta, dims.channels)?;
    check_region("batch_norm output", &y, dims.len())?;
    let p = BnParams {
        row_len: row_len(dims.len()),
        ..params(dims, 0.0)?
    };
    let storage = [
        ("x", x),
        ("stats", stats),
        ("gamma", affine.gamma),
        ("beta", affine.beta),
        ("y", y),
    ];
    let mut out = Dispatches::default();
    let grid = Workgroups::invocations(dims.len());
    out.add(ctx, TrainKernel::BnNormalise, &p, &storage, grid)?;
    Ok(out)
}

/// The buffers of the backward: what the forward saw and kept, and the gradients it writes.
#[derive(Clone, Copy)]
pub struct BackwardBuffers<'a> {
    /// The forward's input.
    pub x: Region<'a>,
    /// The output's gradient.
    pub dy: Region<'a>,
    /// The forward's batch statistics.
    pub stats: Region<'a>,
    /// γ.
    pub gamma: Region<'a>,
    /// Scratch of [`scratch_bytes`].
    pub scratch: Region<'a>,
    /// dγ (written).
    pub dgamma: Region<'a>,
    /// dβ (written).
    pub dbeta: Region<'a>,
    /// dx (written).
    pub dx: Region<'a>,
}

/// dγ = Σ dy·x̂, dβ = Σ dy, then dx = γ·inv_std/n · (n·dy − Σdy − x̂·Σdy·x̂).
pub fn backward(ctx: &GpuContext, b: BackwardBuffers<'_>, dims: Dims) -> Result<Dispatches> {
    for (what, r, n) in [
        ("batch_norm input", &b.x, dims.len()),
        ("batch_norm output gradient", &b.dy, dims.len()),
        ("batch_norm statistics", &b.stats, stats_values(dims)),
        ("batch_norm weight", &b.gamma, dims.channels),
        ("batch_norm scratch", &b.scratch, scratch_bytes(dims) as usize / 4),
        ("batch_norm weight gradient", &b.dgamma, dims.channels),
        ("batch_norm bias gradient", &b.dbeta, dims.channels),
        ("batch_norm input gradient", &b.dx, dims.len()),
    ] {
        check_region(what, r, n)?;
    }
    let p = BnParams {
        row_len: row_len(dims.len()),
        ..params(dims, 0.0)?
    };
    let mut out = Dispatches::default();
    let tiles = [("x", b.x), ("dy", b.dy), ("stats", b.stats), ("sums", b.scratch)];
    out.add(ctx, TrainKernel::BnGradTiles, &p, &tiles, per_tile(dims)?)?;
    let merge = [("sums", b.scratch), ("dgamma", b.dgamma), ("dbeta", b.dbeta)];
    out.add(ctx, TrainKernel::BnGradMerge, &p, &merge, per_channel(dims)?)?;
    let dx = [
        ("x", b.x),
        ("dy", b.dy),
        ("stats", b.stats),
        ("gamma", b.gamma),
        ("dgamma", b.dgamma),
        ("dbeta", b.dbeta),
        ("dx", b.dx),
    ];
    let grid = Workgroups::invocations(dims.len());
    out.add(ctx, TrainKernel::BnInputGrad, &p, &dx, grid)?;
    Ok(out)
}

/// Each channel's sum of `x` (`dims`) into `sums`: the convolution's bias gradient from `dy`
/// (`channel_sum.wgsl`, which shares BatchNorm's per-channel indexing and reduction).
pub fn channel_sums(
    ctx: &GpuContext,
    x: Region<'_>,
    sums: Region<'_>,
    dims: Dims,
) -> Result<Dispatches> {
    check_region("per-channel sum input", &x, dims.len())?;
    check_region("per-channel sums", &sums, dims.channels)?;
    let p = channel_params(dims, 0.0)?;
    let mut out = Dispatches::default();
    let storage = [("x", x), ("sums", sums)];
    out.add(ctx, TrainKernel::ChannelSum, &p, &storage, per_channel(dims)?)?;
    Ok(out)
}
