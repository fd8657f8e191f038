//! import train/bn_common.wgsl
//! import train/workgroup_sum.wgsl
// The backward's sums, first pass: workgroup (t, c) sums dy and dy · x̂ (x̂ = (x − mean)/√(var + ε))
// over values t·BN_TILE .. (t+1)·BN_TILE of channel c. CPU twin: `train::batchnorm::batch_norm_train_backward`.

@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> dy: array<f32>;
@group(0) @binding(3) var<storage, read> stats: array<ChannelStats>;
@group(0) @binding(4) var<storage, read_write> sums: array<GradSums>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = wid.x;
    let c = wid.y;
    let s = stats[c];
    let end = min((t + 1u) * BN_TILE, P.count);
    var acc = vec2<f32>(0.0);
    for (var j = t * BN_TILE + lid; j < end; j += 256u) {
        let i = value_index(c, j);
        let d = dy[i];
        acc += vec2<f32>(d, d * ((x[i] - s.mean) * s.inv_std));
    }
    let total = workgroup_sum(lid, acc);
    if lid == 0u {
        sums[c * P.tiles + t] = GradSums(total.x, total.y);
    }
}
