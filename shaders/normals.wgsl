//! import exact_f32.wgsl
// Surface normals, input channels 5–7 (docs/reference.md §2.3, `projection::normals`), in f32.
//
// R = r where r > 0.1, else the blurred nearest fill (the merge). Prewitt derivatives with reflect-101
// borders: Px = Σ columns of (row+1 − row−1), Py = Σ rows of (col+1 − col−1). Ranges are tens of metres and
// the sums are often tiny (a smooth surface), so plain f32 sums lose most of their digits — and so do
// differences taken relative to the centre, when the centre is a foreground pixel in front of a smooth
// background. The six taps are therefore accumulated as an unevaluated f32 pair (TwoSum), which gives the
// f64 reference's (exact) sum to about 1e-12 m before one final rounding. The pixel angles come as f32
// sin/cos tables computed on the CPU in f64. Then the Rφ·Rθ rotation, L∞ normalisation, (n1, −n2, n0), and the mask
// idx > 0 (the pixel of point #0 counts as empty, as in the reference). Like the reference, masked pixels
// get the normal times 0 — a zero carrying the normal's sign — and a non-finite value becomes +0; both are
// done on the bits, since Vulkan does not promise to keep signed zeros or NaNs through float ops.

@group(0) @binding(1) var<storage, read> range_img: array<f32>;
@group(0) @binding(2) var<storage, read> idx_img: array<i32>;
@group(0) @binding(3) var<storage, read> blurred: array<f32>;
@group(0) @binding(4) var<storage, read> tables: array<u32>;
@group(0) @binding(5) var<storage, read_write> input: array<f32>;

fn merged(y: i32, x: i32) -> f32 {
    let q = u32(reflect101(y, i32(params.height))) * params.width + u32(reflect101(x, i32(params.width)));
    let r = range_img[q];
    return select(blurred[q], r, r > 0.1);
}

// v·mask as the reference computes it, with its non-finite values mapped to +0.
fn masked(v: f32, keep: bool) -> f32 {
    let b = bitcast<u32>(v);
    if ((b & 0x7f800000u) == 0x7f800000u) {
        return 0.0;
    }
    return bitcast<f32>(select(b & 0x80000000u, b, keep));
}

// acc + v as an unevaluated f32 pair.
fn acc_add(acc: vec2<f32>, v: f32) -> vec2<f32> {
    let s = two_sum(acc.x, v);
    return vec2<f32>(s.x, add(acc.y, s.y));
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = linear_id(gid, nwg);
    let n = params.n_pixels;
    if (p >= n) {
        return;
    }
    let y = i32(p / params.width);
    let x = i32(p % params.width);
    let rc = merged(y, x);
    var px = vec2<f32>(0.0, 0.0);
    var py = vec2<f32>(0.0, 0.0);
    for (var d = -1; d <= 1; d++) {
        px = acc_add(px, -merged(y - 1, x + d));
        px = acc_add(px, merged(y + 1, x + d));
        py = acc_add(py, -merged(y + d, x - 1));
        py = acc_add(py, merged(y + d, x + 1));
    }
    let r_phi = mul(add(px.x, px.y), params.k_phi);
    let r_theta = mul(add(py.x, py.y), params.k_theta);
    let sp = bitcast<f32>(tables[params.phi_off + 2u * u32(y)]);
    let cp = bitcast<f32>(tables[params.phi_off + 2u * u32(y) + 1u]);
    let st = bitcast<f32>(tables[params.theta_off + 2u * u32(x)]);
    let ct = bitcast<f32>(tables[params.theta_off + 2u * u32(x) + 1u]);
    let b = r_theta / (rc * cp);
    let c = r_phi / rc;
    let u0 = cp - sp * c;
    let u1 = b;
    let u2 = sp + cp * c;
    let n0 = ct * u0 - st * u1;
    let n1 = st * u0 + ct * u1;
    let n2 = u2;
    let m = max(abs(n0), max(abs(n1), abs(n2)));
    let keep = idx_img[p] > 0;
    input[5u * n + p] = masked(n1 / m, keep);
    input[6u * n + p] = masked(-n2 / m, keep);
    input[7u * n + p] = masked(n0 / m, keep);
}
