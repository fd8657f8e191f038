//! The 3×3 stride-1 convolution (padding 1) as Winograd F(2×2, 3×3) on the training's planar
//! tensors: the forward, and the data gradient, which at stride 1 is the same convolution over
//! the output gradient with the transposed, flipped weights. (The weight gradient as the same
//! products summed over tiles was tried and measured slower here than the tap convolution's GEMM:
//! its output-gradient transform is a transpose per tile.)
//!
//! Each 2×2 block of outputs comes from the 4×4 input patch around it: `Y = Aᵀ[(G g Gᵀ) ⊙ (Bᵀ d
//! B)]A`, so the 9·cin multiply-adds per output of the direct sum become 16 GEMMs of cin each per
//! four outputs (2.25× fewer), on the same microkernel and reduction chunks as the tap
//! convolution. F(2×2, 3×3)'s transforms have coefficients 0, ±1 and ±½ only, so its f32 results
//! stay as close to the exact sum as the direct one's (`tests/train_fast.rs`); the larger F(4×4)
//! of the inference executor would not, and the train-mode BatchNorms amplify forward rounding.

use rayon::prelude::*;

use crate::cpu::fast::gemm::NR;
use crate::cpu::fast::simd::{multiversion, with_scratch, SendPtr};
use crate::train::fast::gemm::{gemm_chunked, REDUCTION_CHUNK};
use crate::train::fast::planes::Planes;

/// Entries of a transformed 4×4 tile.
const XI: usize = 16;
/// Panels of [`NR`] tiles per task.
const PANELS_PER_TASK: usize = 2;
/// Input channels transformed and multiplied at a time: the 16 panels of 128 channels (256 KiB)
/// stay in L2 while their products run, where 512 channels' (1 MiB) did not (the head's 512 → 128
/// forward ran at half the speed of its data gradient). Whole reduction chunks, so a split
/// reduction sums as an unsplit one.
const CHANNEL_GROUP: usize = 2 * REDUCTION_CHUNK;

/// `[16][rows][cin]`: `G g Gᵀ` of every 3×3 kernel of an OIHW `[rows][cin][3][3]` weight.
fn transform_weights(weight: &[f32], rows: usize, cin: usize) -> Vec<f32> {
    let mut v = vec![0.0f32; XI * rows * cin];
    for r in 0..rows {
        for i in 0..cin {
            let g = &weight[(r * cin + i) * 9..][..9];
            // G g: four rows of three.
            let mut t = [[0.0f32; 3]; 4];
            for c in 0..3 {
                let (g0, g1, g2) = (g[c], g[3 + c], g[6 + c]);
                t[0][c] = g0;
                t[1][c] = 0.5 * (g0 + g1 + g2);
                t[2][c] = 0.5 * (g0 - g1 + g2);
                t[3][c] = g2;
            }
            for (y, row) in t.iter().enumerate() {
                let u = [
                    row[0],
                    0.5 * (row[0] + row[1] + row[2]),
                    0.5 * (row[0] - row[1] + row[2]),
                    row[2],
                ];
                for (x, &val) in u.iter().enumerate() {
                    v[((4 * y + x) * rows + r) * cin + i] = val;
                }
            }
        }
    }
    v
}

/// The tile-ready copy of a convolution's input: each plane zero-padded by one row and column
/// before and enough after for whole 2×2 tiles and whole panels of them, and each row split into
/// its even columns, then its odd ones, so that column `2j + c` of tiles `j..j + NR` is one
/// contiguous run (`even[j + c/2 ..]` or `odd[j + c/2 ..]`).
struct TileSource {
    data: Vec<f32>,
    /// Padded rows per plane.
    rows: usize,
    /// Columns in each half of a row.
    half: usize,
}

impl TileSource {
    fn new(x: Planes) -> TileSource {
        let rows = 2 * x.h.div_ceil(2) + 2;
        // Tiles per row rounded up to whole panels, plus the one column pair the last reads.
        let half = x.w.div_ceil(2).div_ceil(NR) * NR + 1;
        let mut data = vec![0.0f32; x.batch * x.channels * rows * 2 * half];
        data.par_chunks_mut(rows * 2 * half)
            .enumerate()
            .for_each(|(p, dst)| {
                let src = &x.data[p * x.h * x.w..][..x.h * x.w];
                for (y, row) in src.chunks_exact(x.w).enumerate() {
                    let (even, odd) = dst[(y + 1) * 2 * half..][..2 * half].split_at_mut(half);
                    // Padded column q = source column q − 1: even q are odd source columns.
                    for (c, &v) in row.iter().enumerate() {
                        let q = c + 1;
                        match q % 2 {
                            0 => even[q / 2] = v,
                            _ => odd[q / 2] = v,
                        }
                    }
                }
            });
        TileSource { data, rows, half }
    }

    /// Column `2j + c` (c in 0..4) of padded row `y` of plane `p`, for `NR` tiles from `j`.
    fn run(&self, p: usize, y: usize, j: usize, c: usize) -> &[f32] {
        let row = (p * self.rows + y) * 2 * self.half;
        let start = row + (c % 2) * self.half + j + c / 2;
        &self.data[start..start + NR]
    }
}

multiversion! {
    /// Packs `Bᵀ d B` of input channels `group.0..group.0 + group.1` (of `cin`) of the `NR`
    /// tiles from `tb0` of tile row `ta` of image `n` into `[16][group.1][NR]` panels (tiles past
    /// the image read zeros, so transform to zeros).
    ///
    /// # Safety
    /// `panels` holds 16·group.1·NR floats.
    // The transforms index several arrays by the same tile column.
    #[allow(clippy::needless_range_loop)]
    unsafe fn pack_tiles(src: &TileSource, cin: usize, group: (usize, usize), n: usize, ta: usize, tb0: usize, panels: &mut [f32]) {
        let (first, channels) = group;
        for i in 0..channels {
            let p = n * cin + first + i;
            // Bᵀ d along rows, for each of the tile's four columns c: q[k][c][j].
            let mut q = [[[0.0f32; NR]; 4]; 4];
            for c in 0..4 {
                let d: [&[f32]; 4] = std::array::from_fn(|k| src.run(p, 2 * ta + k, tb0, c));
                for j in 0..NR {
                    q[0][c][j] = d[0][j] - d[2][j];
                    q[1][c][j] = d[1][j] + d[2][j];
                    q[2][c][j] = d[2][j] - d[1][j];
                    q[3][c][j] = d[1][j] - d[3][j];
                }
            }
            // Then along columns: entry 4k + x of each tile.
            for (k, qk) in q.iter().enumerate() {
                let at = |x: usize| ((4 * k + x) * channels + i) * NR;
                for j in 0..NR {
                    let (a, b, c, d) = (qk[0][j], qk[1][j], qk[2][j], qk[3][j]);
                    panels[at(0) + j] = a - c;
                    panels[at(1) + j] = b + c;
                    panels[at(2) + j] = c - b;
                    panels[at(3) + j] = b - d;
                }
            }
        }
    }
}

multiversion! {
    /// Writes `Aᵀ m A` of the tiles' 16 products (`m`: `[16][rows][NR]`) plus the bias as their
    /// 2×2 outputs, for the `valid` tiles from `tb0` of tile row `ta` of image `n`.
    ///
    /// # Safety
    /// `out` is the `[batch][rows][oh][ow]` output; only this task writes these tiles' outputs.
    #[allow(clippy::needless_range_loop)]
    unsafe fn store_tiles(m: &[f32], geometry: (usize, usize, usize), bias: Option<&[f32]>, tile: (usize, usize, usize, usize), out: SendPtr) {
        let (rows, oh, ow) = geometry;
        let (n, ta, tb0, valid) = tile;
        for r in 0..rows {
            let add = bias.map_or(0.0, |b| b[r]);
            let v = |xi: usize| &m[(xi * rows + r) * NR..][..NR];
            // Aᵀ m: rows m0 + m1 + m2 and m1 − m2 − m3 of the 4×4; then the same along columns.
            let mut t = [[[0.0f32; NR]; 4]; 2];
            for c in 0..4 {
                let (m0, m1, m2, m3) = (v(c), v(4 + c), v(8 + c), v(12 + c));
                for j in 0..NR {
                    t[0][c][j] = m0[j] + m1[j] + m2[j];
                    t[1][c][j] = m1[j] - m2[j] - m3[j];
                }
            }
            for (dy, ty) in t.iter().enumerate() {
                let y = 2 * ta + dy;
                if y >= oh {
                    break;
                }
                let mut pair = [[0.0f32; NR]; 2];
                for j in 0..NR {
                    pair[0][j] = ty[0][j] + ty[1][j] + ty[2][j] + add;
                    pair[1][j] = ty[1][j] - ty[2][j] - ty[3][j] + add;
                }
                let row = out.get().add(((n * rows + r) * oh + y) * ow);
                for j in 0..valid {
                    let x = 2 * (tb0 + j);
                    *row.add(x) = pair[0][j];
                    if x + 1 < ow {
                        *row.add(x + 1) = pair[1][j];
                    }
                }
            }
        }
    }
}

/// `y = conv3×3(x, weight) + bias` at stride 1, padding 1 (OIHW `[rows][cin][3][3]` weight,
/// `[batch][cin][h][w]` in, `[batch][rows][h][w]` out).
pub fn conv3x3(x: Planes, weight: &[f32], rows: usize, bias: Option<&[f32]>) -> Vec<f32> {
    let (cin, oh, ow) = (x.channels, x.h, x.w);
    let mut y = vec![0.0f32; x.batch * rows * oh * ow];
    if y.is_empty() {
        return y;
    }
    let v = transform_weights(weight, rows, cin);
    let src = TileSource::new(x);
    let (th, tw) = (oh.div_ceil(2), ow.div_ceil(2));
    let per_task = PANELS_PER_TASK * NR;
    let runs = tw.div_ceil(per_task);
    let out = SendPtr(y.as_mut_ptr());
    (0..x.batch * th * runs).into_par_iter().for_each(|task| {
        let (n, rest) = (task / (th * runs), task % (th * runs));
        let (ta, run) = (rest / runs, rest % runs);
        let group = CHANNEL_GROUP.min(cin);
        let (panel_len, tile_len) = (XI * group * NR, rows * NR);
        with_scratch(panel_len + (XI + 1) * tile_len, |scratch| {
            let (panels, rest) = scratch.split_at_mut(panel_len);
            let (m, part) = rest.split_at_mut(XI * tile_len);
            let end = ((run + 1) * per_task).min(tw);
            let mut tb0 = run * per_task;
            while tb0 < end {
                let valid = NR.min(end - tb0);
                for first in (0..cin).step_by(group) {
                    let channels = group.min(cin - first);
                    // SAFETY: the panels hold 16·group·NR floats.
                    unsafe { pack_tiles(&src, cin, (first, channels), n, ta, tb0, panels) };
                    for xi in 0..XI {
                        let a = &v[xi * rows * cin + first..];
                        let b = &panels[xi * channels * NR..][..channels * NR];
                        let tile = &mut m[xi * tile_len..][..tile_len];
                        let part = &mut part[..tile_len];
                        gemm_chunked(rows, (a, cin), b, channels, tile, part, first > 0);
                    }
                }
                // SAFETY: the tiles' outputs are this task's.
                unsafe { store_tiles(m, (rows, oh, ow), bias, (n, ta, tb0, valid), out) };
                tb0 += valid;
            }
        })
    });
    y
}
