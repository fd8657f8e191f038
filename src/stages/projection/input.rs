//! The network's input tensor (`prepare_input_label_semantic`, reference §2.1): x/50, y/50, z/3, remission,
//! range/80, then the three normals. Empty pixels keep the −1-derived values; only normals are masked.

use super::{fill_nearest, gaussian_blur_7, merge_filled, normals, Projection};
use crate::sensor::Sensor;

/// Divisors of channels 0–4 (x, y, z, remission, range).
pub const INPUT_SCALES: [f32; 5] = [50.0, 50.0, 3.0, 1.0, 80.0];

/// Channels of the input with normals: x, y, z, remission, range, then the three normal components.
pub const CHANNELS_WITH_NORMALS: usize = 8;
/// Channels of the input without normals (x, y, z, remission, range).
pub const CHANNELS_WITHOUT_NORMALS: usize = 5;

/// Input channels fidnet builds with or without normals.
pub fn input_channels(with_normals: bool) -> usize {
    if with_normals {
        CHANNELS_WITH_NORMALS
    } else {
        CHANNELS_WITHOUT_NORMALS
    }
}

/// A `[C, H, W]` f32 tensor in C order (C = 8 with normals, 5 without).
#[derive(Clone, Debug, PartialEq)]
pub struct InputTensor {
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `channels × height × width` values.
    pub data: Vec<f32>,
}

impl InputTensor {
    /// One channel plane.
    pub fn channel(&self, c: usize) -> &[f32] {
        let n = self.height * self.width;
        &self.data[c * n..(c + 1) * n]
    }
}

/// Builds the 8-channel (`with_normals`) or 5-channel input from a projection.
pub fn build_input(proj: &Projection, sensor: &Sensor, with_normals: bool) -> InputTensor {
    let (h, w) = (proj.height, proj.width);
    let n = h * w;
    let channels = input_channels(with_normals);
    let mut data = vec![0.0f32; channels * n];
    for p in 0..n {
        let xyz = proj.xyz[p];
        data[p] = xyz[0] / INPUT_SCALES[0];
        data[n + p] = xyz[1] / INPUT_SCALES[1];
        data[2 * n + p] = xyz[2] / INPUT_SCALES[2];
        data[3 * n + p] = proj.remission[p];
        data[4 * n + p] = proj.range[p] / INPUT_SCALES[4];
    }
    if with_normals {
        let fill = fill_nearest(&proj.range, h, w);
        let blurred = gaussian_blur_7(&fill.nearest, h, w);
        let merged = merge_filled(&proj.range, &blurred);
        let nrm = normals(
            &merged,
            &proj.mask(),
            h,
            w,
            sensor.fov_rad(),
            sensor.fov_down_rad().abs(),
        );
        for (k, ch) in nrm.iter().enumerate() {
            data[(5 + k) * n..(6 + k) * n].copy_from_slice(ch);
        }
    }
    InputTensor {
        channels,
        height: h,
        width: w,
        data,
    }
}
