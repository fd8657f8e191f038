//! Pictures: PNG images of range images and labelled scans (range-image labels, bird's-eye view,
//! prediction / ground truth comparison) and coloured PLY point clouds. Colours are the SemanticKITTI
//! colour map (`crate::classes`, stored BGR, converted to RGB here). Every file is written atomically.

use std::path::Path;

use crate::classes::color_rgb;
use crate::error::{Error, Result};
use crate::io::fsutil::write_atomic;

/// Encodes an RGB8 image as PNG bytes.
pub fn encode_png_rgb(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width as u32, height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| Error::InvalidSetting(format!("PNG encoding: {e}")))?;
        w.write_image_data(rgb)
            .map_err(|e| Error::InvalidSetting(format!("PNG encoding: {e}")))?;
    }
    Ok(out)
}

/// Writes an RGB8 PNG atomically.
pub fn write_png_rgb(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    let bytes = encode_png_rgb(width, height, rgb)?;
    write_atomic(path, &bytes)
}

/// A perceptual colour ramp (approximates matplotlib's `turbo`), t in [0, 1].
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) as f64;
    let r = 34.61 + t * (1172.33 - t * (10793.56 - t * (33300.12 - t * (38394.49 - t * 14825.05))));
    let g = 23.31 + t * (557.33 + t * (1225.33 - t * (3574.96 - t * (1073.77 + t * 707.56))));
    let b = 27.2 + t * (3211.1 - t * (15327.97 - t * (27814.0 - t * (22569.18 - t * 6838.66))));
    [
        r.clamp(0.0, 255.0) as u8,
        g.clamp(0.0, 255.0) as u8,
        b.clamp(0.0, 255.0) as u8,
    ]
}

/// The range image (H×W, −1 = empty) as RGB: near is warm, far is cool (log scale), empty is black.
/// `row_scale` repeats each row so that a 64-row image is not a thin strip.
pub fn range_image_rgb(range: &[f32], height: usize, width: usize, row_scale: usize) -> Vec<u8> {
    let valid = range.iter().copied().filter(|r| *r > 0.0);
    let max = valid.fold(1.0f32, f32::max).ln_1p();
    let mut rgb = Vec::with_capacity(height * row_scale * width * 3);
    for y in 0..height {
        let row: Vec<u8> = (0..width)
            .flat_map(|x| {
                let r = range[y * width + x];
                if r > 0.0 {
                    turbo(1.0 - r.ln_1p() / max)
                } else {
                    [0, 0, 0]
                }
            })
            .collect();
        for _ in 0..row_scale {
            rgb.extend_from_slice(&row);
        }
    }
    rgb
}

/// Rows to repeat so an image of `height` rows is at least ~256 pixels tall.
pub fn row_scale_for(height: usize) -> usize {
    (256 / height.max(1)).clamp(1, 8)
}

/// Colour of pixels without a point, and of ground truth 0 in the disagreement panel.
pub const EMPTY_RGB: [u8; 3] = [0, 0, 0];
/// Disagreement panel: prediction equals ground truth.
pub const AGREE_RGB: [u8; 3] = [128, 128, 128];
/// Disagreement panel: prediction differs from ground truth.
pub const DISAGREE_RGB: [u8; 3] = [255, 0, 0];

/// Per-pixel labels from per-point labels: pixel p gets `point_labels[idx[p]]`, or 0 where `idx[p]` is
/// negative (empty) or out of range. `idx` is the projection's winning point per pixel
/// (`crate::stages::projection::Projection::idx`).
pub fn labels_to_image(point_labels: &[u32], idx: &[i32]) -> Vec<u32> {
    idx.iter()
        .map(|&i| {
            usize::try_from(i)
                .ok()
                .and_then(|i| point_labels.get(i).copied())
                .unwrap_or(0)
        })
        .collect()
}

/// Repeats each row of an H×W RGB image `row_scale` times, colouring pixel (y, x) with `color(y·W+x)`.
fn scaled_image(
    height: usize,
    width: usize,
    row_scale: usize,
    color: impl Fn(usize) -> [u8; 3],
) -> Vec<u8> {
    let mut rgb = Vec::with_capacity(height * row_scale * width * 3);
    for y in 0..height {
        let row: Vec<u8> = (0..width).flat_map(|x| color(y * width + x)).collect();
        for _ in 0..row_scale {
            rgb.extend_from_slice(&row);
        }
    }
    rgb
}

/// A range image of learning classes (H×W, row-major) as RGB, H·`row_scale` rows × W columns: each
/// filled pixel (`mask` true) in its class colour, empty pixels black.
///
/// The network predicts a class for empty pixels too, hence the mask. A picture normally wants
/// `range > 0` as the mask; `Projection::mask()` (`idx > 0`) also blanks the pixel of point #0, as the
/// reference does. Missing mask or label entries count as empty.
pub fn label_image_rgb(
    labels: &[u32],
    mask: &[bool],
    height: usize,
    width: usize,
    row_scale: usize,
) -> Vec<u8> {
    scaled_image(height, width, row_scale, |i| {
        match (labels.get(i), mask.get(i)) {
            (Some(&c), Some(true)) => color_rgb(c),
            _ => EMPTY_RGB,
        }
    })
}

/// Prediction, ground truth and their disagreement stacked vertically, as `(rgb, width, height)` with
/// width = W and height = 3·H·`row_scale`. Top: prediction, middle: ground truth (both as in
/// [`label_image_rgb`]); bottom: grey where they agree, red where they differ, black where the pixel
/// is empty or its ground truth is 0 (ignored by the evaluation).
pub fn comparison_rgb(
    pred: &[u32],
    gt: &[u32],
    mask: &[bool],
    height: usize,
    width: usize,
    row_scale: usize,
) -> (Vec<u8>, usize, usize) {
    let mut rgb = label_image_rgb(pred, mask, height, width, row_scale);
    rgb.extend(label_image_rgb(gt, mask, height, width, row_scale));
    rgb.extend(scaled_image(height, width, row_scale, |i| {
        match (pred.get(i), gt.get(i), mask.get(i)) {
            (Some(_), Some(0), _) | (_, _, Some(false)) => EMPTY_RGB,
            (Some(p), Some(g), Some(true)) if p == g => AGREE_RGB,
            (Some(_), Some(_), Some(true)) => DISAGREE_RGB,
            _ => EMPTY_RGB,
        }
    }));
    (rgb, width, 3 * height * row_scale)
}

/// A bird's-eye view of labelled points as a `size_px`×`size_px` RGB image covering a square of
/// `metres` side centred on the sensor: x (forward) points up, y (left) points left, one pixel per
/// point in its class colour on black. Points are drawn lowest first so that the highest point of a
/// pixel shows (a car roof over the road beneath it). Points with non-finite coordinates or outside
/// the square, and points beyond the shorter of `points`/`labels`, are skipped.
pub fn bev_rgb(points: &[[f32; 4]], labels: &[u32], size_px: usize, metres: f32) -> Vec<u8> {
    let mut rgb = vec![0u8; size_px * size_px * 3];
    // Written so that a NaN size also draws nothing.
    if size_px == 0 || metres.is_nan() || metres <= 0.0 {
        return rgb;
    }
    let px_per_m = size_px as f32 / metres;
    let centre = size_px as f32 / 2.0;
    let mut order: Vec<usize> = (0..points.len().min(labels.len()))
        .filter(|&i| points[i][..3].iter().all(|v| v.is_finite()))
        .collect();
    order.sort_by(|&a, &b| points[a][2].total_cmp(&points[b][2]));
    for i in order {
        let [x, y, _, _] = points[i];
        let row = (centre - x * px_per_m).floor();
        let col = (centre - y * px_per_m).floor();
        if row < 0.0 || col < 0.0 || row >= size_px as f32 || col >= size_px as f32 {
            continue;
        }
        let o = (row as usize * size_px + col as usize) * 3;
        rgb[o..o + 3].copy_from_slice(&color_rgb(labels[i]));
    }
    rgb
}

/// The PLY header [`write_ply`] writes for `n` points.
pub fn ply_header(n: usize) -> String {
    format!(
        "ply\nformat binary_little_endian 1.0\ncomment fidnet semantic segmentation; label = \
         SemanticKITTI learning class 0-19\nelement vertex {n}\nproperty float x\nproperty float y\n\
         property float z\nproperty float intensity\nproperty uchar red\nproperty uchar green\n\
         property uchar blue\nproperty uint label\nend_header\n"
    )
}

/// Bytes per vertex in [`write_ply`]'s body: 4 f32, 3 u8, 1 u32.
pub const PLY_VERTEX_BYTES: usize = 4 * 4 + 3 + 4;

/// Writes a coloured point cloud (opens in CloudCompare and MeshLab) atomically: binary_little_endian
/// PLY with float x, y, z, intensity, uchar red, green, blue (the class colour) and uint label (the
/// learning class 0–19). `labels` must have one entry per point.
pub fn write_ply(path: &Path, points: &[[f32; 4]], labels: &[u32]) -> Result<()> {
    if points.len() != labels.len() {
        return Err(Error::InvalidSetting(format!(
            "PLY {}: {} points but {} labels",
            path.display(),
            points.len(),
            labels.len()
        )));
    }
    let header = ply_header(points.len());
    let mut bytes = Vec::with_capacity(header.len() + points.len() * PLY_VERTEX_BYTES);
    bytes.extend_from_slice(header.as_bytes());
    for (p, &l) in points.iter().zip(labels) {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&color_rgb(l));
        bytes.extend_from_slice(&l.to_le_bytes());
    }
    write_atomic(path, &bytes)
}
