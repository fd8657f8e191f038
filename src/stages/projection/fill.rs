//! Range-image hole filling before the normals (`Dataset_semanticKITTI.fill_spherical`, reference §2.2):
//! OpenCV's labelled L1 distance transform (5×5 chamfer, two sequential passes, scan-order ties), depth
//! lookup through the row-major list of valid ranges, a 7-tap table Gaussian, then the merge.

/// Distance used for "no seed reached yet" (OpenCV's `INIT_DIST0` in units of one step).
const FAR: u32 = i32::MAX as u32;

/// The result of [`fill_nearest`].
#[derive(Clone, Debug, PartialEq)]
pub struct FillResult {
    /// Seed label (1-based, row-major among seeds) of the Manhattan-nearest seed; 0 if none.
    pub labels: Vec<u32>,
    /// The L1 distance to that seed.
    pub dist: Vec<u32>,
    /// `D[label − 1]`: the nearest-filled range map (f32), before blurring.
    pub nearest: Vec<f32>,
}

/// A pixel is a seed of the distance transform when `(1 − r) > 0.1` is false (r ≳ 0.9 m).
#[inline]
pub fn is_seed(r: f32) -> bool {
    (1.0f32 - r).partial_cmp(&0.1f32) != Some(std::cmp::Ordering::Greater)
}

/// OpenCV `distanceTransformWithLabels(mask, DIST_L1, 5, DIST_LABEL_PIXEL)` followed by the depth lookup.
///
/// Forward pass top→bottom, left→right over the neighbours (−2,−1) (−2,+1) (−1,−2) (−1,−1) (−1,0)
/// (−1,+1) (−1,+2) (0,−1); backward pass bottom→top, right→left for pixels farther than 1 over
/// (+2,+1) (+2,−1) (+1,+2) (+1,+1) (+1,0) (+1,−1) (+1,−2) (0,+1). Costs 1/2/3, strictly smaller wins,
/// borders are infinitely far.
pub fn fill_nearest(range: &[f32], height: usize, width: usize) -> FillResult {
    let (h, w) = (height, width);
    let n = h * w;
    let mut labels = vec![0u32; n];
    let mut dist = vec![FAR; n];
    let mut next_label = 1u32;
    for p in 0..n {
        if is_seed(range[p]) {
            labels[p] = next_label;
            dist[p] = 0;
            next_label += 1;
        }
    }
    // Ranges of pixels with r > 0.1, row-major: the table the labels index (misaligned on purpose when a
    // pixel has 0.1 < r < 0.9, as in the reference).
    let depths: Vec<f32> = range.iter().copied().filter(|&r| r > 0.1f32).collect();

    const FWD: [(isize, isize, u32); 8] = [
        (-2, -1, 3),
        (-2, 1, 3),
        (-1, -2, 3),
        (-1, -1, 2),
        (-1, 0, 1),
        (-1, 1, 2),
        (-1, 2, 3),
        (0, -1, 1),
    ];
    const BWD: [(isize, isize, u32); 8] = [
        (2, 1, 3),
        (2, -1, 3),
        (1, 2, 3),
        (1, 1, 2),
        (1, 0, 1),
        (1, -1, 2),
        (1, -2, 3),
        (0, 1, 1),
    ];
    let relax =
        |dist: &mut [u32], labels: &mut [u32], y: usize, x: usize, taps: &[(isize, isize, u32)]| {
            let p = y * w + x;
            let (mut t0, mut l0) = (dist[p], labels[p]);
            for &(dy, dx, cost) in taps {
                let (ny, nx) = (y as isize + dy, x as isize + dx);
                if ny < 0 || nx < 0 || ny >= h as isize || nx >= w as isize {
                    continue;
                }
                let q = ny as usize * w + nx as usize;
                if dist[q] == FAR {
                    continue;
                }
                let t = dist[q] + cost;
                if t < t0 {
                    t0 = t;
                    l0 = labels[q];
                }
            }
            dist[p] = t0;
            labels[p] = l0;
        };
    for y in 0..h {
        for x in 0..w {
            if dist[y * w + x] != 0 {
                relax(&mut dist, &mut labels, y, x, &FWD);
            }
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            if dist[y * w + x] > 1 {
                relax(&mut dist, &mut labels, y, x, &BWD);
            }
        }
    }
    let nearest = labels
        .iter()
        .map(|&l| lookup_depth(&depths, l))
        .collect::<Vec<f32>>();
    FillResult {
        labels,
        dist,
        nearest,
    }
}

/// `D[label − 1]` with NumPy's negative indexing (label 0 → last element); 0 when `D` is empty or the
/// label is past its end (the reference would raise there).
#[inline]
pub fn lookup_depth(depths: &[f32], label: u32) -> f32 {
    if depths.is_empty() {
        return 0.0;
    }
    let i = if label == 0 {
        depths.len() - 1
    } else {
        label as usize - 1
    };
    depths.get(i).copied().unwrap_or(0.0)
}

/// OpenCV's fixed 7-tap Gaussian (`GaussianBlur(…, (7,7), 0)`), `[1, 3.5, 7, 9, 7, 3.5, 1] / 32`.
pub const GAUSS7: [f32; 7] = [
    0.03125, 0.109375, 0.21875, 0.28125, 0.21875, 0.109375, 0.03125,
];

/// Separable 7×7 blur with `BORDER_REFLECT_101`, bit-identical to OpenCV's x86-64 (AVX2) float path:
/// the row pass sums the taps left to right with fused multiply-adds; the column pass exploits the
/// kernel's symmetry, `k₃·c` first, then `fma(k₃₊ₜ, up_t + down_t, s)` for t = 1, 2, 3.
pub fn gaussian_blur_7(img: &[f32], height: usize, width: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let (h, w) = (height, width);
    // Rows in parallel; every pixel's sum is formed in the same order as a serial pass.
    let mut tmp = vec![0.0f32; h * w];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        let row = &img[y * w..(y + 1) * w];
        for (x, o) in out.iter_mut().enumerate() {
            let mut s = 0.0f32;
            for (k, &g) in GAUSS7.iter().enumerate() {
                let xx = super::reflect101(x as isize + k as isize - 3, w);
                s = g.mul_add(row[xx], s);
            }
            *o = s;
        }
    });
    let mut out = vec![0.0f32; h * w];
    out.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        for (x, o) in out.iter_mut().enumerate() {
            let at = |dy: isize| tmp[super::reflect101(y as isize + dy, h) * w + x];
            let mut s = GAUSS7[3] * at(0);
            for t in 1..=3isize {
                let pair = at(t) + at(-t);
                s = GAUSS7[(3 + t) as usize].mul_add(pair, s);
            }
            *o = s;
        }
    });
    out
}

/// `R = r where r > 0.1 else blurred` (f64, as NumPy promotes it).
pub fn merge_filled(range: &[f32], blurred: &[f32]) -> Vec<f64> {
    range
        .iter()
        .zip(blurred)
        .map(|(&r, &b)| if r > 0.1f32 { r as f64 } else { b as f64 })
        .collect()
}
