//! import train/bn_common.wgsl
//! import train/workgroup_sum.wgsl
// The backward's sums, second pass: one workgroup per channel sums its tiles (a strided run per
// invocation, then a fixed tree) into dγ = Σ dy · x̂ and dβ = Σ dy. CPU twin:
// `train::batchnorm::batch_norm_train_backward`.

@group(0) @binding(1) var<storage, read> sums: array<GradSums>;
@group(0) @binding(2) var<storage, read_write> dgamma: array<f32>;
@group(0) @binding(3) var<storage, read_write> dbeta: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let c = wid.x;
    var acc = vec2<f32>(0.0);
    for (var t = lid; t < P.tiles; t += 256u) {
        let s = sums[c * P.tiles + t];
        acc += vec2<f32>(s.sum_dy, s.sum_dy_xhat);
    }
    let total = workgroup_sum(lid, acc);
    if lid == 0u {
        dgamma[c] = total.y;
        dbeta[c] = total.x;
    }
}
