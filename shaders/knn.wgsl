// RangeNet++ KNN post-processing (docs/reference.md §6.2), one invocation per point.
// CPU twin: `fidnet::postprocess::knn`; host code: src/gpu/postprocess.rs.
//
// The S×S window is scanned once in window order, inserting each candidate into a sorted list of the k
// smallest so far; equal keys keep arrival order, which gives the CPU's order (distance, then window
// index) and therefore the same k neighbours. Empty pixels (the reference's +inf) are carried as a flag rather than as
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

// Candidate a sorts strictly before b: finite before empty, then distance. Equal keys keep their
// order, and candidates arrive in window order, so ties go to the lower window index.
fn before(ae: bool, ad: f32, be: bool, bd: f32) -> bool {
    if (ae != be) {
        return be;
    }
    return !ae && ad < bd;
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
    // The k smallest so far, sorted (insertion into a list of at most k entries).
    var sd: array<f32, MAX_K>;
    var se: array<bool, MAX_K>;
    var sl: array<u32, MAX_K>;
    var cnt = 0u;
    for (var kk = 0u; kk < cells; kk++) {
        let c = candidate(y, x, kk, u);
        if (cnt == k && !before(c.empty, c.d, se[k - 1u], sd[k - 1u])) {
            continue;
        }
        // The slot to fill: the next free one, or the last (whose entry drops out).
        var j = cnt;
        if (cnt < k) {
            cnt++;
        } else {
            j = k - 1u;
        }
        while (j > 0u && before(c.empty, c.d, se[j - 1u], sd[j - 1u])) {
            sd[j] = sd[j - 1u];
            se[j] = se[j - 1u];
            sl[j] = sl[j - 1u];
            j--;
        }
        sd[j] = c.d;
        se[j] = c.empty;
        sl[j] = c.lab;
    }
    // An empty pixel's +inf distance is always beyond a (finite) cutoff.
    var votes: array<u32, MAX_K>;
    for (var a = 0u; a < k; a++) {
        var l = sl[a];
        if (params.use_cutoff != 0u && (se[a] || sd[a] > params.cutoff)) {
            l = params.classes;
        }
        votes[a] = l;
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
