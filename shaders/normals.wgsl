// Surface normals, input channels 5–7 (FIDNET_SPEC.md §2.3, `projection::normals`), in f32.
//
// R = r where r > 0.1, else the blurred nearest fill (the merge). Prewitt derivatives with reflect-101
// borders: Px = Σ columns of (row+1 − row−1), Py = Σ rows of (col+1 − col−1). Ranges are tens of metres, so
// summing them in f32 would lose the digits that matter; instead each tap is taken relative to the centre
// (R(q) − R(c) is exact for nearby values, Sterbenz) and the six differences are accumulated as an f32 pair
// (TwoSum), which gives the f64 reference's sum to about 2^-48. The pixel angles come as f32 sin/cos tables
// computed on the CPU in f64. Then the Rφ·Rθ rotation, L∞ normalisation, (n1, −n2, n0), and the mask
// idx > 0 (the pixel of point #0 counts as empty, as in the reference).

@group(0) @binding(1) var<storage, read> range_img: array<f32>;
@group(0) @binding(2) var<storage, read> idx_img: array<i32>;
@group(0) @binding(3) var<storage, read> blurred: array<f32>;
@group(0) @binding(4) var<storage, read> tables: array<u32>;
@group(0) @binding(5) var<storage, read_write> input: array<f32>;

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

fn merged(y: i32, x: i32) -> f32 {
    let q = u32(reflect101(y, i32(params.height))) * params.width + u32(reflect101(x, i32(params.width)));
    let r = range_img[q];
    return select(blurred[q], r, r > 0.1);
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
    if (idx_img[p] <= 0) {
        input[5u * n + p] = 0.0;
        input[6u * n + p] = 0.0;
        input[7u * n + p] = 0.0;
        return;
    }
    let y = i32(p / params.width);
    let x = i32(p % params.width);
    let rc = merged(y, x);
    var px = vec2<f32>(0.0, 0.0);
    var py = vec2<f32>(0.0, 0.0);
    for (var d = -1; d <= 1; d++) {
        px = acc_add(px, sub(merged(y + 1, x + d), rc));
        px = acc_add(px, -sub(merged(y - 1, x + d), rc));
        py = acc_add(py, sub(merged(y + d, x + 1), rc));
        py = acc_add(py, -sub(merged(y + d, x - 1), rc));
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
    input[5u * n + p] = n1 / m;
    input[6u * n + p] = -(n2 / m);
    input[7u * n + p] = n0 / m;
}
