//! import train/conv_grad.wgsl
// The convolution's data gradient, a transposed convolution: dx[n][i][iy][ix] = Σ_o Σ_tap
// w[o][i][tap] · dy[n][o][oy][ox] over the output positions (oy, ox) whose tap reads (iy, ix). An
// implicit GEMM: rows are input pixels (batch · in_h · in_w), columns input channels, the reduction
// runs over (tap, output channel); workgroup (x, y) takes channels x·64 .. and pixels y·64 ...
// CPU twin: `train::conv::conv2d_backward` (its input gradient).

@group(0) @binding(1) var<storage, read> dy: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read_write> dx: array<f32>;

// Input pixel `p` as (image, row, column), or none past the batch.
fn input_pixel(p: u32) -> vec4<u32> {
    let plane = P.in_h * P.in_w;
    let n = p / plane;
    let y = (p - n * plane) / P.in_w;
    return vec4<u32>(n, y, p - n * plane - y * P.in_w, u32(p < P.batch * plane));
}

// The output coordinate whose tap `t` reads input coordinate `i`, or `len` where none does.
fn tap_reader(i: u32, t: u32, len: u32) -> u32 {
    let num = i32(i + P.pad) - i32(t);
    if num < 0 || num % i32(P.stride) != 0 {
        return len;
    }
    return min(u32(num) / P.stride, len);
}

// dy of output channel `o` at the output position tap (ky, kx) of input pixel `px` reads from.
fn load_dy(px: vec4<u32>, o: u32, ky: u32, kx: u32) -> f32 {
    let oy = tap_reader(px.y, ky, P.out_h);
    let ox = tap_reader(px.z, kx, P.out_w);
    if px.w == 0u || o >= P.cout || oy >= P.out_h || ox >= P.out_w {
        return 0.0;
    }
    return dy[((px.x * P.cout + o) * P.out_h + oy) * P.out_w + ox];
}

fn load_weight(o: u32, i: u32, tap: u32) -> f32 {
    if o >= P.cout || i >= P.cin {
        return 0.0;
    }
    return weight[(o * P.cin + i) * P.kernel * P.kernel + tap];
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let channel0 = wid.x * GRAD_TILE;
    let pixel0 = wid.y * GRAD_TILE;
    // Staging role: step row `k`, 4 pixels / channels from `4 · quad`.
    let k = lid / 16u;
    let quad = lid % 16u;
    var mine: array<vec4<u32>, 4>;
    for (var e = 0u; e < 4u; e++) {
        mine[e] = input_pixel(pixel0 + quad * 4u + e);
    }
    var acc: array<vec4<f32>, 4>;
    for (var tap = 0u; tap < P.kernel * P.kernel; tap++) {
        let ky = tap / P.kernel;
        let kx = tap - ky * P.kernel;
        for (var o0 = 0u; o0 < P.cout; o0 += GRAD_STEP) {
            workgroupBarrier();
            var a: vec4<f32>;
            var b: vec4<f32>;
            for (var e = 0u; e < 4u; e++) {
                a[e] = load_dy(mine[e], o0 + k, ky, kx);
                b[e] = load_weight(o0 + k, channel0 + quad * 4u + e, tap);
            }
            a_tile[lid] = a;
            b_tile[lid] = b;
            workgroupBarrier();
            multiply_step(&acc, lid / 16u, lid % 16u);
        }
    }
    // Output role: pixels 4 · (lid / 16) .., channels 4 · (lid % 16) ...
    for (var e = 0u; e < 4u; e++) {
        let px = input_pixel(pixel0 + (lid / 16u) * 4u + e);
        for (var f = 0u; f < 4u; f++) {
            let i = channel0 + (lid % 16u) * 4u + f;
            if px.w == 0u || i >= P.cin {
                continue;
            }
            let at = ((px.x * P.cin + i) * P.in_h + px.y) * P.in_w + px.z;
            var g = acc[e][f];
            if P.accumulate != 0u {
                g += dx[at];
            }
            dx[at] = g;
        }
    }
}
