//! import exact_f32.wgsl
// Hole filling, step 1 (one workgroup per row): seeds of the distance transform and row-local ranks.
// A seed is a pixel where (1 − r) > 0.1 is false; it starts at distance 0 with its 1-based rank among the
// row's seeds (fill_rows adds the rows above). Every pixel also gets its rank among the row's pixels with
// r > 0.1 (the depth table D of the reference), and the row's two totals go to `row_totals`.

override WG: u32 = 256u;

@group(0) @binding(1) var<storage, read> range_img: array<f32>;
@group(0) @binding(2) var<storage, read_write> dist: array<u32>;
@group(0) @binding(3) var<storage, read_write> labels: array<u32>;
@group(0) @binding(4) var<storage, read_write> vrank: array<u32>;
@group(0) @binding(5) var<storage, read_write> row_totals: array<vec2<u32>>;

const FAR: u32 = 0x7fffffffu;

var<workgroup> seed_scan: array<u32, WG>;
var<workgroup> valid_scan: array<u32, WG>;

fn is_seed(r: f32) -> bool {
    // `o` keeps the compiler from rewriting (1 − r) > 0.1 as r < 0.9, which rounds differently.
    return !(o(1.0 - r) > 0.1);
}

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) t: u32) {
    let y = wid.x;
    let w = params.width;
    // Each invocation owns a contiguous chunk of the row, so ranks come from one scan of chunk counts.
    let k = (w + WG - 1u) / WG;
    let j0 = min(t * k, w);
    let j1 = min(j0 + k, w);
    var ns = 0u;
    var nv = 0u;
    for (var j = j0; j < j1; j++) {
        let r = range_img[y * w + j];
        ns += select(0u, 1u, is_seed(r));
        nv += select(0u, 1u, r > 0.1);
    }
    seed_scan[t] = ns;
    valid_scan[t] = nv;
    workgroupBarrier();
    for (var off = 1u; off < WG; off *= 2u) {
        var a = seed_scan[t];
        var b = valid_scan[t];
        if (t >= off) {
            a += seed_scan[t - off];
            b += valid_scan[t - off];
        }
        workgroupBarrier();
        seed_scan[t] = a;
        valid_scan[t] = b;
        workgroupBarrier();
    }
    var rs = seed_scan[t] - ns;
    var rv = valid_scan[t] - nv;
    for (var j = j0; j < j1; j++) {
        let p = y * w + j;
        let r = range_img[p];
        if (is_seed(r)) {
            rs += 1u;
            dist[p] = 0u;
            labels[p] = rs;
        } else {
            dist[p] = FAR;
            labels[p] = 0u;
        }
        vrank[p] = rv;
        if (r > 0.1) {
            rv += 1u;
        }
    }
    if (t == WG - 1u) {
        row_totals[y] = vec2<u32>(seed_scan[t], valid_scan[t]);
    }
}
