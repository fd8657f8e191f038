// Nearest label assignment (docs/reference.md §6.1), one invocation per point, and the "none" mode (§6.0).
// CPU twin: `fidnet::postprocess::{nla, none}`; host code: src/gpu/postprocess.rs.
//
// Entry points:
//   x80_image — per pixel: range80 = f32(f32(range / 80) · 80), the range image the network saw multiplied
//               back, computed in integer arithmetic so that it is bit-identical to the CPU's two f32
//               operations (WGSL division is only accurate to 2.5 ulp);
//   main      — per point: the label of its pixel (mode 0, or the exact-depth winner), else the label of the
//               first of the 25 candidates whose range80 is closest to the point's depth.

struct Params {
    n_points: u32,
    width: u32,
    height: u32,
    // 0 = none (each point takes its pixel's label), 1 = NLA.
    mode: u32,
    // Invocations per grid row of the per-point and the per-pixel dispatch (2-D grids, see grid_for).
    row_len: u32,
    row_len_pix: u32,
    n_pixels: u32,
    // Always 0 at run time; unknown to the compiler, so `o()` is an opaque identity.
    zero: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> pixel: array<u32>;
@group(0) @binding(2) var<storage, read> unproj: array<f32>;
@group(0) @binding(3) var<storage, read> range_img: array<f32>;
@group(0) @binding(4) var<storage, read> range80: array<f32>;
@group(0) @binding(5) var<storage, read> pred: array<u32>;
@group(0) @binding(6) var<storage, read_write> labels: array<u32>;
@group(0) @binding(7) var<storage, read_write> range80_out: array<f32>;

// Keeps the compiler from fusing or reassociating the rounded operation it wraps.
fn o(v: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(v) ^ params.zero);
}

// f32(f32(r / 80) · 80) with round-to-nearest-even, exact for every f32 whose quotient is normal
// (|r| ≥ 2^-119; smaller values fall back to hardware arithmetic). r = m·2^(e−150) with a 24-bit m;
// r / 80 = (m / 5)·2^(e−154): m·2^k / 5 for k ∈ {2, 3} lands in [2^23, 2^24) and is rounded with the
// integer remainder (no ties: 5 is odd); the product q·80 = (Q·5)·2^… is rounded back to 24 bits.
fn x80(r: f32) -> f32 {
    let bits = bitcast<u32>(r);
    let sign = bits & 0x80000000u;
    let a = bits & 0x7fffffffu;
    let ef = a >> 23u;
    if (a == 0u || ef == 255u) {
        return r;
    }
    if (ef < 8u) {
        return o(o(r / 80.0) * 80.0);
    }
    let m = (a & 0x7fffffu) | 0x800000u;
    var k = 2u;
    if (m < 10485760u) {
        k = 3u;
    }
    let n = m << k;
    var q = n / 5u;
    if (n % 5u >= 3u) {
        q += 1u;
    }
    let eq = ef - 4u - k;
    let p = q * 5u;
    var s = 2u;
    if (p >= 0x4000000u) {
        s = 3u;
    }
    var mm = p >> s;
    let rem = p & ((1u << s) - 1u);
    let halfway = 1u << (s - 1u);
    if (rem > halfway || (rem == halfway && (mm & 1u) == 1u)) {
        mm += 1u;
    }
    if (mm == 0x1000000u) {
        mm = 0x800000u;
        s += 1u;
    }
    let ep = eq + 4u + s;
    if (ep >= 255u) {
        return bitcast<f32>(sign | 0x7f800000u);
    }
    return bitcast<f32>(sign | (ep << 23u) | (mm & 0x7fffffu));
}

@compute @workgroup_size(256)
fn x80_image(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.y * params.row_len_pix + gid.x;
    if (p >= params.n_pixels) {
        return;
    }
    range80_out[p] = x80(range_img[p]);
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * params.row_len + gid.x;
    if (i >= params.n_points) {
        return;
    }
    let pix = pixel[i];
    if (pix == 0xffffffffu) {
        labels[i] = 0u;
        return;
    }
    let u = unproj[i];
    // The winner of the pixel (and any exact-depth duplicate) keeps the pixel's label: exact equality
    // with the original range image, not the ×80 one.
    if (params.mode == 0u || u == range_img[pix]) {
        labels[i] = pred[pix];
        return;
    }
    let w = i32(params.width);
    let h = i32(params.height);
    let y = i32(pix / params.width);
    let x = i32(pix % params.width);
    var best = 0.0;
    var label = 0u;
    for (var k = 0; k < 25; k++) {
        let yy = y + k / 5 - 2;
        let xx = x + k % 5 - 2;
        // Zero padding: out-of-image candidates have range 0 and label 0.
        var cand = 0.0;
        var lab = 0u;
        if (yy >= 0 && yy < h && xx >= 0 && xx < w) {
            let q = u32(yy * w + xx);
            cand = range80[q];
            lab = pred[q];
        }
        let d = abs(o(cand - u));
        // Strictly smaller: the first minimum in k order wins (NumPy argmin).
        if (k == 0 || d < best) {
            best = d;
            label = lab;
        }
    }
    labels[i] = label;
}
