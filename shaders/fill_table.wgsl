//! import projection_params.wgsl
// Hole filling, step 3: the depth table D of the reference — the ranges of all pixels with r > 0.1 in
// row-major order — scattered by each pixel's global rank (row offset + row-local rank).

@group(0) @binding(1) var<storage, read> range_img: array<f32>;
@group(0) @binding(2) var<storage, read> vrank: array<u32>;
@group(0) @binding(3) var<storage, read> row_offsets: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> dtable: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_id(gid, nwg);
    if (p >= params.n_pixels) {
        return;
    }
    let r = range_img[p];
    if (r > 0.1) {
        dtable[row_offsets[p / params.width].y + vrank[p]] = r;
    }
}
