//! CPU reference of the projection stage (`docs/reference.md` §1–2): spherical projection with a z-buffer
//! (closest point wins a pixel), hole filling, normals and the network's input tensor.
//!
//! Everything here follows the authors' NumPy/OpenCV code, quirks included; the GPU twins live in
//! `crate::gpu::frame::projection` and are compared with these functions in the tests.

mod fill;
mod input;
mod normals;

pub use fill::{fill_nearest, gaussian_blur_7, merge_filled, FillResult};
pub use input::{
    build_input, input_channels, InputTensor, CHANNELS_WITHOUT_NORMALS, CHANNELS_WITH_NORMALS,
    INPUT_SCALES,
};
pub use normals::{normals, pixel_angles, reflect101};

use crate::error::{Error, Result};
use crate::io::scan::Scan;
use crate::sensor::{ProjectionChoice, RowMode, Sensor};

/// Marks a point that was not projected (non-finite coordinates, the origin, or a ring outside the image).
pub const NOT_PROJECTED: u32 = u32::MAX;

/// Where each point's row comes from, resolved for one scan.
#[derive(Clone, Debug, PartialEq)]
pub enum RowSource {
    /// The reference's spherical formula (docs/reference.md §1).
    Spherical,
    /// Ring index per point; `ring0_top` says whether ring 0 is the top row.
    Ring {
        /// Ring of each point.
        rings: Vec<u16>,
        /// Ring 0 is the top row.
        ring0_top: bool,
    },
    /// Nearest elevation in a table (degrees, top first).
    BeamTable(Vec<f32>),
}

impl RowSource {
    /// The ring index of each of `n` points as u32 (a missing ring reads as 0, as `rings.get(i)` does
    /// in the projection), when rows come from rings; `None` otherwise.
    pub fn ring_u32(&self, n: usize) -> Option<Vec<u32>> {
        match self {
            RowSource::Ring { rings, .. } => Some(
                (0..n)
                    .map(|i| rings.get(i).copied().unwrap_or(0) as u32)
                    .collect(),
            ),
            _ => None,
        }
    }

    /// Picks the row source for `scan` under `sensor` (see [`ProjectionChoice`]).
    pub fn resolve(scan: &Scan, sensor: &Sensor) -> Result<RowSource> {
        let h = sensor.height as usize;
        let organized = sensor.organized_column_major
            && scan.points.len() == h * sensor.width as usize
            && h > 0;
        let rings = || -> Option<Vec<u16>> {
            if let Some(r) = &scan.ring {
                Some(r.clone())
            } else if organized {
                Some((0..scan.points.len()).map(|i| (i % h) as u16).collect())
            } else {
                None
            }
        };
        match sensor.projection {
            ProjectionChoice::Spherical => Ok(RowSource::Spherical),
            ProjectionChoice::Ring => match rings() {
                Some(rings) => Ok(RowSource::Ring {
                    rings,
                    ring0_top: sensor.ring0_top,
                }),
                None => Err(Error::UnusableScan {
                    path: scan.source.clone(),
                    msg: "--projection ring needs ring indices or an organized scan of \
                          height × width points"
                        .into(),
                }),
            },
            ProjectionChoice::Auto => Ok(match rings() {
                Some(rings) => RowSource::Ring {
                    rings,
                    ring0_top: sensor.ring0_top,
                },
                None => match &sensor.rows {
                    RowMode::BeamTable(t) => RowSource::BeamTable(t.clone()),
                    RowMode::Ring { .. } | RowMode::Spherical => RowSource::Spherical,
                },
            }),
        }
    }
}

/// Counts reported by `fidnet project`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProjectionStats {
    /// Points in the scan.
    pub points: usize,
    /// Points left out of the image (NaN/inf coordinates, at the origin, or ring ≥ height).
    pub not_projected: usize,
    /// Pixels that received a point.
    pub filled_pixels: usize,
    /// Projected points that lost their pixel to a closer point.
    pub shared: usize,
}

/// The range image and the per-point unprojection indices (`proj_*` and `proj_x/proj_y/unproj_range`).
#[derive(Clone, Debug, PartialEq)]
pub struct Projection {
    /// Image rows.
    pub height: usize,
    /// Image columns.
    pub width: usize,
    /// Depth of the winning point, −1 where empty (H×W, row-major).
    pub range: Vec<f32>,
    /// x, y, z of the winning point, −1 where empty.
    pub xyz: Vec<[f32; 3]>,
    /// Scaled remission of the winning point, −1 where empty.
    pub remission: Vec<f32>,
    /// Original index of the winning point, −1 where empty.
    pub idx: Vec<i32>,
    /// Column of every point (original order), [`NOT_PROJECTED`] if left out.
    pub px: Vec<u32>,
    /// Row of every point, [`NOT_PROJECTED`] if left out.
    pub py: Vec<u32>,
    /// Depth of every point (original order); 0 for points left out.
    pub unproj_range: Vec<f32>,
    /// Counts.
    pub stats: ProjectionStats,
}

impl Projection {
    /// Rebuilds the projection of `scan` from what the GPU projector computed (range and idx images,
    /// per-point pixel `py·W + px` or [`NOT_PROJECTED`], per-point range), so that a GPU run need not
    /// project the scan again on the CPU for its counts and pictures.
    pub fn from_images(
        scan: &Scan,
        sensor: &Sensor,
        range: Vec<f32>,
        idx: Vec<i32>,
        pixel: &[u32],
        unproj_range: Vec<f32>,
    ) -> Projection {
        let (h, w) = (sensor.height as usize, sensor.width as usize);
        let split = |p: u32| {
            if p == NOT_PROJECTED {
                (NOT_PROJECTED, NOT_PROJECTED)
            } else {
                (p % w as u32, p / w as u32)
            }
        };
        let (px, py): (Vec<u32>, Vec<u32>) = pixel.iter().map(|&p| split(p)).unzip();
        let winner = |i: i32| scan.points.get(i as usize).filter(|_| i >= 0);
        let xyz = idx
            .iter()
            .map(|&i| winner(i).map_or([-1.0; 3], |p| [p[0], p[1], p[2]]))
            .collect();
        let remission = idx
            .iter()
            .map(|&i| winner(i).map_or(-1.0, |p| remission_of(p[3], sensor)))
            .collect();
        let not_projected = px.iter().filter(|&&x| x == NOT_PROJECTED).count();
        let filled = idx.iter().filter(|&&i| i >= 0).count();
        let points = scan.points.len();
        Projection {
            height: h,
            width: w,
            range,
            xyz,
            remission,
            idx,
            px,
            py,
            unproj_range,
            stats: ProjectionStats {
                points,
                not_projected,
                filled_pixels: filled,
                shared: (points - not_projected).saturating_sub(filled),
            },
        }
    }

    /// `proj_mask = proj_idx > 0` (the pixel holding point #0 counts as empty — the reference's quirk).
    pub fn mask(&self) -> Vec<bool> {
        self.idx.iter().map(|&i| i > 0).collect()
    }
}

/// The depth of a point as the reference computes it: `sqrt((x² + y²) + z²)` in f32.
#[inline]
pub fn point_depth(p: [f32; 4]) -> f32 {
    ((p[0] * p[0] + p[1] * p[1]) + p[2] * p[2]).sqrt()
}

/// Column of a point from its azimuth: `floor(0.5·(−atan2(y,x)/π + 1)·W)`, clamped.
#[inline]
pub fn column_of(x: f32, y: f32, width: usize) -> u32 {
    let yaw = -y.atan2(x);
    let u = 0.5 * (yaw / std::f32::consts::PI + 1.0);
    clamp_index((u * width as f32).floor(), width)
}

/// Scaled remission of a point's raw intensity; 0 for an intensity that is no measurement
/// ([`crate::io::scan::usable_intensity`]), as the GPU path gets it from [`Scan::with_usable_intensities`].
fn remission_of(intensity: f32, sensor: &Sensor) -> f32 {
    if crate::io::scan::usable_intensity(intensity) {
        intensity * sensor.remission_scale
    } else {
        0.0
    }
}

/// Row of a point from its elevation with the reference's spherical formula.
#[inline]
pub fn spherical_row(z: f32, depth: f32, fov_down_abs: f32, fov: f32, height: usize) -> u32 {
    let pitch = (z / depth).asin();
    let v = 1.0 - (pitch + fov_down_abs) / fov;
    clamp_index((v * height as f32).floor(), height)
}

/// `max(0, min(dim − 1, f))` as in the reference (NaN maps to 0).
#[inline]
fn clamp_index(f: f32, dim: usize) -> u32 {
    let hi = (dim - 1) as f32;
    let m = if f < hi { f } else { hi };
    if m > 0.0 {
        m as u32
    } else {
        0
    }
}

/// Row of a point from the nearest entry of a beam-elevation table (degrees, top first; ties → upper row).
pub fn beam_table_row(z: f32, depth: f32, table: &[f32]) -> u32 {
    let elev = (z / depth).asin().to_degrees();
    let mut best = 0usize;
    let mut best_d = f32::INFINITY;
    for (i, &e) in table.iter().enumerate() {
        let d = (elev - e).abs();
        if d < best_d {
            best_d = d;
            best = i;
        }
    }
    best as u32
}

/// The error for a scan of which no point reached the image (`filled` pixels), on CPU and GPU alike.
pub fn ensure_usable(scan: &Scan, filled: usize) -> Result<()> {
    if filled == 0 {
        return Err(Error::UnusableScan {
            path: scan.source.clone(),
            msg: format!("none of its {} points can be projected", scan.points.len()),
        });
    }
    Ok(())
}

/// Projects a scan into the range image (`LaserScan.do_range_projection`).
///
/// Every finite point away from the origin is kept; out-of-FOV points are clamped to the first or last
/// row. Each pixel holds the closest point; among points of exactly equal depth the lowest index wins
/// (the reference leaves that case to NumPy's unstable sort).
pub fn project(scan: &Scan, sensor: &Sensor) -> Result<Projection> {
    sensor.validate()?;
    let rows = RowSource::resolve(scan, sensor)?;
    let (h, w) = (sensor.height as usize, sensor.width as usize);
    let n = scan.points.len();
    let fov = sensor.fov_rad() as f32;
    let fov_down_abs = sensor.fov_down_rad().abs() as f32;

    let mut px = vec![NOT_PROJECTED; n];
    let mut py = vec![NOT_PROJECTED; n];
    let mut unproj_range = vec![0.0f32; n];
    let mut not_projected = 0usize;
    for (i, &p) in scan.points.iter().enumerate() {
        let d = point_depth(p);
        let ring = match &rows {
            RowSource::Ring { rings, .. } => rings.get(i).copied(),
            _ => None,
        };
        let usable = p[..3].iter().all(|c| c.is_finite())
            && d > 0.0
            && d.is_finite()
            && ring.is_none_or(|r| (r as usize) < h);
        if !usable {
            not_projected += 1;
            continue;
        }
        unproj_range[i] = d;
        px[i] = column_of(p[0], p[1], w);
        py[i] = match &rows {
            RowSource::Spherical => spherical_row(p[2], d, fov_down_abs, fov, h),
            RowSource::Ring { ring0_top, .. } => {
                let r = ring.unwrap_or(0) as u32;
                if *ring0_top {
                    r
                } else {
                    h as u32 - 1 - r
                }
            }
            RowSource::BeamTable(t) => beam_table_row(p[2], d, t),
        };
    }

    // Z-buffer: the closest point wins; equal depths → lowest index.
    let mut idx = vec![-1i32; h * w];
    for i in 0..n {
        if px[i] == NOT_PROJECTED {
            continue;
        }
        let pix = py[i] as usize * w + px[i] as usize;
        let cur = idx[pix];
        if cur < 0 || unproj_range[i] < unproj_range[cur as usize] {
            idx[pix] = i as i32;
        }
    }

    let mut range = vec![-1.0f32; h * w];
    let mut xyz = vec![[-1.0f32; 3]; h * w];
    let mut remission = vec![-1.0f32; h * w];
    let mut filled = 0usize;
    for (pix, &i) in idx.iter().enumerate() {
        if i >= 0 {
            let p = scan.points[i as usize];
            range[pix] = unproj_range[i as usize];
            xyz[pix] = [p[0], p[1], p[2]];
            remission[pix] = remission_of(p[3], sensor);
            filled += 1;
        }
    }
    ensure_usable(scan, filled)?;
    let projected = n - not_projected;
    Ok(Projection {
        height: h,
        width: w,
        range,
        xyz,
        remission,
        idx,
        px,
        py,
        unproj_range,
        stats: ProjectionStats {
            points: n,
            not_projected,
            filled_pixels: filled,
            shared: projected - filled,
        },
    })
}
