//! import train/conv_grad.wgsl
// The weight gradient's chunks added in chunk order: dw[q] = Σ_z partial[z][q] (written, or added
// with `accumulate`). CPU twin: `train::conv::conv2d_backward` (its weight gradient).

@group(0) @binding(1) var<storage, read> partial: array<f32>;
@group(0) @binding(2) var<storage, read_write> dw: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.y * P.row_len + gid.x;
    let len = P.cout * P.cin * P.kernel * P.kernel;
    if q >= len {
        return;
    }
    var g = 0.0;
    for (var z = 0u; z < P.chunks; z++) {
        g += partial[z * len + q];
    }
    if P.accumulate != 0u {
        g += dw[q];
    }
    dw[q] = g;
}
