//! import train/lovasz_common.wgsl
//! import train/workgroup_sum.wgsl
// Along each present class's sorted row: the foreground seen so far (the block's scanned counts plus
// a scan within the block), the Lovász gradient g_j (the Jaccard loss's increment at j), each
// pixel's probability gradient g_j · d|fg − p|/dp over the present classes' count, and each block's
// share of the loss Σ error_j · g_j. With I = gts − fg seen and U = gts + background seen after
// entry j, the increment is 1/U at a foreground entry and I/((U − 1)·U) at a background one: the
// closed forms of J_j − J_{j−1}, which in f32 would cancel. Ignored pixels (sorted last) and absent
// classes get 0. CPU twin: `train::lovasz`.

@group(0) @binding(1) var<storage, read> probs: array<f32>;
@group(0) @binding(2) var<storage, read> labels: array<u32>;
@group(0) @binding(3) var<storage, read> pixels: array<u32>;
@group(0) @binding(4) var<storage, read> fg_offsets: array<u32>;
@group(0) @binding(5) var<storage, read> class_pixels: array<u32>;
@group(0) @binding(6) var<storage, read_write> grad: array<f32>;
@group(0) @binding(7) var<storage, read_write> loss_sums: array<f32>;

var<workgroup> fg_scan: array<u32, 256>;

fn is_present(c: u32) -> bool {
    return c != IGNORED_LABEL && class_pixels[c] > 0u;
}

// d|fg − p|/dp: −1 below the target, +1 above, 0 on it (PyTorch's `abs` backward).
fn error_slope(fg: bool, p: f32) -> f32 {
    let goal = select(0.0, 1.0, fg);
    return select(select(0.0, 1.0, p > goal), -1.0, p < goal);
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = wid.x;
    let c = wid.y;
    let i = block * 256u + lid;
    let inside = i < P.n;
    var pixel = 0u;
    var label = IGNORED_LABEL;
    if inside {
        pixel = pixels[c * P.n + i];
        label = labels[pixel];
    }
    let valid = inside && label != IGNORED_LABEL && is_present(c);
    let fg = valid && label == c;
    fg_scan[lid] = u32(fg);
    // Hillis–Steele inclusive scan of the block's foreground flags.
    for (var step = 1u; step < 256u; step <<= 1u) {
        workgroupBarrier();
        let add = select(0u, fg_scan[lid - step], lid >= step);
        workgroupBarrier();
        fg_scan[lid] += add;
    }
    workgroupBarrier();
    var present = 0u;
    for (var k = 0u; k < P.classes; k++) {
        present += u32(is_present(k));
    }
    var share = 0.0;
    if valid {
        let gts = f32(class_pixels[c]);
        let fg_seen = f32(fg_offsets[c * P.blocks + block] + fg_scan[lid]);
        // Valid entries come first, so the i + 1 entries up to here are all valid; `seen` is U.
        let seen = gts + f32(i + 1u) - fg_seen;
        let g = select((gts - fg_seen) / ((seen - 1.0) * seen), 1.0 / seen, fg);
        let image = pixel / P.plane;
        let at = (image * P.classes + c) * P.plane + pixel % P.plane;
        let p = probs[at];
        share = abs(select(0.0, 1.0, fg) - p) * g;
        grad[at] = g * error_slope(fg, p) / f32(present);
    } else if inside {
        let image = pixel / P.plane;
        grad[(image * P.classes + c) * P.plane + pixel % P.plane] = 0.0;
    }
    let total = workgroup_sum(lid, vec2<f32>(share, 0.0)).x;
    if lid == 0u {
        loss_sums[c * P.blocks + block] = total;
    }
}
