//! import exact_f32.wgsl
// Per pixel: the winning point's range and index images and the input channels 0–4
// (x/50, y/50, z/3, remission·scale, range/80; empty pixels keep the −1-derived values, docs/reference.md §2.1).
// Divisions are correctly rounded, so the channels equal the CPU's bit for bit.

@group(0) @binding(1) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> unproj: array<f32>;
@group(0) @binding(3) var<storage, read> zidx: array<u32>;
@group(0) @binding(4) var<storage, read_write> range_img: array<f32>;
@group(0) @binding(5) var<storage, read_write> idx_img: array<i32>;
@group(0) @binding(6) var<storage, read_write> input: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_id(gid, nwg);
    let n = params.n_pixels;
    if (p >= n) {
        return;
    }
    let w = zidx[p];
    var q = vec4<f32>(-1.0, -1.0, -1.0, -1.0);
    var r = -1.0;
    var rem = -1.0;
    var idx = -1;
    if (w != 0u) {
        let i = ~w;
        q = points[i];
        r = unproj[i];
        rem = mul(q.w, params.remission_scale);
        idx = i32(i);
    }
    range_img[p] = r;
    idx_img[p] = idx;
    input[p] = div_cr(q.x, 50.0);
    input[n + p] = div_cr(q.y, 50.0);
    input[2u * n + p] = div_cr(q.z, 3.0);
    input[3u * n + p] = rem;
    input[4u * n + p] = div_cr(r, 80.0);
}
