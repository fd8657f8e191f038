//! import projection_params.wgsl
// Hole filling, step 4: nearest-filled range D[label − 1]. Labels count seeds (r ≳ 0.9) but D holds every
// r > 0.1, so the two misalign after any 0.1 < r < 0.9 pixel — the reference's quirk, kept on purpose.
// Label 0 (no seed reached) indexes D[−1], NumPy's last element; an empty D gives 0.

@group(0) @binding(1) var<storage, read> labels: array<u32>;
@group(0) @binding(2) var<storage, read> row_offsets: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read> dtable: array<f32>;
@group(0) @binding(4) var<storage, read_write> nearest: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_id(gid, nwg);
    if (p >= params.n_pixels) {
        return;
    }
    let nvalid = row_offsets[params.height].y;
    let l = labels[p];
    var v = 0.0;
    if (nvalid > 0u) {
        let i = select(l - 1u, nvalid - 1u, l == 0u);
        if (i < nvalid) {
            v = dtable[i];
        }
    }
    nearest[p] = v;
}
