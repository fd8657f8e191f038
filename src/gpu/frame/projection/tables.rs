//! The step tables: a point's pixel read from tables of f32 breakpoints built on the CPU by
//! bisection over the reference's own formulas, so the GPU never evaluates `asin` or a `floor` near a
//! pixel border itself.

use crate::sensor::{RowMode, Sensor};
use crate::stages::projection::{beam_table_row, pixel_angles, spherical_row};

use super::Params;

/// Where a step table lies in the `tables` buffer.
#[derive(Clone, Copy, Debug)]
pub(super) struct StepTable {
    pub(super) off: u32,
    pub(super) count: u32,
    pub(super) base: u32,
}

/// The column formula of [`crate::stages::projection::column_of`] applied to a given yaw (`−atan2(y, x)`):
/// `clamp(floor(0.5·(yaw/π + 1)·W), 0, W − 1)` in f32. The GPU's column table is built from it; the tests
/// check that it agrees with `column_of`.
pub fn column_of_yaw(yaw: f32, width: usize) -> u32 {
    let u = 0.5 * (yaw / std::f32::consts::PI + 1.0);
    let f = (u * width as f32).floor();
    let hi = (width - 1) as f32;
    let m = if f < hi { f } else { hi };
    if m > 0.0 {
        m as u32
    } else {
        0
    }
}

/// Monotone map of f32 onto u32 (the WGSL `ordered_key`): −0 sorts just below +0.
fn ordered_key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

fn from_ordered_key(k: u32) -> f32 {
    if k & 0x8000_0000 != 0 {
        f32::from_bits(k & 0x7fff_ffff)
    } else {
        f32::from_bits(!k)
    }
}

/// Breakpoints of a step function over the f32 interval `[lo, hi]`, found by bisection on the ordered
/// f32 line: `f` returns `(key, value)` where `key` is monotone in the argument and changes exactly where
/// `value` does. Returns the value at `lo` and `(threshold key, value from there on)` in ascending order.
fn step_breakpoints(lo: f32, hi: f32, f: impl Fn(f32) -> (u32, u32)) -> (u32, Vec<[u32; 2]>) {
    let (ka, kb) = (ordered_key(lo), ordered_key(hi));
    let (fa, fb) = (f(lo), f(hi));
    let mut out = Vec::new();
    let mut stack = vec![(ka, fa, kb, fb)];
    while let Some((a, va, b, vb)) = stack.pop() {
        if va.0 == vb.0 {
            continue;
        }
        if b == a + 1 {
            out.push([b, vb.1]);
            continue;
        }
        let m = a + (b - a) / 2;
        let vm = f(from_ordered_key(m));
        // Left half popped first, so the breakpoints come out in ascending order.
        stack.push((m, vm, b, vb));
        stack.push((a, va, m, vm));
    }
    (fa.1, out)
}

/// The step and angle tables of one sensor, packed into one u32 buffer, and where each lies.
pub(super) struct Tables {
    pub(super) words: Vec<u32>,
    pub(super) col: StepTable,
    pub(super) spherical_rows: StepTable,
    pub(super) beam_rows: Option<StepTable>,
    pub(super) theta_off: u32,
    pub(super) phi_off: u32,
}

impl Tables {
    /// Step tables built from the reference's own f32 formulas (so that every pixel border is exact),
    /// then the sines and cosines of the pixel angles.
    pub(super) fn build(sensor: &Sensor) -> Tables {
        let (hu, wu) = (sensor.height as usize, sensor.width as usize);
        let fov = sensor.fov_rad() as f32;
        let fov_down_abs = sensor.fov_down_rad().abs() as f32;
        let mut words = vec![];
        let col = push_table(
            &mut words,
            step_breakpoints(-4.0, 4.0, |yaw| {
                let c = column_of_yaw(yaw, wu);
                (c, c)
            }),
        );
        let spherical_rows = push_table(
            &mut words,
            step_breakpoints(-1.0, 1.0, |s| {
                let r = spherical_row(s, 1.0, fov_down_abs, fov, hu);
                (r, r)
            }),
        );
        let beam_rows = match &sensor.rows {
            RowMode::BeamTable(t) => Some(push_table(&mut words, beam_breakpoints(t))),
            _ => None,
        };
        let (theta, phi) = pixel_angles(hu, wu, sensor.fov_rad(), sensor.fov_down_rad().abs());
        let mut angles = |a: &[f64]| {
            let off = words.len() as u32;
            for a in a {
                words.extend([(a.sin() as f32).to_bits(), (a.cos() as f32).to_bits()]);
            }
            off
        };
        let (theta_off, phi_off) = (angles(&theta), angles(&phi));
        Tables {
            words,
            col,
            spherical_rows,
            beam_rows,
            theta_off,
            phi_off,
        }
    }

    /// The frame-independent parameters.
    pub(super) fn base_params(&self, sensor: &Sensor) -> Params {
        let (h, w) = (sensor.height, sensor.width);
        let d_phi = sensor.fov_rad() / h as f64;
        let d_theta = 2.0 * std::f64::consts::PI / w as f64;
        Params {
            height: h,
            width: w,
            ring0_top: sensor.ring0_top as u32,
            remission_scale: sensor.remission_scale,
            n_pixels: h * w,
            col_off: self.col.off,
            col_count: self.col.count,
            col_base: self.col.base,
            theta_off: self.theta_off,
            phi_off: self.phi_off,
            k_phi: (1.0 / (6.0 * d_phi)) as f32,
            k_theta: (1.0 / (6.0 * d_theta)) as f32,
            ..Params::default()
        }
    }
}

fn push_table(tables: &mut Vec<u32>, (base, pts): (u32, Vec<[u32; 2]>)) -> StepTable {
    let t = StepTable {
        off: tables.len() as u32,
        count: pts.len() as u32,
        base,
    };
    tables.extend(pts.iter().flatten());
    t
}

/// The beam table's rows as a step function of `z / depth`: the nearest entry's rank among the
/// sorted elevations is monotone in the elevation.
fn beam_breakpoints(t: &[f32]) -> (u32, Vec<[u32; 2]>) {
    let mut sorted: Vec<f32> = t.to_vec();
    sorted.sort_by(f32::total_cmp);
    sorted.dedup();
    let rank = |row: u32| sorted.partition_point(|&e| e.total_cmp(&t[row as usize]).is_lt()) as u32;
    step_breakpoints(-1.0, 1.0, |s| {
        let r = beam_table_row(s, 1.0, t);
        (rank(r), r)
    })
}
