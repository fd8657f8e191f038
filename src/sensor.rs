//! Sensor settings: image size, vertical field of view, how a point's row is chosen, and the remission
//! scale that brings the file's intensity to the 0..1 range the network was trained on (KITTI).
//!
//! | preset   | H×W     | fov up / down     | rows from                         | remission scale | source |
//! |----------|---------|-------------------|-----------------------------------|-----------------|--------|
//! | `hdl64`  | 64×2048 | +3.0° / −25.0°    | elevation (spherical, the spec)   | ×1 (KITTI 0..1) | FIDNet / RangeNet++ defaults (`docs/reference.md` §1) |
//! | `hdl32e` | 32×1024 | +10.67° / −30.67° | ring index (ring 0 = bottom beam) | ×1/255          | Velodyne HDL-32E datasheet; nuScenes stores intensity 0..255 and ring 0..31 bottom-up (checked on the bundled nuScenes sweep: ring 0 at −30.6°, ring 31 at +10.7°) |
//! | `vlp32c` | 32×2048 | +15.0° / −25.0°   | nearest beam of the VLP-32C table | ×1/255          | Velodyne VLP-32C user manual beam table (the 32 elevation peaks of the RELLIS-3D VLP-32C scan match it within 0.1°) |
//! | `os1-64` | 64×2048 | +17.0° / −16.5°   | beam of an organized scan         | ×87 (≈1/0.0115) | Ouster OS1-64 (gen1, 33.2° vertical FOV); RELLIS-3D stores 64×2048 column-major with intensity 0..0.0115 |
//!
//! Rows: the reference's spherical formula spreads the FOV evenly over H rows; real 32-beam sensors do not space
//! their beams evenly, so their presets take the row from the ring index the file carries, from the storage
//! order of an organized scan, or from a table of beam elevations. Columns always come from the azimuth.

use crate::error::{Error, Result};

/// How the image row of a point is chosen.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum RowMode {
    /// `v = 1 − (pitch + |fov_down|)/fov`, `row = clamp(floor(v·H))` (FIDNet / RangeNet++).
    Spherical,
    /// Row from the per-point ring index (from the file, or from the storage order of an organized scan).
    /// `ring0_top`: ring 0 is the top row; otherwise ring 0 is the bottom row.
    Ring {
        /// Ring 0 is the top row.
        ring0_top: bool,
    },
    /// Row = index of the nearest elevation in this table (degrees, top row first).
    BeamTable(Vec<f32>),
}

/// Which row mode to use for a given scan (`--projection`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum ProjectionChoice {
    /// Ring rows when the scan has ring indices or is organized, else the preset's rows.
    #[default]
    Auto,
    /// Always the reference's spherical formula.
    Spherical,
    /// Require ring indices (from the file or the organized layout).
    Ring,
}

/// A LiDAR sensor's projection settings.
/// Serialisable, so that a training run records the sensor it projects with (`train::run`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sensor {
    /// Preset name, or `custom`.
    pub name: String,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// Upper edge of the vertical field of view, degrees.
    pub fov_up_deg: f32,
    /// Lower edge of the vertical field of view, degrees (negative below the horizon).
    pub fov_down_deg: f32,
    /// Multiplies the file's intensity to give the remission channel.
    pub remission_scale: f32,
    /// Row choice when the scan carries no ring information.
    pub rows: RowMode,
    /// Ring order of ring indices stored in the file (or derived from an organized layout).
    pub ring0_top: bool,
    /// An organized scan stored column-major (`height` beams per column): point i is beam `i % height`.
    /// Used when the point count equals `height × width`.
    pub organized_column_major: bool,
    /// Which row mode to apply.
    pub projection: ProjectionChoice,
}

/// VLP-32C beam elevations in degrees, top first (Velodyne VLP-32C user manual).
pub const VLP32C_ELEVATIONS_DEG: [f32; 32] = [
    15.0, 10.333, 7.0, 4.667, 3.333, 2.333, 1.667, 1.333, 1.0, 0.667, 0.333, 0.0, -0.333, -0.667,
    -1.0, -1.333, -1.667, -2.0, -2.333, -2.667, -3.0, -3.333, -3.667, -4.0, -4.667, -5.333, -6.148,
    -7.254, -8.843, -11.31, -15.639, -25.0,
];

/// Names accepted by [`Sensor::preset`].
pub const PRESET_NAMES: [&str; 4] = ["hdl64", "hdl32e", "vlp32c", "os1-64"];

impl Default for Sensor {
    fn default() -> Self {
        Sensor::preset("hdl64").expect("hdl64 preset exists")
    }
}

/// Changes to a preset's geometry, each optional (the CLI's `--height --width --fov-up --fov-down
/// --remission-scale`, the Python package's keyword arguments).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorOverrides {
    /// Rows of the range image.
    pub height: Option<u32>,
    /// Columns of the range image.
    pub width: Option<u32>,
    /// Upper edge of the vertical field of view, degrees.
    pub fov_up_deg: Option<f32>,
    /// Lower edge of the vertical field of view, degrees.
    pub fov_down_deg: Option<f32>,
    /// Divisor of the intensities.
    pub remission_scale: Option<f32>,
}

impl Sensor {
    /// This sensor with `o` applied. A new height or field of view makes a custom geometry: the name
    /// says so, and a beam table that no longer fits the rows gives way to the spherical rows. Not
    /// validated (call [`Sensor::validate`]).
    pub fn with_overrides(mut self, o: &SensorOverrides) -> Sensor {
        let custom = o.height.is_some() || o.fov_up_deg.is_some() || o.fov_down_deg.is_some();
        self.height = o.height.unwrap_or(self.height);
        self.width = o.width.unwrap_or(self.width);
        self.fov_up_deg = o.fov_up_deg.unwrap_or(self.fov_up_deg);
        self.fov_down_deg = o.fov_down_deg.unwrap_or(self.fov_down_deg);
        self.remission_scale = o.remission_scale.unwrap_or(self.remission_scale);
        if custom {
            if let RowMode::BeamTable(t) = &self.rows {
                if t.len() != self.height as usize {
                    self.rows = RowMode::Spherical;
                }
            }
            self.name = format!("{} (custom)", self.name);
        }
        self
    }

    /// A named preset (see the module table).
    pub fn preset(name: &str) -> Result<Sensor> {
        let base = Sensor {
            name: name.to_string(),
            height: 64,
            width: 2048,
            fov_up_deg: 3.0,
            fov_down_deg: -25.0,
            remission_scale: 1.0,
            rows: RowMode::Spherical,
            ring0_top: true,
            organized_column_major: false,
            projection: ProjectionChoice::Auto,
        };
        let s = match name {
            "hdl64" => base,
            "hdl32e" => Sensor {
                height: 32,
                width: 1024,
                fov_up_deg: 10.67,
                fov_down_deg: -30.67,
                remission_scale: 1.0 / 255.0,
                ring0_top: false,
                ..base
            },
            "vlp32c" => Sensor {
                height: 32,
                width: 2048,
                fov_up_deg: 15.0,
                fov_down_deg: -25.0,
                remission_scale: 1.0 / 255.0,
                rows: RowMode::BeamTable(VLP32C_ELEVATIONS_DEG.to_vec()),
                ..base
            },
            "os1-64" => Sensor {
                height: 64,
                width: 2048,
                fov_up_deg: 17.0,
                fov_down_deg: -16.5,
                remission_scale: 87.0,
                organized_column_major: true,
                ..base
            },
            other => {
                return Err(Error::InvalidSetting(format!(
                    "unknown sensor '{other}' (known: {})",
                    PRESET_NAMES.join(", ")
                )))
            }
        };
        Ok(s)
    }

    /// Checks that the settings can be projected.
    pub fn validate(&self) -> Result<()> {
        use crate::limits::{MAX_FOV_DEG, MAX_HEIGHT, MAX_PIXELS, MAX_REMISSION_SCALE, MAX_WIDTH};
        let bad = |m: String| Err(Error::InvalidSetting(m));
        let (h, w) = (self.height, self.width);
        if h == 0 || w == 0 || h > MAX_HEIGHT || w > MAX_WIDTH || h as u64 * w as u64 > MAX_PIXELS {
            return bad(format!(
                "image size {h}×{w} out of range (1..={MAX_HEIGHT} rows, 1..={MAX_WIDTH} columns, \
                 at most {MAX_PIXELS} pixels)"
            ));
        }
        let (up, down) = (self.fov_up_deg, self.fov_down_deg);
        let in_range = |v: f32| v.is_finite() && v.abs() <= MAX_FOV_DEG;
        if !(in_range(up) && in_range(down)) {
            return bad(format!(
                "field of view {up:+}°/{down:+}°: both edges must lie within ±{MAX_FOV_DEG}°"
            ));
        }
        if up <= down {
            return bad(format!(
                "field of view: --fov-up ({up:+}°) must be above --fov-down ({down:+}°)"
            ));
        }
        let scale = self.remission_scale;
        if !(scale.is_finite() && scale > 0.0 && scale <= MAX_REMISSION_SCALE) {
            return bad(format!(
                "remission scale {scale} out of range (> 0, at most {MAX_REMISSION_SCALE})"
            ));
        }
        if let RowMode::BeamTable(t) = &self.rows {
            if t.len() != self.height as usize {
                return Err(Error::InvalidSetting(format!(
                    "beam table has {} entries but the image has {} rows",
                    t.len(),
                    self.height
                )));
            }
        }
        Ok(())
    }

    /// `fov_up` in radians, in f64 as the reference computes it (`deg / 180 · π` on Python floats).
    pub fn fov_up_rad(&self) -> f64 {
        self.fov_up_deg as f64 / 180.0 * std::f64::consts::PI
    }
    /// `fov_down` in radians (f64).
    pub fn fov_down_rad(&self) -> f64 {
        self.fov_down_deg as f64 / 180.0 * std::f64::consts::PI
    }
    /// Vertical FOV `abs(down) + abs(up)` in radians (f64).
    pub fn fov_rad(&self) -> f64 {
        self.fov_down_rad().abs() + self.fov_up_rad().abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_make_a_custom_geometry_only_when_the_geometry_changes() {
        let base = Sensor::preset("vlp32c").unwrap();
        let wider = base.clone().with_overrides(&SensorOverrides {
            width: Some(1024),
            remission_scale: Some(1.0),
            ..Default::default()
        });
        assert_eq!((wider.width, wider.remission_scale), (1024, 1.0));
        assert_eq!(wider.name, base.name);
        assert!(matches!(wider.rows, RowMode::BeamTable(_)));
        // 64 rows no longer fit the 32-beam table: spherical rows, and the name says custom.
        let taller = base.clone().with_overrides(&SensorOverrides {
            height: Some(64),
            ..Default::default()
        });
        assert_eq!(taller.height, 64);
        assert!(matches!(taller.rows, RowMode::Spherical));
        assert_eq!(taller.name, format!("{} (custom)", base.name));
        assert_eq!(
            base.clone().with_overrides(&SensorOverrides::default()),
            base
        );
    }
}
