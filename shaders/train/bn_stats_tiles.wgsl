//! import train/bn_common.wgsl
//! import train/workgroup_sum.wgsl
// The batch statistics, first pass: workgroup (t, c) takes values t·BN_TILE .. (t+1)·BN_TILE of
// channel c and writes their count, mean and sum of squared deviations from that mean (two passes
// over the tile, as PyTorch's two passes over the channel). `bn_stats_merge.wgsl` merges the tiles.
// CPU twin: `train::batchnorm::batch_stats`.

@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> tiles: array<TileMoments>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = wid.x;
    let c = wid.y;
    let start = t * BN_TILE;
    let end = min(start + BN_TILE, P.count);
    var s = 0.0;
    for (var j = start + lid; j < end; j += 256u) {
        s += x[value_index(c, j)];
    }
    let n = f32(end - start);
    let mean = workgroup_sum(lid, vec2<f32>(s, 0.0)).x / n;
    var m2 = 0.0;
    for (var j = start + lid; j < end; j += 256u) {
        let d = x[value_index(c, j)] - mean;
        m2 += d * d;
    }
    let total = workgroup_sum(lid, vec2<f32>(m2, 0.0)).x;
    if lid == 0u {
        tiles[c * P.tiles + t] = TileMoments(n, mean, total, 0.0);
    }
}
