//! import conv_io.wgsl
// The F(2×2, 3×3) Winograd pieces the Winograd conv kernels share (not a kernel itself): the input
// transform fused into the A loads (`conv_winograd.wgsl`, `conv_winograd_f16.wgsl`), the weight loads,
// and a row of the output transform Aᵀ (also `conv_winograd_reg.wgsl`). CPU twin: `fidnet::cpu::conv::conv3x3_winograd_f2`.

// One input row of the patch for one channel block: element offsets of its 3 columns and validity.
struct PatchRow {
    c0: u32,
    c1: u32,
    c2: u32,
    valid: vec3<bool>,
}

fn patch_row(y: i32, x0: i32) -> PatchRow {
    let h = i32(P.in_h);
    let w = i32(P.in_w);
    let ry = y >= 0 && y < h;
    let cy = u32(clamp(y, 0, h - 1)) * P.in_w;
    let x = vec3<i32>(x0, x0 + 1, x0 + 2);
    let ok = vec3<bool>(ry && x.x >= 0 && x.x < w, ry && x.y >= 0 && x.y < w, ry && x.z >= 0 && x.z < w);
    let cx = vec3<u32>(clamp(x, vec3<i32>(0), vec3<i32>(w - 1)));
    return PatchRow(cy + cx.x, cy + cx.y, cy + cx.z, ok);
}

fn at(r: PatchRow, k: u32, off: u32) -> vec4<f32> {
    var idx = r.c0;
    var ok = r.valid.x;
    if k == 1u {
        idx = r.c1;
        ok = r.valid.y;
    } else if k == 2u {
        idx = r.c2;
        ok = r.valid.z;
    }
    return select(vec4<f32>(0.0), vec4<f32>(inp[off + idx]), ok);
}

// The two transform-domain values (η = 2·hp, 2·hp + 1) of row combination sa·row a + sb·row b,
// channel block `cb` (clamped; zero past the chunk).
struct Pair {
    e0: vec4<f32>,
    e1: vec4<f32>,
}

fn load_a(ra: PatchRow, rb: PatchRow, sa: f32, sb: f32, hp: u32, cb: u32, ihw: u32) -> Pair {
    let ok = cb < P.in_blocks;
    let off = min(cb, P.in_blocks - 1u) * ihw;
    let r0 = sa * at(ra, 0u, off) + sb * at(rb, 0u, off);
    let r1 = sa * at(ra, 1u, off) + sb * at(rb, 1u, off);
    let r2 = sa * at(ra, 2u, off) + sb * at(rb, 2u, off);
    // Columns hp .. hp + 2 of Bᵀ's rows: η0 = c0 − c2, η1 = c1 + c2, η2 = c2 − c1, η3 = c1 − c3.
    var p = Pair(r0 - r2, r1 + r2);
    if hp == 1u {
        p = Pair(r1 - r0, r0 - r2);
    }
    if !ok {
        p = Pair(vec4<f32>(0.0), vec4<f32>(0.0));
    }
    return p;
}

// The B vec4 at transform position f, K row `4·cb + j`, output block `col` (global, clamped).
fn load_b(f: u32, cb: u32, j: u32, col: u32) -> vec4<f32> {
    let ok = cb < P.in_blocks;
    let row = (f * P.w_blocks + P.in_block0 + min(cb, P.in_blocks - 1u)) * 4u + j;
    return select(vec4<f32>(0.0), wts[row * P.w_cols + col], ok);
}

// Aᵀ row `o` (0: 1 1 1 0, 1: 0 1 −1 −1) applied to m[o], m[o+1], m[o+2].
fn at_row(o: u32, m0: vec4<f32>, m1: vec4<f32>, m2: vec4<f32>) -> vec4<f32> {
    return select(m0 - m1 - m2, m0 + m1 + m2, o == 0u);
}
