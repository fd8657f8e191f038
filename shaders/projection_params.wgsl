// Per-frame parameters shared by every projection kernel (`GpuProjector` in src/gpu/projection.rs writes them;
// the Rust struct `Params` there must match this layout field for field).
//
// They live in a read-only storage buffer rather than a uniform buffer on purpose: drivers may specialise a
// shader on uniform values (lavapipe inlines uniforms that steer control flow), which would constant-fold
// `zero` and with it the rounding barrier of exact_f32.wgsl. Nobody folds the contents of a storage buffer.
struct Params {
    height: u32,
    width: u32,
    n_points: u32,
    // 0 = spherical or beam-table rows (the step table below), 1 = ring index per point.
    row_mode: u32,
    ring0_top: u32,
    remission_scale: f32,
    // Always 0; the compiler cannot know that, which is what makes `o()` in exact_f32.wgsl opaque.
    zero: u32,
    n_pixels: u32,
    // Step tables in `tables`: `count` pairs (threshold key, value) after `off`; `base` below the first.
    col_off: u32,
    col_count: u32,
    col_base: u32,
    theta_off: u32,
    row_off: u32,
    row_count: u32,
    row_base: u32,
    phi_off: u32,
    // 1 / (6 · dφ) and 1 / (6 · dθ): the Prewitt normalisation and the angular pixel pitch.
    k_phi: f32,
    k_theta: f32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<storage, read> params: Params;

// Linear invocation index of a 1-D problem dispatched as a 2-D grid of 256-wide workgroups.
fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

// OpenCV BORDER_REFLECT_101 index (gfedcb|abcdefgh|gfedcba); a length-1 axis maps to 0. CPU twin:
// `fidnet::projection::reflect101`. Used by the blur and the Prewitt taps of the normals.
fn reflect101(i: i32, n: i32) -> i32 {
    if (n == 1) {
        return 0;
    }
    let period = 2 * n - 2;
    var j = i % period;
    if (j < 0) {
        j += period;
    }
    if (j >= n) {
        j = period - j;
    }
    return j;
}
