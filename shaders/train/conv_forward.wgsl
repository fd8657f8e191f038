//! import train/conv_grad.wgsl
// The train-mode convolution's forward: y[n][o][oy][ox] = bias[o] + Σ_i Σ_tap w[o][i][tap] ·
// x[n][i][the input position tap reads], unfolded (no BatchNorm in it: train mode normalises
// after, with batch statistics). An implicit GEMM: rows are output pixels (batch · out_h · out_w),
// columns output channels, the reduction runs over (input channel, tap) — the OIHW order, so a
// weight row is read contiguously —; workgroup (x, y) takes channels x·64 .. and pixels y·64 ...
// CPU twin: `train::conv::conv2d_forward`.

@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;

// Output pixel `p` as (image, row, column), or none past the batch.
fn output_pixel(p: u32) -> vec4<u32> {
    let plane = P.out_h * P.out_w;
    let n = p / plane;
    let r = (p - n * plane) / P.out_w;
    return vec4<u32>(n, r, p - n * plane - r * P.out_w, u32(p < P.batch * plane));
}

// x at the input position that reduction index `j` = (input channel, tap) of output pixel `px` reads.
fn load_x(px: vec4<u32>, j: u32) -> f32 {
    let taps = P.kernel * P.kernel;
    let i = j / taps;
    let tap = j - i * taps;
    let ky = tap / P.kernel;
    let iy = tap_source(px.y, ky);
    let ix = tap_source(px.z, tap - ky * P.kernel);
    let inside = iy >= 0 && iy < i32(P.in_h) && ix >= 0 && ix < i32(P.in_w);
    if px.w == 0u || i >= P.cin || !inside {
        return 0.0;
    }
    return x[((px.x * P.cin + i) * P.in_h + u32(iy)) * P.in_w + u32(ix)];
}

fn load_weight(o: u32, j: u32, depth: u32) -> f32 {
    if o >= P.cout || j >= depth {
        return 0.0;
    }
    return weight[o * depth + j];
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let depth = P.cin * P.kernel * P.kernel;
    let channel0 = wid.x * GRAD_TILE;
    let pixel0 = wid.y * GRAD_TILE;
    // Staging role: step row `k` (a reduction index), 4 pixels / channels from `4 · quad`.
    let k = lid / 16u;
    let quad = lid % 16u;
    var mine: array<vec4<u32>, 4>;
    for (var e = 0u; e < 4u; e++) {
        mine[e] = output_pixel(pixel0 + quad * 4u + e);
    }
    var acc: array<vec4<f32>, 4>;
    for (var j0 = 0u; j0 < depth; j0 += GRAD_STEP) {
        workgroupBarrier();
        var a: vec4<f32>;
        var b: vec4<f32>;
        for (var e = 0u; e < 4u; e++) {
            a[e] = load_x(mine[e], j0 + k);
            b[e] = load_weight(channel0 + quad * 4u + e, j0 + k, depth);
        }
        a_tile[lid] = a;
        b_tile[lid] = b;
        workgroupBarrier();
        multiply_step(&acc, lid / 16u, lid % 16u);
    }
    // Output role: pixels 4 · (lid / 16) .., channels 4 · (lid % 16) ...
    for (var e = 0u; e < 4u; e++) {
        let px = output_pixel(pixel0 + (lid / 16u) * 4u + e);
        for (var f = 0u; f < 4u; f++) {
            let o = channel0 + (lid % 16u) * 4u + f;
            if px.w == 0u || o >= P.cout {
                continue;
            }
            var v = acc[e][f];
            if P.has_bias != 0u {
                v += bias[o];
            }
            y[((px.x * P.cout + o) * P.out_h + px.y) * P.out_w + px.z] = v;
        }
    }
}
