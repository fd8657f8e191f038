// RangeNet++ KNN post-processing (FIDNET_SPEC.md §6.2), one invocation per point.
// CPU twin: `fidnet::postprocess::knn`; host code: src/gpu/postprocess.rs.
//
// The S×S window is scanned k times; each round picks the smallest (distance, window index) key that is
// larger than the previous round's, which is the CPU's sort order (distance, then window index) without a
// per-point array of S² entries. Empty pixels (the reference's +inf) are carried as a flag rather than as
// an infinity, since WGSL lets implementations assume that no infinities occur.

struct Params {
    n_points: u32,
    width: u32,
    height: u32,
    search: u32,
    k: u32,
    classes: u32,
    // 1 when cutoff > 0 (the reference's `if self.cutoff > 0`).
    use_cutoff: u32,
    cutoff: f32,
    row_len: u32,
    // Always 0 at run time; unknown to the compiler, so `o()` is an opaque identity.
    zero: u32,
    _pad0: u32,
    _pad1: u32,
}

// Most neighbours one point can vote with (the host refuses larger k).
const MAX_K: u32 = 64u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> pixel: array<u32>;
@group(0) @binding(2) var<storage, read> unproj: array<f32>;
@group(0) @binding(3) var<storage, read> range_img: array<f32>;
@group(0) @binding(4) var<storage, read> pred: array<u32>;
// 1 − G over the window, row-major (computed on the CPU: `fidnet::postprocess::inv_gaussian`).
@group(0) @binding(5) var<storage, read> inv_gauss: array<f32>;
@group(0) @binding(6) var<storage, read_write> labels: array<u32>;

fn o(v: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(v) ^ params.zero);
}

// A candidate: `empty` stands for the reference's +inf distance (then `d` is unused).
struct Cand {
    empty: bool,
    d: f32,
    lab: u32,
}

fn candidate(y: i32, x: i32, kk: u32, u: f32) -> Cand {
    let s = params.search;
    let rad = i32(s / 2u);
    let yy = y + i32(kk / s) - rad;
    let xx = x + i32(kk % s) - rad;
    // Zero padding: range 0, label 0.
    var r = 0.0;
    var lab = 0u;
    if (yy >= 0 && yy < i32(params.height) && xx >= 0 && xx < i32(params.width)) {
        let q = u32(yy) * params.width + u32(xx);
        r = range_img[q];
        lab = pred[q];
    }
    var c: Cand;
    c.lab = lab;
    c.empty = false;
    if (kk == s * s / 2u) {
        // The centre is the point itself.
        r = u;
    } else if (r < 0.0) {
        c.empty = true;
    }
    c.d = o(abs(o(r - u)) * inv_gauss[kk]);
    return c;
}

// (a_empty, a_d, a_i) < (b_empty, b_d, b_i): finite before empty, then distance, then window index.
fn key_less(ae: bool, ad: f32, ai: u32, be: bool, bd: f32, bi: u32) -> bool {
    if (ae != be) {
        return be;
    }
    if (!ae && ad != bd) {
        return ad < bd;
    }
    return ai < bi;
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
    let y = i32(pix / params.width);
    let x = i32(pix % params.width);
    let cells = params.search * params.search;
    let k = min(params.k, MAX_K);
    var votes: array<u32, MAX_K>;
    // Key of the previous round's pick; round 0 takes the overall smallest.
    var pe = false;
    var pd = 0.0;
    var pi = 0u;
    for (var rnd = 0u; rnd < k; rnd++) {
        var be = true;
        var bd = 0.0;
        var bi = 0xffffffffu;
        var bl = 0u;
        for (var kk = 0u; kk < cells; kk++) {
            let c = candidate(y, x, kk, u);
            let after_prev = rnd == 0u || key_less(pe, pd, pi, c.empty, c.d, kk);
            if (after_prev && (bi == 0xffffffffu || key_less(c.empty, c.d, kk, be, bd, bi))) {
                be = c.empty;
                bd = c.d;
                bi = kk;
                bl = c.lab;
            }
        }
        pe = be;
        pd = bd;
        pi = bi;
        // An empty pixel's +inf distance is always beyond a (finite) cutoff.
        if (params.use_cutoff != 0u && (be || bd > params.cutoff)) {
            bl = params.classes;
        }
        votes[rnd] = bl;
    }
    // argmax over classes 1..classes−1 of the vote counts, lowest class on ties, 1 when none voted.
    var best = 1u;
    var best_n = 0u;
    for (var a = 0u; a < k; a++) {
        let l = votes[a];
        if (l == 0u || l >= params.classes) {
            continue;
        }
        var n = 0u;
        for (var b = 0u; b < k; b++) {
            if (votes[b] == l) {
                n++;
            }
        }
        if (n > best_n || (n == best_n && l < best)) {
            best = l;
            best_n = n;
        }
    }
    labels[i] = best;
}
