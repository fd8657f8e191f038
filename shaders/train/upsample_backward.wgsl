// The FID upsample's backward (`align_corners=True`) as a gather: each input pixel sums the output
// gradients of the pixels that read it, each with the blend weight the forward read it with, so no
// two invocations write one value (no float atomics). The forward's blend along an axis: output o
// reads `first = min(⌊o · scale⌋, len − 1)` with 1 − l and `second = min(first + 1, len − 1)` with
// l = o · scale − first; `scale` = (len − 1)/(out − 1) is the host's f32 value, as the CPU's.
// CPU twin: `train::fid::upsample_backward` (a scatter).

struct Params {
    // Images × channels.
    planes: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    row_len: u32,
    scale_y: f32,
    scale_x: f32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> dy: array<f32>;
@group(0) @binding(2) var<storage, read_write> dx: array<f32>;

// The weight with which output coordinate `o` reads input coordinate `i` (0 where it does not).
fn blend_weight(o: u32, i: u32, scale: f32, len: u32) -> f32 {
    let src = f32(o) * scale;
    let first = min(u32(floor(src)), len - 1u);
    let second = min(first + 1u, len - 1u);
    let l = src - f32(first);
    return select(0.0, 1.0 - l, first == i) + select(0.0, l, second == i);
}

// The output coordinates `lo .. hi` that may read input coordinate `i`: o · scale within
// (i − 1, i + 1), widened by one each side against the division's rounding; all where scale is 0.
fn readers(i: u32, scale: f32, out: u32) -> vec2<u32> {
    if scale <= 0.0 {
        return vec2<u32>(0u, out);
    }
    let lo = max(floor((f32(i) - 1.0) / scale) - 1.0, 0.0);
    let hi = min(ceil((f32(i) + 1.0) / scale) + 2.0, f32(out));
    return vec2<u32>(u32(lo), u32(hi));
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    let in_plane = P.in_h * P.in_w;
    if i >= P.planes * in_plane {
        return;
    }
    let plane = i / in_plane;
    let iy = (i - plane * in_plane) / P.in_w;
    let ix = i - plane * in_plane - iy * P.in_w;
    let rows = readers(iy, P.scale_y, P.out_h);
    let cols = readers(ix, P.scale_x, P.out_w);
    let base = plane * P.out_h * P.out_w;
    var acc = 0.0;
    for (var oy = rows.x; oy < rows.y; oy++) {
        let wy = blend_weight(oy, iy, P.scale_y, P.in_h);
        if wy == 0.0 {
            continue;
        }
        for (var ox = cols.x; ox < cols.y; ox++) {
            let wx = blend_weight(ox, ix, P.scale_x, P.in_w);
            acc += wy * wx * dy[base + oy * P.out_w + ox];
        }
    }
    dx[i] = acc;
}
