//! Post-processing: from a label per pixel to a label per point (`docs/reference.md` §6), CPU reference.
//!
//! * [`PostProcess::None`] — each point takes its pixel's label (§6.0).
//! * [`PostProcess::Nla`] — nearest label assignment, the authors' default (§6.1): a point that lost its
//!   pixel to a closer one takes the label of the 5×5 candidate whose (×80 round-tripped) range is
//!   closest to its own.
//! * [`PostProcess::Knn`] — RangeNet++'s KNN vote (§6.2) over an S×S window with a Gaussian-weighted
//!   range distance and a cutoff.
//!
//! The GPU twin is `crate::gpu::frame::postprocess`; the tests require bit-identical labels. Where the reference
//! leaves a choice open (the order of `topk` ties) this module fixes one, documented on [`knn`].

use std::fmt;
use std::str::FromStr;

use crate::error::{Error, Result};
use crate::stages::projection::{Projection, NOT_PROJECTED};

/// Number of learning classes of SemanticKITTI (0 = unlabeled … 19); KNN's invalid class is this value.
pub const SEMANTIC_KITTI_CLASSES: usize = 20;

/// Side of NLA's candidate window (fixed by the reference: `NN_filter` unfolds 5×5).
pub const NLA_WINDOW: usize = 5;

/// Parameters of RangeNet++'s KNN (`postproc/KNN.py`; FIDNet hard-codes the defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KnnParams {
    /// Neighbours that vote (`knn`).
    pub k: usize,
    /// Side of the square search window (`search`), odd.
    pub search: usize,
    /// σ of the Gaussian that down-weights the range distance of nearby pixels.
    pub sigma: f32,
    /// Chosen neighbours farther than this (weighted range distance, metres) vote for the invalid class;
    /// `cutoff ≤ 0` disables the rule, as in the reference (`if self.cutoff > 0`).
    pub cutoff: f32,
}

impl Default for KnnParams {
    /// The reference's values: k = 5, search = 5, σ = 1, cutoff = 1.
    fn default() -> Self {
        KnnParams {
            k: 5,
            search: 5,
            sigma: 1.0,
            cutoff: 1.0,
        }
    }
}

impl KnnParams {
    /// Checks the parameters: `search` odd and ≥ 1, 1 ≤ `k` ≤ `search²`, `sigma` > 0 (and finite),
    /// `cutoff` finite.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidSetting(format!("KNN post-processing: {m}")));
        let max = crate::limits::MAX_KNN_SEARCH;
        if self.search == 0 || self.search.is_multiple_of(2) || self.search > max {
            return bad(format!(
                "search window must be odd and in 1..={max}, got {}",
                self.search
            ));
        }
        let cells = self.search.checked_mul(self.search);
        if self.k == 0 || cells.is_none_or(|c| self.k > c) {
            return bad(format!(
                "k must be in 1..={}·{}, got {}",
                self.search, self.search, self.k
            ));
        }
        if !(self.sigma > 0.0 && self.sigma.is_finite()) {
            return bad(format!("sigma must be > 0, got {}", self.sigma));
        }
        if !(self.cutoff.is_finite() && self.cutoff >= 0.0) {
            return bad(format!(
                "cutoff must be finite and ≥ 0 (0 disables it), got {}",
                self.cutoff
            ));
        }
        Ok(())
    }
}

/// How pixel labels become point labels (`--post nla|knn|none`; the authors' `--if_KNN` 2|1|0).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum PostProcess {
    /// Each point takes its pixel's label (`if_KNN=0`).
    None,
    /// Nearest label assignment (`if_KNN=2`, the default).
    #[default]
    Nla,
    /// RangeNet++ KNN vote (`if_KNN=1`).
    Knn(KnnParams),
}

impl PostProcess {
    /// The name used on the command line: `none`, `nla` or `knn`.
    pub fn name(&self) -> &'static str {
        match self {
            PostProcess::None => "none",
            PostProcess::Nla => "nla",
            PostProcess::Knn(_) => "knn",
        }
    }

    /// Checks the KNN parameters (the other methods have none).
    pub fn validate(&self) -> Result<()> {
        match self {
            PostProcess::Knn(p) => p.validate(),
            _ => Ok(()),
        }
    }
}

impl fmt::Display for PostProcess {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PostProcess {
    type Err = Error;

    /// Parses `none`, `nla` or `knn` (case-insensitive; KNN with [`KnnParams::default`]), or the
    /// reference's `--if_KNN` numbers `0`, `2`, `1`.
    fn from_str(s: &str) -> Result<PostProcess> {
        match s.trim().to_ascii_lowercase().as_str() {
            "none" | "0" => Ok(PostProcess::None),
            "nla" | "2" => Ok(PostProcess::Nla),
            "knn" | "1" => Ok(PostProcess::Knn(KnnParams::default())),
            other => Err(Error::InvalidSetting(format!(
                "unknown post-processing '{other}' (expected nla, knn or none)"
            ))),
        }
    }
}

/// The parts of a projection that post-processing reads, borrowed (from a [`Projection`] or from a GPU
/// read-back).
#[derive(Clone, Copy, Debug)]
pub struct PostInput<'a> {
    /// Image rows.
    pub height: usize,
    /// Image columns.
    pub width: usize,
    /// `proj_range`: depth of the winning point, −1 where empty (H×W, row-major).
    pub range: &'a [f32],
    /// Column of every point, [`NOT_PROJECTED`] if left out.
    pub px: &'a [u32],
    /// Row of every point, [`NOT_PROJECTED`] if left out.
    pub py: &'a [u32],
    /// Depth of every point.
    pub unproj_range: &'a [f32],
}

impl<'a> PostInput<'a> {
    /// Checks that the slices agree: `range` has H·W values, the per-point slices have one length, and
    /// every projected point lies inside the image.
    pub fn new(
        height: usize,
        width: usize,
        range: &'a [f32],
        px: &'a [u32],
        py: &'a [u32],
        unproj_range: &'a [f32],
    ) -> Result<PostInput<'a>> {
        let bad = |m: String| Err(Error::InvalidSetting(format!("post-processing input: {m}")));
        if range.len() != height * width {
            return bad(format!(
                "range image has {} values, expected {height}×{width}",
                range.len()
            ));
        }
        if px.len() != py.len() || px.len() != unproj_range.len() {
            return bad(format!(
                "px/py/unproj_range lengths differ ({}, {}, {})",
                px.len(),
                py.len(),
                unproj_range.len()
            ));
        }
        for (i, (&x, &y)) in px.iter().zip(py).enumerate() {
            let off = x == NOT_PROJECTED || y == NOT_PROJECTED;
            if !off && (x as usize >= width || y as usize >= height) {
                return bad(format!("point {i} at ({y}, {x}) is outside the image"));
            }
        }
        Ok(PostInput {
            height,
            width,
            range,
            px,
            py,
            unproj_range,
        })
    }

    /// Number of points.
    pub fn points(&self) -> usize {
        self.px.len()
    }

    /// Row-major pixel of point `i`, `None` when it was not projected.
    #[inline]
    pub fn pixel(&self, i: usize) -> Option<usize> {
        let (x, y) = (self.px[i], self.py[i]);
        (x != NOT_PROJECTED && y != NOT_PROJECTED).then(|| y as usize * self.width + x as usize)
    }

    fn check_pred(&self, pred: &[u32]) {
        assert_eq!(
            pred.len(),
            self.height * self.width,
            "prediction must have one label per pixel ({}×{})",
            self.height,
            self.width
        );
    }
}

impl<'a> From<&'a Projection> for PostInput<'a> {
    fn from(p: &'a Projection) -> PostInput<'a> {
        PostInput {
            height: p.height,
            width: p.width,
            range: &p.range,
            px: &p.px,
            py: &p.py,
            unproj_range: &p.unproj_range,
        }
    }
}

/// The range the network saw, multiplied back: `f32(f32(r / 80) · 80)` (the input tensor's channel 4 is
/// `range / 80`), which may differ from `r` by one ulp. NLA compares against this.
#[inline]
pub fn range_x80(r: f32) -> f32 {
    (r / crate::stages::projection::INPUT_SCALES[4]) * crate::stages::projection::INPUT_SCALES[4]
}

/// No post-processing (§6.0): each point takes its pixel's label; points left out get 0.
///
/// # Panics
/// If `pred` does not have H·W labels.
pub fn none(input: &PostInput<'_>, pred: &[u32]) -> Vec<u32> {
    input.check_pred(pred);
    (0..input.points())
        .map(|i| input.pixel(i).map_or(0, |p| pred[p]))
        .collect()
}

/// Nearest label assignment (§6.1), exactly as `NN_filter` and its loop in `semantic_inference.py`.
///
/// For a point whose depth equals `proj_range` at its pixel (exact f32 equality on the original image:
/// the winner and exact-depth duplicates) the label is the pixel's. Otherwise the 25 candidates
/// k = 5·a + b at (y + a − 2, x + b − 2) are compared by `|range_x80(cand) − unproj_range|` (f32), where
/// out-of-image candidates have range 0 and label 0 (zero padding, no wrap); the first minimum in k order
/// wins. Points left out get 0.
///
/// # Panics
/// If `pred` does not have H·W labels.
pub fn nla(input: &PostInput<'_>, pred: &[u32]) -> Vec<u32> {
    input.check_pred(pred);
    let (h, w) = (input.height as isize, input.width as isize);
    let half = (NLA_WINDOW / 2) as isize;
    (0..input.points())
        .map(|i| {
            let Some(p) = input.pixel(i) else { return 0 };
            let u = input.unproj_range[i];
            if u == input.range[p] {
                return pred[p];
            }
            let (y, x) = ((p / input.width) as isize, (p % input.width) as isize);
            let mut best = 0.0f32;
            let mut label = 0u32;
            for a in 0..NLA_WINDOW as isize {
                for b in 0..NLA_WINDOW as isize {
                    let (yy, xx) = (y + a - half, x + b - half);
                    let (cand, lab) = if yy >= 0 && yy < h && xx >= 0 && xx < w {
                        let q = (yy * w + xx) as usize;
                        (range_x80(input.range[q]), pred[q])
                    } else {
                        (0.0, 0)
                    };
                    let d = (cand - u).abs();
                    // Strictly smaller: the first minimum in k order wins (NumPy argmin).
                    if (a == 0 && b == 0) || d < best {
                        best = d;
                        label = lab;
                    }
                }
            }
            label
        })
        .collect()
}

/// `1 − G` over the S×S window in row-major window order: G is RangeNet++'s `get_gaussian_kernel(S, σ)`
/// (`exp(−((x − c)² + (y − c)²) / 2σ²)` with c = (S − 1)/2, normalised to sum 1), evaluated in f64,
/// rounded to f32, then subtracted from 1 in f32. The GPU uploads this very table.
pub fn inv_gaussian(search: usize, sigma: f32) -> Vec<f32> {
    let c = (search as f64 - 1.0) / 2.0;
    let var = sigma as f64 * sigma as f64;
    let mut g: Vec<f64> = (0..search * search)
        .map(|k| {
            let (y, x) = ((k / search) as f64, (k % search) as f64);
            (1.0 / (2.0 * std::f64::consts::PI * var))
                * (-((x - c).powi(2) + (y - c).powi(2)) / (2.0 * var)).exp()
        })
        .collect();
    let sum: f64 = g.iter().sum();
    for v in &mut g {
        *v /= sum;
    }
    g.iter().map(|&v| 1.0f32 - v as f32).collect()
}

/// RangeNet++ KNN (§6.2) with `classes` learning classes (20 for SemanticKITTI; the invalid class is
/// `classes`).
///
/// Per projected point: the S×S window of `proj_range` around its pixel (zero padding), empty pixels
/// (< 0) at +∞, the centre replaced by the point's own depth; distance `|cand − u| · (1 − G)`
/// ([`inv_gaussian`], one f32 multiply). The `k` nearest candidates vote with their pixel's label (zero
/// padding gives label 0); one with distance > `cutoff` (when `cutoff > 0`) votes for the invalid class.
/// The result is the most voted class among 1..classes−1, the lowest class on ties, class 1 if none of
/// them got a vote (never 0). Labels ≥ `classes` in `pred` vote for nothing. Points left out get 0.
///
/// **Tie rule** (the reference's `topk(sorted=False)` leaves it to the implementation): candidates are
/// ordered by distance, then by window index (row-major, 0 = top-left), and the first `k` are chosen —
/// so among equally distant candidates (e.g. several empty pixels at +∞) the upper-left ones win.
///
/// # Panics
/// If `params` is invalid ([`KnnParams::validate`]), `classes` is 0 or `pred` does not have H·W labels.
pub fn knn(input: &PostInput<'_>, pred: &[u32], params: &KnnParams, classes: usize) -> Vec<u32> {
    input.check_pred(pred);
    if let Err(e) = params.validate() {
        panic!("{e}");
    }
    assert!(classes > 0, "KNN needs at least one class");
    let s = params.search;
    let half = (s / 2) as isize;
    let centre = s * s / 2;
    let inv_g = inv_gaussian(s, params.sigma);
    let (h, w) = (input.height as isize, input.width as isize);
    let mut cands: Vec<(f32, usize, u32)> = Vec::with_capacity(s * s);
    let mut votes = vec![0u32; classes + 1];
    (0..input.points())
        .map(|i| {
            let Some(p) = input.pixel(i) else { return 0 };
            let u = input.unproj_range[i];
            let (y, x) = ((p / input.width) as isize, (p % input.width) as isize);
            cands.clear();
            for (k, &g) in inv_g.iter().enumerate() {
                let (yy, xx) = (y + (k / s) as isize - half, x + (k % s) as isize - half);
                let (mut r, lab) = if yy >= 0 && yy < h && xx >= 0 && xx < w {
                    let q = (yy * w + xx) as usize;
                    (input.range[q], pred[q])
                } else {
                    (0.0, 0)
                };
                if r < 0.0 {
                    r = f32::INFINITY;
                }
                if k == centre {
                    r = u;
                }
                cands.push(((r - u).abs() * g, k, lab));
            }
            // Distance, then window index (distances are ≥ 0 or +∞, never NaN).
            cands.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            votes.iter_mut().for_each(|v| *v = 0);
            for &(d, _, lab) in &cands[..params.k] {
                let vote = if params.cutoff > 0.0 && d > params.cutoff {
                    classes
                } else {
                    lab as usize
                };
                if vote <= classes {
                    votes[vote] += 1;
                }
            }
            // argmax(votes[1..classes]) + 1, first maximum wins.
            let mut best = 1usize;
            for c in 2..classes {
                if votes[c] > votes[best] {
                    best = c;
                }
            }
            best as u32
        })
        .collect()
}

/// Labels every point with `post` (`classes`: learning classes, used by KNN).
///
/// # Panics
/// As [`knn`] / [`nla`]: invalid KNN parameters or a prediction that is not H·W.
pub fn assign(post: &PostProcess, input: &PostInput<'_>, pred: &[u32], classes: usize) -> Vec<u32> {
    match post {
        PostProcess::None => none(input, pred),
        PostProcess::Nla => nla(input, pred),
        PostProcess::Knn(p) => knn(input, pred, p, classes),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inv_gaussian_matches_spec_table() {
        let t = inv_gaussian(5, 1.0);
        let want = [
            0.997031, 0.986694, 0.978062, 0.986694, 0.997031, //
            0.986694, 0.940366, 0.901680, 0.940366, 0.986694, //
            0.978062, 0.901680, 0.837897, 0.901680, 0.978062,
        ];
        for (k, &v) in want.iter().enumerate() {
            assert!((t[k] - v).abs() < 1e-6, "{k}: {} vs {v}", t[k]);
            assert_eq!(t[k], t[24 - k], "symmetric");
        }
    }
}
