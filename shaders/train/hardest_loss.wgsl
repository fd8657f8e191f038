//! import train/hardest_common.wgsl
//! import train/workgroup_sum.wgsl
// The loss: the blocks' sums of the chosen losses added in a fixed order, over k. One workgroup.
// CPU twin: `train::cross_entropy::weighted_cross_entropy`.

@group(0) @binding(1) var<storage, read> loss_sums: array<f32>;
@group(0) @binding(2) var<storage, read_write> loss: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32) {
    var s = 0.0;
    for (var b = lid; b < P.blocks; b += 256u) {
        s += loss_sums[b];
    }
    let total = workgroup_sum(lid, vec2<f32>(s, 0.0)).x;
    if lid == 0u {
        loss[0] = total / f32(P.k);
    }
}
