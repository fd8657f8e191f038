//! import projection_params.wgsl
// Second z-buffer pass: among the points whose depth equals their pixel's minimum, the lowest index wins
// (the CPU reference's tie rule). Stored as the complement so that a zero-cleared buffer means "empty".

@group(0) @binding(1) var<storage, read> pixel: array<u32>;
@group(0) @binding(2) var<storage, read> unproj: array<f32>;
@group(0) @binding(3) var<storage, read_write> zdepth: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read_write> zidx: array<atomic<u32>>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if (i >= params.n_points) {
        return;
    }
    let pix = pixel[i];
    if (pix == 0xffffffffu) {
        return;
    }
    if (atomicLoad(&zdepth[pix]) == ~bitcast<u32>(unproj[i])) {
        atomicMax(&zidx[pix], ~i);
    }
}
