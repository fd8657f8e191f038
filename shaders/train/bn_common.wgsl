// What every train-mode BatchNorm kernel shares: the parameter block, where value `j` of channel `c`
// lies in a planar `[batch][channels][plane]` tensor (a channel's `batch · plane` values are
// numbered image by image), and the per-channel statistics the host reads back.

struct Params {
    batch: u32,
    channels: u32,
    plane: u32,
    // Values per channel (batch · plane).
    count: u32,
    // Tiles per channel (⌈count / BN_TILE⌉).
    tiles: u32,
    row_len: u32,
    eps: f32,
    // The running statistics' update: momentum, 1 − momentum, count / (count − 1).
    momentum: f32,
    keep: f32,
    unbias: f32,
    _pad0: u32,
    _pad1: u32,
}

// A channel's batch statistics (`train::batchnorm::BatchStats`): mean, biased variance,
// 1 / √(var + ε), and the count they are over.
struct ChannelStats {
    mean: f32,
    variance: f32,
    inv_std: f32,
    count: f32,
}

// One tile's count, mean and sum of squared deviations (`bn_stats_tiles.wgsl`).
struct TileMoments {
    count: f32,
    mean: f32,
    m2: f32,
    _pad: f32,
}

// One tile's Σ dy and Σ dy · x̂ (`bn_grad_tiles.wgsl`).
struct GradSums {
    sum_dy: f32,
    sum_dy_xhat: f32,
}

@group(0) @binding(0) var<uniform> P: Params;

fn value_index(c: u32, j: u32) -> u32 {
    let n = j / P.plane;
    return (n * P.channels + c) * P.plane + (j - n * P.plane);
}

// The channel of element `i` of the tensor.
fn channel_of(i: u32) -> u32 {
    return (i / P.plane) % P.channels;
}
