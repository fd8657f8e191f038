//! import train/bn_common.wgsl
//! import train/workgroup_sum.wgsl
// The sum of each channel of a planar tensor over its batch · plane values: the convolution's bias
// gradient (Σ dy per output channel). One workgroup per channel, each invocation over a strided
// run, then a fixed tree (no atomics). CPU twin: `train::conv::conv2d_backward` (its bias gradient).

@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> sums: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let c = wid.x;
    var s = 0.0;
    for (var j = lid; j < P.count; j += 256u) {
        s += x[value_index(c, j)];
    }
    let total = workgroup_sum(lid, vec2<f32>(s, 0.0)).x;
    if lid == 0u {
        sums[c] = total;
    }
}
