//! import train/hardest_common.wgsl
// The gradient of the mean of the chosen pixel losses: the per-pixel gradient (already over k) kept
// where the pixel is chosen, zero elsewhere. CPU twin: `train::cross_entropy::weighted_cross_entropy`.

@group(0) @binding(1) var<storage, read> chosen: array<u32>;
@group(0) @binding(2) var<storage, read_write> grad: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    let image = P.classes * P.plane;
    if i >= P.n * P.classes {
        return;
    }
    let n = i / image;
    let pixel = n * P.plane + (i - n * image) % P.plane;
    if chosen[pixel] == 0u {
        grad[i] = 0.0;
    }
}
