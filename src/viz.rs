//! Pictures: PNG images of range images and (later) labelled scans.

use std::path::Path;

use crate::error::{Error, Result};
use crate::fsutil::write_atomic;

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
