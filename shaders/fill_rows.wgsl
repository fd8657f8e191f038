//! import projection_params.wgsl
// Hole filling, step 2 (a single workgroup walks the rows): OpenCV's sequential two-pass labelled L1
// distance transform (`distanceTransformWithLabels(mask, DIST_L1, 5, DIST_LABEL_PIXEL)`), reproduced exactly.
//
// Forward pass, rows top to bottom. Each pixel first takes the best of its upper neighbours (−2,−1) (−2,+1)
// (−1,−2) (−1,−1) (−1,0) (−1,+1) (−1,+2) with costs 3 3 3 2 1 2 3, strictly smaller wins in that order,
// starting from "infinitely far" (seeds keep distance 0). That gives c[j]. The (0,−1) tap then makes the row
// a min-plus prefix scan: d[j] = min over k ≤ j of c[k] + (j − k), ties to the largest k (c[j] beats
// d[j−1] + 1 on ties). With key[k] = c[k] + (W − 1 − k) this is a prefix minimum of keys, later wins ties,
// which is associative: each invocation reduces its chunk, the workgroup scans the 256 chunk results, and
// each invocation re-walks its chunk with the incoming carry.
// Backward pass, rows bottom to top, the mirror: only pixels farther than 1 test the lower neighbours
// (+2,+1) (+2,−1) (+1,+2) (+1,+1) (+1,0) (+1,−1) (+1,−2) starting from their forward value, then a suffix
// scan for (0,+1) with ties to the smallest k (key[k] = c[k] + k). Pixels at distance ≤ 1 can never be
// improved by the scan, as in the sequential code.
// First of all it turns the per-row seed/valid totals into row offsets (exclusive prefix sums, with the
// grand totals after the last row), which makes the seed labels global row-major ranks.

override WG: u32 = 256u;

@group(0) @binding(1) var<storage, read> row_totals: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read_write> row_offsets: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read_write> dist: array<u32>;
@group(0) @binding(4) var<storage, read_write> labels: array<u32>;

const FAR: u32 = 0x7fffffffu;
const INF: u32 = 0xffffffffu;

var<workgroup> scan_a: array<u32, WG>;
var<workgroup> scan_b: array<u32, WG>;

// One chamfer tap: adopt (dist + cost, label) of pixel (y, x) if strictly better.
fn tap(best: ptr<function, vec2<u32>>, y: i32, x: i32, cost: u32) {
    let h = i32(params.height);
    let w = i32(params.width);
    if (y < 0 || x < 0 || y >= h || x >= w) {
        return;
    }
    let q = u32(y) * params.width + u32(x);
    let dq = dist[q];
    if (dq == FAR) {
        return;
    }
    let c = dq + cost;
    if (c < (*best).x) {
        *best = vec2<u32>(c, labels[q]);
    }
}

// Inclusive scan of (key, label) pairs in scan_a/scan_b. Prefix (forward = true): the entry to the left is
// older and wins only if strictly smaller; suffix: the same from the right.
fn scan_pairs(t: u32, forward: bool) {
    for (var off = 1u; off < WG; off *= 2u) {
        var k = scan_a[t];
        var l = scan_b[t];
        var other = INF;
        var other_l = 0u;
        if (forward && t >= off) {
            other = scan_a[t - off];
            other_l = scan_b[t - off];
        }
        if (!forward && t + off < WG) {
            other = scan_a[t + off];
            other_l = scan_b[t + off];
        }
        if (other < k) {
            k = other;
            l = other_l;
        }
        workgroupBarrier();
        scan_a[t] = k;
        scan_b[t] = l;
        workgroupBarrier();
    }
}

@compute @workgroup_size(WG)
fn main(@builtin(local_invocation_index) t: u32) {
    let h = params.height;
    let w = params.width;

    // Row offsets of seeds (labels) and valid pixels (depth table).
    var carry_s = 0u;
    var carry_v = 0u;
    for (var base = 0u; base < h; base += WG) {
        let y = base + t;
        var v = vec2<u32>(0u, 0u);
        if (y < h) {
            v = row_totals[y];
        }
        scan_a[t] = v.x;
        scan_b[t] = v.y;
        workgroupBarrier();
        for (var off = 1u; off < WG; off *= 2u) {
            var a = scan_a[t];
            var b = scan_b[t];
            if (t >= off) {
                a += scan_a[t - off];
                b += scan_b[t - off];
            }
            workgroupBarrier();
            scan_a[t] = a;
            scan_b[t] = b;
            workgroupBarrier();
        }
        if (y < h) {
            row_offsets[y] = vec2<u32>(carry_s + scan_a[t] - v.x, carry_v + scan_b[t] - v.y);
        }
        carry_s += scan_a[WG - 1u];
        carry_v += scan_b[WG - 1u];
        workgroupBarrier();
    }
    if (t == 0u) {
        row_offsets[h] = vec2<u32>(carry_s, carry_v);
    }
    storageBarrier();

    let k = (w + WG - 1u) / WG;
    let j0 = min(t * k, w);
    let j1 = min(j0 + k, w);
    let wm1 = w - 1u;

    // Forward pass.
    for (var y = 0u; y < h; y++) {
        let seed_off = row_offsets[y].x;
        var agg = INF;
        var agg_l = 0u;
        for (var j = j0; j < j1; j++) {
            let p = y * w + j;
            var best = vec2<u32>(dist[p], labels[p]);
            if (best.x == 0u) {
                best.y += seed_off;
            } else {
                let yi = i32(y);
                let xi = i32(j);
                tap(&best, yi - 2, xi - 1, 3u);
                tap(&best, yi - 2, xi + 1, 3u);
                tap(&best, yi - 1, xi - 2, 3u);
                tap(&best, yi - 1, xi - 1, 2u);
                tap(&best, yi - 1, xi, 1u);
                tap(&best, yi - 1, xi + 1, 2u);
                tap(&best, yi - 1, xi + 2, 3u);
            }
            dist[p] = best.x;
            labels[p] = best.y;
            let key = select(best.x + (wm1 - j), INF, best.x == FAR);
            if (key <= agg) {
                agg = key;
                agg_l = best.y;
            }
        }
        scan_a[t] = agg;
        scan_b[t] = agg_l;
        workgroupBarrier();
        scan_pairs(t, true);
        var ck = INF;
        var cl = 0u;
        if (t > 0u) {
            ck = scan_a[t - 1u];
            cl = scan_b[t - 1u];
        }
        for (var j = j0; j < j1; j++) {
            let p = y * w + j;
            let d = dist[p];
            let key = select(d + (wm1 - j), INF, d == FAR);
            if (key <= ck) {
                ck = key;
                cl = labels[p];
            }
            if (ck != INF) {
                dist[p] = ck - (wm1 - j);
                labels[p] = cl;
            }
        }
        // Row y must be complete (and visible) before row y + 1 reads it.
        storageBarrier();
    }

    // Backward pass.
    for (var yy = 0u; yy < h; yy++) {
        let y = h - 1u - yy;
        var agg = INF;
        var agg_l = 0u;
        for (var jj = j0; jj < j1; jj++) {
            let j = j1 - 1u - (jj - j0);
            let p = y * w + j;
            var best = vec2<u32>(dist[p], labels[p]);
            if (best.x > 1u) {
                let yi = i32(y);
                let xi = i32(j);
                tap(&best, yi + 2, xi + 1, 3u);
                tap(&best, yi + 2, xi - 1, 3u);
                tap(&best, yi + 1, xi + 2, 3u);
                tap(&best, yi + 1, xi + 1, 2u);
                tap(&best, yi + 1, xi, 1u);
                tap(&best, yi + 1, xi - 1, 2u);
                tap(&best, yi + 1, xi - 2, 3u);
                dist[p] = best.x;
                labels[p] = best.y;
            }
            let key = select(best.x + j, INF, best.x == FAR);
            if (key <= agg) {
                agg = key;
                agg_l = best.y;
            }
        }
        scan_a[t] = agg;
        scan_b[t] = agg_l;
        workgroupBarrier();
        scan_pairs(t, false);
        var ck = INF;
        var cl = 0u;
        if (t + 1u < WG) {
            ck = scan_a[t + 1u];
            cl = scan_b[t + 1u];
        }
        for (var jj = j0; jj < j1; jj++) {
            let j = j1 - 1u - (jj - j0);
            let p = y * w + j;
            let d = dist[p];
            let key = select(d + j, INF, d == FAR);
            if (key <= ck) {
                ck = key;
                cl = labels[p];
            }
            if (ck != INF) {
                dist[p] = ck - j;
                labels[p] = cl;
            }
        }
        storageBarrier();
    }
}
