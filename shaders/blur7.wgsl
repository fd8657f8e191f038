//! import exact_f32.wgsl
// One axis of OpenCV's fixed 7-tap Gaussian ([1, 3.5, 7, 9, 7, 3.5, 1] / 32, BORDER_REFLECT_101), in the
// order of operations of `projection::gaussian_blur_7` (OpenCV's x86-64 AVX2 float path), so the result is
// bit-identical: AXIS 0 (along rows) sums the taps left to right with fused multiply-adds from 0; AXIS 1
// (along columns) uses the kernel's symmetry, k3·c first, then fma(k3+t, down_t + up_t, s) for t = 1, 2, 3.

override AXIS: u32 = 0u;

@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

fn at(y: i32, x: i32, d: i32) -> f32 {
    let w = i32(params.width);
    if (AXIS == 0u) {
        return src[y * w + reflect101(x + d, w)];
    }
    return src[reflect101(y + d, i32(params.height)) * w + x];
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_id(gid, nwg);
    if (p >= params.n_pixels) {
        return;
    }
    let y = i32(p / params.width);
    let x = i32(p % params.width);
    if (AXIS == 0u) {
        var s = 0.0;
        s = fma_exact(0.03125, at(y, x, -3), s);
        s = fma_exact(0.109375, at(y, x, -2), s);
        s = fma_exact(0.21875, at(y, x, -1), s);
        s = fma_exact(0.28125, at(y, x, 0), s);
        s = fma_exact(0.21875, at(y, x, 1), s);
        s = fma_exact(0.109375, at(y, x, 2), s);
        s = fma_exact(0.03125, at(y, x, 3), s);
        dst[p] = s;
    } else {
        var s = mul(0.28125, at(y, x, 0));
        s = fma_exact(0.21875, add(at(y, x, 1), at(y, x, -1)), s);
        s = fma_exact(0.109375, add(at(y, x, 2), at(y, x, -2)), s);
        s = fma_exact(0.03125, add(at(y, x, 3), at(y, x, -3)), s);
        dst[p] = s;
    }
}
