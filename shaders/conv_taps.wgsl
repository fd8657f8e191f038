//! import conv_io.wgsl
// What the implicit-GEMM conv kernels (`conv.wgsl`, `conv_coop.wgsl`, `conv_subgroup.wgsl`) share
// (not a kernel itself): their kernel-size and stride specialisation, and where an A read at one
// tap lands (`window`, `tap_pos`).

// Kernel size (1 or 3) and stride (1 or 2): pipeline specialisations.
override KSIZE: u32 = 3u;
override STRIDE: u32 = 1u;

// Where one A pixel reads at one tap: element offset inside a channel plane + validity.
struct TapPos {
    base: u32,
    valid: bool,
}

// Input column and row where output pixel p's window starts (its position × STRIDE − padding).
fn window(p: u32) -> vec2<i32> {
    let oy = p / P.out_w;
    let ox = p - oy * P.out_w;
    let pad = i32((KSIZE - 1u) / 2u);
    return vec2<i32>(i32(ox * STRIDE) - pad, i32(oy * STRIDE) - pad);
}

// The read of tap `tap` (ky·KSIZE + kx) for the output pixel whose window starts at `win`.
fn tap_pos(tap: u32, win: vec2<i32>) -> TapPos {
    let ky = tap / KSIZE;
    let kx = tap - ky * KSIZE;
    let iy = win.y + i32(ky);
    let ix = win.x + i32(kx);
    let h = i32(P.in_h);
    let w = i32(P.in_w);
    let valid = iy >= 0 && iy < h && ix >= 0 && ix < w;
    // Clamped so that the load is in bounds even where `valid` is false (its value is then dropped).
    let cy = u32(clamp(iy, 0, h - 1));
    let cx = u32(clamp(ix, 0, w - 1));
    return TapPos(cy * P.in_w + cx, valid);
}
