//! import train/conv_grad.wgsl
// The convolution's weight gradient, one chunk of the reduction: partial[z][o][i·taps + tap] =
// Σ over output pixels p of chunk z of dy[n][o][p] · x[n][i][the input position tap reads]. An
// implicit GEMM: rows are output channels, columns (input channel, tap) — the OIHW order —, the
// reduction runs over the batch's output pixels, split into chunks (workgroup z) so that the grid
// grows with the image instead of each workgroup's loop; `conv_weight_grad_sum.wgsl` adds the
// chunks in order (no float atomics). CPU twin: `train::conv::conv2d_backward` (its weight gradient).

@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> dy: array<f32>;
@group(0) @binding(3) var<storage, read_write> partial: array<f32>;

// Output pixel `p` of the batch as (image, row, column), or none past `end`.
fn output_pixel(p: u32, end: u32) -> vec4<u32> {
    let plane = P.out_h * P.out_w;
    let n = p / plane;
    let y = (p - n * plane) / P.out_w;
    return vec4<u32>(n, y, p - n * plane - y * P.out_w, u32(p < end));
}

fn load_dy(px: vec4<u32>, o: u32) -> f32 {
    if px.w == 0u || o >= P.cout {
        return 0.0;
    }
    return dy[((px.x * P.cout + o) * P.out_h + px.y) * P.out_w + px.z];
}

// x at the input position that column `j` = (input channel, tap) of output pixel `px` reads.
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

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let columns = P.cin * P.kernel * P.kernel;
    let column0 = wid.x * GRAD_TILE;
    let channel0 = wid.y * GRAD_TILE;
    let start = wid.z * P.chunk;
    let end = min(start + P.chunk, P.batch * P.out_h * P.out_w);
    // Staging role: step row `k` (a pixel), 4 channels / columns from `4 · quad`.
    let k = lid / 16u;
    let quad = lid % 16u;
    var acc: array<vec4<f32>, 4>;
    for (var p0 = start; p0 < end; p0 += GRAD_STEP) {
        workgroupBarrier();
        let px = output_pixel(p0 + k, end);
        var a: vec4<f32>;
        var b: vec4<f32>;
        for (var e = 0u; e < 4u; e++) {
            a[e] = load_dy(px, channel0 + quad * 4u + e);
            b[e] = load_x(px, column0 + quad * 4u + e);
        }
        a_tile[lid] = a;
        b_tile[lid] = b;
        workgroupBarrier();
        multiply_step(&acc, lid / 16u, lid % 16u);
    }
    // Output role: channels 4 · (lid / 16) .., columns 4 · (lid % 16) ...
    for (var e = 0u; e < 4u; e++) {
        let o = channel0 + (lid / 16u) * 4u + e;
        for (var f = 0u; f < 4u; f++) {
            let j = column0 + (lid % 16u) * 4u + f;
            if o < P.cout && j < columns {
                partial[(wid.z * P.cout + o) * columns + j] = acc[e][f];
            }
        }
    }
}
