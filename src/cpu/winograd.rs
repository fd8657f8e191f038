//! The CPU reference's Winograd minimal filtering F(m×m, 3×3): the transform matrices every
//! executor shares ([`WinogradTile`]: `Bᵀ`, `G`, `Aᵀ` of [`F2`], [`F4`], [`F6`]; the weights'
//! `G g Gᵀ` in f64, [`transform_kernel`]) and the plain 3×3 convolutions the GPU's Winograd kernels
//! are compared with ([`conv3x3_winograd_f2`], [`conv3x3_winograd_f4`]: same transforms, same order
//! of operations). A leaf: the fast CPU path, the GPU weight packers and the tests import it.

use crate::model::shape::ConvShape;

/// Output tile side of F(4×4, 3×3).
const OUT_TILE: usize = 4;
/// Transform positions of F(4×4, 3×3) (6×6).
const POSITIONS: usize = 36;

/// `Bᵀ`, `G`, `Aᵀ` of one Winograd variant (row-major, in f64).
pub trait WinogradTile {
    /// Output tile side.
    const M: usize;
    /// Input tile side (`M + 2`).
    const N: usize;
    /// `Bᵀ`, N×N.
    const BT: &'static [f64];
    /// `G`, N×3.
    const G: &'static [f64];
    /// `Aᵀ`, M×N.
    const AT: &'static [f64];
}

/// F(2×2, 3×3): 16 products per 4 outputs (2.25× fewer multiplications than direct).
pub struct F2;
/// F(4×4, 3×3): 36 products per 16 outputs (4×).
pub struct F4;
/// F(6×6, 3×3): 64 products per 36 outputs (5.06×), larger rounding error.
pub struct F6;

impl WinogradTile for F2 {
    const M: usize = 2;
    const N: usize = 4;
    #[rustfmt::skip]
    const BT: &'static [f64] = &[
        1.0, 0.0, -1.0, 0.0,
        0.0, 1.0, 1.0, 0.0,
        0.0, -1.0, 1.0, 0.0,
        0.0, 1.0, 0.0, -1.0,
    ];
    #[rustfmt::skip]
    const G: &'static [f64] = &[
        1.0, 0.0, 0.0,
        0.5, 0.5, 0.5,
        0.5, -0.5, 0.5,
        0.0, 0.0, 1.0,
    ];
    #[rustfmt::skip]
    const AT: &'static [f64] = &[
        1.0, 1.0, 1.0, 0.0,
        0.0, 1.0, -1.0, -1.0,
    ];
}

impl WinogradTile for F4 {
    const M: usize = 4;
    const N: usize = 6;
    #[rustfmt::skip]
    const BT: &'static [f64] = &[
        4.0, 0.0, -5.0, 0.0, 1.0, 0.0,
        0.0, -4.0, -4.0, 1.0, 1.0, 0.0,
        0.0, 4.0, -4.0, -1.0, 1.0, 0.0,
        0.0, -2.0, -1.0, 2.0, 1.0, 0.0,
        0.0, 2.0, -1.0, -2.0, 1.0, 0.0,
        0.0, 4.0, 0.0, -5.0, 0.0, 1.0,
    ];
    #[rustfmt::skip]
    const G: &'static [f64] = &[
        1.0 / 4.0, 0.0, 0.0,
        -1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0,
        -1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0,
        1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0,
        1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0,
        0.0, 0.0, 1.0,
    ];
    #[rustfmt::skip]
    const AT: &'static [f64] = &[
        1.0, 1.0, 1.0, 1.0, 1.0, 0.0,
        0.0, 1.0, -1.0, 2.0, -2.0, 0.0,
        0.0, 1.0, 1.0, 4.0, 4.0, 0.0,
        0.0, 1.0, -1.0, 8.0, -8.0, 1.0,
    ];
}

impl WinogradTile for F6 {
    const M: usize = 6;
    const N: usize = 8;
    #[rustfmt::skip]
    const BT: &'static [f64] = &[
        1.0, 0.0, -21.0 / 4.0, 0.0, 21.0 / 4.0, 0.0, -1.0, 0.0,
        0.0, 1.0, 1.0, -17.0 / 4.0, -17.0 / 4.0, 1.0, 1.0, 0.0,
        0.0, -1.0, 1.0, 17.0 / 4.0, -17.0 / 4.0, -1.0, 1.0, 0.0,
        0.0, 0.5, 0.25, -2.5, -1.25, 2.0, 1.0, 0.0,
        0.0, -0.5, 0.25, 2.5, -1.25, -2.0, 1.0, 0.0,
        0.0, 2.0, 4.0, -2.5, -5.0, 0.5, 1.0, 0.0,
        0.0, -2.0, 4.0, 2.5, -5.0, -0.5, 1.0, 0.0,
        0.0, -1.0, 0.0, 21.0 / 4.0, 0.0, -21.0 / 4.0, 0.0, 1.0,
    ];
    #[rustfmt::skip]
    const G: &'static [f64] = &[
        1.0, 0.0, 0.0,
        -2.0 / 9.0, -2.0 / 9.0, -2.0 / 9.0,
        -2.0 / 9.0, 2.0 / 9.0, -2.0 / 9.0,
        1.0 / 90.0, 1.0 / 45.0, 2.0 / 45.0,
        1.0 / 90.0, -1.0 / 45.0, 2.0 / 45.0,
        32.0 / 45.0, 16.0 / 45.0, 8.0 / 45.0,
        32.0 / 45.0, -16.0 / 45.0, 8.0 / 45.0,
        0.0, 0.0, 1.0,
    ];
    #[rustfmt::skip]
    const AT: &'static [f64] = &[
        1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0,
        0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5, 0.0,
        0.0, 1.0, 1.0, 4.0, 4.0, 0.25, 0.25, 0.0,
        0.0, 1.0, -1.0, 8.0, -8.0, 0.125, -0.125, 0.0,
        0.0, 1.0, 1.0, 16.0, 16.0, 1.0 / 16.0, 1.0 / 16.0, 0.0,
        0.0, 1.0, -1.0, 32.0, -32.0, 1.0 / 32.0, -1.0 / 32.0, 1.0,
    ];
}

/// `G g Gᵀ` (N×N, row-major, first N² of 64) of one 3×3 kernel `g`, in f64.
pub fn transform_kernel<W: WinogradTile>(g: &[f32]) -> [f64; 64] {
    let n = W::N;
    let mut t = [0.0f64; 24];
    for i in 0..n {
        for j in 0..3 {
            t[i * 3 + j] = (0..3).map(|k| W::G[i * 3 + k] * g[k * 3 + j] as f64).sum();
        }
    }
    let mut u = [0.0f64; 64];
    for i in 0..n {
        for j in 0..n {
            u[i * n + j] = (0..3).map(|k| t[i * 3 + k] * W::G[j * 3 + k]).sum();
        }
    }
    u
}

/// 3×3 stride-1 pad-1 convolution by Winograd F(2×2, 3×3), computed as `conv_winograd.wgsl` computes
/// it (its CPU twin): weights transformed in f64 and rounded once, then per 2×2 output tile the f32
/// input transform `Bᵀ d B`, 16 f32 dot products over the input channels and the f32 output transform
/// `Aᵀ M A` plus the bias. Same arguments and result as [`crate::cpu::conv::conv2d`] for a 3×3 stride-1 `shape`.
pub fn conv3x3_winograd_f2(
    input: &[f32],
    shape: &ConvShape,
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    assert!(
        shape.is_3x3_s1(),
        "winograd F(2x2, 3x3): a 3x3 stride-1 shape"
    );
    assert_eq!(input.len(), shape.input_len(), "winograd input size");
    assert_eq!(weight.len(), shape.weight_len(), "winograd weight size");
    let ConvShape {
        cin,
        cout,
        in_h: h,
        in_w: w,
        ..
    } = *shape;
    // u[(co·cin + ci)·16 + f]
    let u: Vec<f32> = (0..cout * cin)
        .flat_map(|i| transform_kernel::<F2>(&weight[i * 9..i * 9 + 9])[..16].to_vec())
        .map(|v| v as f32)
        .collect();
    let (th, tw) = (h.div_ceil(2), w.div_ceil(2));
    let mut out = vec![0.0f32; cout * h * w];
    let mut v = vec![0.0f32; cin * 16];
    for ty in 0..th {
        for tx in 0..tw {
            for ci in 0..cin {
                let d = patch4(&input[ci * h * w..(ci + 1) * h * w], h, w, ty, tx);
                v[ci * 16..ci * 16 + 16].copy_from_slice(&winograd_f2_input(&d));
            }
            for co in 0..cout {
                let mut m = [0.0f32; 16];
                for ci in 0..cin {
                    let uc = &u[(co * cin + ci) * 16..][..16];
                    for f in 0..16 {
                        m[f] += uc[f] * v[ci * 16 + f];
                    }
                }
                let y = winograd_f2_output(&m);
                let b = bias.map_or(0.0, |b| b[co]);
                for (k, &yk) in y.iter().enumerate() {
                    let (py, px) = (2 * ty + k / 2, 2 * tx + k % 2);
                    if py < h && px < w {
                        out[(co * h + py) * w + px] = yk + b;
                    }
                }
            }
        }
    }
    out
}

/// The 4×4 input patch of 2×2 tile `(ty, tx)` (rows `2ty−1 ..`, zero outside the plane).
fn patch4(plane: &[f32], h: usize, w: usize, ty: usize, tx: usize) -> [f32; 16] {
    let mut d = [0.0f32; 16];
    for (i, di) in d.iter_mut().enumerate() {
        let (y, x) = ((2 * ty + i / 4) as isize - 1, (2 * tx + i % 4) as isize - 1);
        if y >= 0 && (y as usize) < h && x >= 0 && (x as usize) < w {
            *di = plane[y as usize * w + x as usize];
        }
    }
    d
}

/// `Bᵀ d B` of F(2×2, 3×3) in the shader's order (rows, then columns).
fn winograd_f2_input(d: &[f32; 16]) -> [f32; 16] {
    let bt = |a: [f32; 4]| [a[0] - a[2], a[1] + a[2], a[2] - a[1], a[1] - a[3]];
    let mut r = [[0.0f32; 4]; 4];
    for c in 0..4 {
        let col = bt([d[c], d[4 + c], d[8 + c], d[12 + c]]);
        for (xi, &v) in col.iter().enumerate() {
            r[xi][c] = v;
        }
    }
    let mut o = [0.0f32; 16];
    for xi in 0..4 {
        o[xi * 4..xi * 4 + 4].copy_from_slice(&bt(r[xi]));
    }
    o
}

/// `Aᵀ M A` of F(2×2, 3×3): the 2×2 outputs (row-major) in the shader's order (columns, then rows).
fn winograd_f2_output(m: &[f32; 16]) -> [f32; 4] {
    let at = |o: usize, a: f32, b: f32, c: f32| if o == 0 { a + b + c } else { a - b - c };
    let mut y = [0.0f32; 4];
    for (k, yk) in y.iter_mut().enumerate() {
        let (oy, ox) = (k / 2, k % 2);
        let r: Vec<f32> = (0..3)
            .map(|j| {
                let row = (oy + j) * 4 + ox;
                at(ox, m[row], m[row + 1], m[row + 2])
            })
            .collect();
        *yk = at(oy, r[0], r[1], r[2]);
    }
    y
}

/// `Bᵀ d` of one column or row of six values (the factored sums of the shader's `bt`).
fn bt(d: [f32; 6]) -> [f32; 6] {
    [
        4.0 * d[0] - 5.0 * d[2] + d[4],
        (d[3] + d[4]) - 4.0 * (d[1] + d[2]),
        (d[4] - d[3]) + 4.0 * (d[1] - d[2]),
        (d[4] - d[2]) + 2.0 * (d[3] - d[1]),
        (d[4] - d[2]) + 2.0 * (d[1] - d[3]),
        4.0 * d[1] - 5.0 * d[3] + d[5],
    ]
}

/// `Aᵀ m` of six values (the shader's `at`).
fn at(m: [f32; 6]) -> [f32; 4] {
    let (a, b) = (m[1] + m[2], m[1] - m[2]);
    let (c, d) = (m[3] + m[4], m[3] - m[4]);
    [m[0] + a + c, b + 2.0 * d, a + 4.0 * c, b + 8.0 * d + m[5]]
}

/// `Bᵀ d B` of the 6×6 tile of planar `plane` (`h`×`w`) whose output tile is `(ty, tx)`, as ξ = 6·r + c.
fn input_tile(plane: &[f32], h: usize, w: usize, ty: usize, tx: usize) -> [f32; POSITIONS] {
    let px = |y: isize, x: isize| {
        let inside = (0..h as isize).contains(&y) && (0..w as isize).contains(&x);
        if inside {
            plane[y as usize * w + x as usize]
        } else {
            0.0
        }
    };
    let (y0, x0) = ((ty * OUT_TILE) as isize - 1, (tx * OUT_TILE) as isize - 1);
    // Columns first (cols[c][r] = Σ_k Bᵀ[r][k] d[k][c]), then rows, as the shader.
    let cols: [[f32; 6]; 6] = std::array::from_fn(|c| {
        bt(std::array::from_fn(|k| {
            px(y0 + k as isize, x0 + c as isize)
        }))
    });
    let mut v = [0.0f32; POSITIONS];
    for (r, row) in v.chunks_exact_mut(6).enumerate() {
        row.copy_from_slice(&bt(std::array::from_fn(|c| cols[c][r])));
    }
    v
}

/// `Aᵀ m A` of one tile's 36 products: the 4×4 outputs, row-major.
fn output_tile(m: &[f32; POSITIONS]) -> [[f32; 4]; 4] {
    // Columns first (cols[c][a] = Σ_r Aᵀ[a][r] m[r][c]), then rows, as the shader.
    let cols: [[f32; 4]; 6] = std::array::from_fn(|c| at(std::array::from_fn(|r| m[r * 6 + c])));
    std::array::from_fn(|a| at(std::array::from_fn(|c| cols[c][a])))
}

/// 3×3 stride-1 pad-1 convolution by Winograd F(4×4, 3×3), computed as the GPU's three kernels
/// (`winograd_f4_input.wgsl`, 36 GEMMs, `winograd_f4_output.wgsl`) compute it (their CPU twin): planar `[cin][h][w]` input, OIHW 3×3 weights, `[cout][h][w]`
/// output with the bias added (residual and activation are the caller's, as for the other twins).
pub fn conv3x3_winograd_f4(
    input: &[f32],
    shape: &ConvShape,
    weight_oihw: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    assert!(shape.is_3x3_s1(), "winograd f4 twin: a 3x3 stride-1 shape");
    assert_eq!(
        input.len(),
        shape.input_len(),
        "winograd f4 twin: input size"
    );
    assert_eq!(
        weight_oihw.len(),
        shape.weight_len(),
        "winograd f4 twin: weight size"
    );
    let ConvShape {
        cin,
        cout,
        in_h: h,
        in_w: w,
        ..
    } = *shape;
    let u: Vec<f32> = (0..cout * cin)
        .flat_map(|i| transform_kernel::<F4>(&weight_oihw[i * 9..i * 9 + 9])[..POSITIONS].to_vec())
        .map(|v| v as f32)
        .collect();
    let mut out = vec![0.0f32; cout * h * w];
    let mut v = vec![0.0f32; cin * POSITIONS];
    for ty in 0..h.div_ceil(OUT_TILE) {
        for tx in 0..w.div_ceil(OUT_TILE) {
            for ci in 0..cin {
                let tile = input_tile(&input[ci * h * w..][..h * w], h, w, ty, tx);
                v[ci * POSITIONS..][..POSITIONS].copy_from_slice(&tile);
            }
            for co in 0..cout {
                let mut m = [0.0f32; POSITIONS];
                for ci in 0..cin {
                    let uc = &u[(co * cin + ci) * POSITIONS..][..POSITIONS];
                    for xi in 0..POSITIONS {
                        m[xi] += v[ci * POSITIONS + xi] * uc[xi];
                    }
                }
                let y = output_tile(&m);
                let b = bias.map_or(0.0, |b| b[co]);
                for (a, row) in y.iter().enumerate() {
                    for (c, &val) in row.iter().enumerate() {
                        let (py, px) = (ty * OUT_TILE + a, tx * OUT_TILE + c);
                        if py < h && px < w {
                            out[(co * h + py) * w + px] = val + b;
                        }
                    }
                }
            }
        }
    }
    out
}
