//! import train/bn_common.wgsl
// The batch statistics, second pass: one workgroup per channel merges its tiles' moments (Chan et
// al.'s pairwise rule, each invocation over a strided run of tiles, then a fixed tree) into the
// mean, the biased variance and 1 / √(var + ε). CPU twin: `train::batchnorm::batch_stats`.

@group(0) @binding(1) var<storage, read> tiles: array<TileMoments>;
@group(0) @binding(2) var<storage, read_write> stats: array<ChannelStats>;

var<workgroup> merged: array<vec3<f32>, 256>;

// (count, mean, m2) of the union of two sets.
fn merge(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    if a.x == 0.0 {
        return b;
    }
    if b.x == 0.0 {
        return a;
    }
    let n = a.x + b.x;
    let delta = b.y - a.y;
    return vec3<f32>(n, a.y + delta * (b.x / n), a.z + b.z + delta * delta * (a.x * b.x / n));
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let c = wid.x;
    var acc = vec3<f32>(0.0);
    for (var t = lid; t < P.tiles; t += 256u) {
        let m = tiles[c * P.tiles + t];
        acc = merge(acc, vec3<f32>(m.count, m.mean, m.m2));
    }
    merged[lid] = acc;
    for (var half = 128u; half > 0u; half >>= 1u) {
        workgroupBarrier();
        if lid < half {
            merged[lid] = merge(merged[lid], merged[lid + half]);
        }
    }
    workgroupBarrier();
    if lid == 0u {
        let all = merged[0];
        let variance = all.z / all.x;
        stats[c] = ChannelStats(all.y, variance, 1.0 / sqrt(variance + P.eps), all.x);
    }
}
