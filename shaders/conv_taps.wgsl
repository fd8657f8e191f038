// What the implicit-GEMM conv kernels (`conv.wgsl`, `conv_coop.wgsl`, `conv_subgroup.wgsl`) share
// (not a kernel itself): their kernel-size and stride specialisation, and where an A read at one
// tap lands. The host puts this file after `conv_io.wgsl`.

// Kernel size (1 or 3) and stride (1 or 2): pipeline specialisations.
override KSIZE: u32 = 3u;
override STRIDE: u32 = 1u;

// Where one A pixel reads at one tap: element offset inside a channel plane + validity.
struct TapPos {
    base: u32,
    valid: bool,
}

// The read of tap `tap` (ky·KSIZE + kx) for the output pixel whose window starts at input row
// `iy0`, column `ix0` (its position × STRIDE − padding).
fn tap_pos(tap: u32, iy0: i32, ix0: i32) -> TapPos {
    let ky = tap / KSIZE;
    let kx = tap - ky * KSIZE;
    let iy = iy0 + i32(ky);
    let ix = ix0 + i32(kx);
    let h = i32(P.in_h);
    let w = i32(P.in_w);
    let valid = iy >= 0 && iy < h && ix >= 0 && ix < w;
    // Clamped so that the load is in bounds even where `valid` is false (its value is then dropped).
    let cy = u32(clamp(iy, 0, h - 1));
    let cx = u32(clamp(ix, 0, w - 1));
    return TapPos(cy * P.in_w + cx, valid);
}
