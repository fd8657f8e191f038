//! `curves.png`: a run's loss and validation mIoU over its steps, labelled (the numbers are also
//! in `log.csv` and `val.csv`). Top panel: the loss of every step on a log scale, by decades
//! (total dark blue, cross-entropy orange, 3 × Lovász green); bottom panel: validation mIoU from 0
//! to 100 % (over the present classes purple, the API's over 19 classes red); both over steps 0 to
//! the run's last, with round step numbers.

use std::path::Path;

use crate::error::Result;

/// One step's loss terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossPoint {
    /// The step (1-based).
    pub step: u64,
    /// The total loss.
    pub total: f32,
    /// The cross-entropy term.
    pub cross_entropy: f32,
    /// The Lovász term (before its factor 3).
    pub lovasz: f32,
}

/// One validation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValPoint {
    /// The step it followed.
    pub step: u64,
    /// The API's mIoU (0–1).
    pub miou: f64,
    /// The mIoU over the present classes (0–1).
    pub miou_present: f64,
}

const WIDTH: usize = 960;
const HEIGHT: usize = 640;
const LEFT: usize = 80;
const RIGHT: usize = WIDTH - 24;
/// (top, bottom) of each panel.
const LOSS_PANEL: (usize, usize) = (56, 330);
const VAL_PANEL: (usize, usize) = (420, 590);
/// Font pixels per glyph pixel.
const SCALE: usize = 2;
const INK: [u8; 3] = [40, 40, 40];
const GRID: [u8; 3] = [225, 225, 225];
const TOTAL: [u8; 3] = [20, 40, 150];
const CE: [u8; 3] = [230, 120, 20];
const LOVASZ: [u8; 3] = [30, 160, 60];
const PRESENT: [u8; 3] = [140, 40, 170];
const API: [u8; 3] = [210, 30, 30];

struct Canvas {
    rgb: Vec<u8>,
}

impl Canvas {
    fn new() -> Canvas {
        Canvas {
            rgb: vec![255; WIDTH * HEIGHT * 3],
        }
    }

    fn dot(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if (0..WIDTH as i64).contains(&x) && (0..HEIGHT as i64).contains(&y) {
            let i = (y as usize * WIDTH + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A line two pixels wide from `a` to `b`.
    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
            let (x, y) = (x.round() as i64, y.round() as i64);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                self.dot(x + dx, y + dy, c);
            }
        }
    }

    fn text(&mut self, s: &str, x: usize, y: usize, c: [u8; 3]) {
        crate::tools::glyphs::draw_text(s, x, y, SCALE, |px, py| self.dot(px as i64, py as i64, c));
    }

    /// `s` ending at `right`, its middle at `y`.
    fn text_right(&mut self, s: &str, right: usize, y: usize, c: [u8; 3]) {
        let w = crate::tools::glyphs::text_width(s, SCALE);
        let half = crate::tools::glyphs::ROWS * SCALE / 2;
        self.text(s, right.saturating_sub(w), y.saturating_sub(half), c);
    }

    /// A legend line: the title, then a swatch and a name per series.
    fn legend(&mut self, y: usize, title: &str, entries: &[(&str, [u8; 3])]) {
        self.text(title, LEFT, y, INK);
        let mut x = LEFT + crate::tools::glyphs::text_width(title, SCALE) + 24;
        let mid = (y + crate::tools::glyphs::ROWS * SCALE / 2) as f64;
        for (name, c) in entries {
            self.line((x as f64, mid), (x as f64 + 22.0, mid), *c);
            self.text(name, x + 30, y, INK);
            x += 30 + crate::tools::glyphs::text_width(name, SCALE) + 24;
        }
    }

    /// The panel's box, a horizontal grid line with its label at each (fraction from the
    /// bottom, label), and the step ticks under it.
    fn frame(&mut self, (top, bottom): (usize, usize), rows: &[(f64, String)], steps: u64) {
        let (l, r, t, b) = (LEFT as f64, RIGHT as f64, top as f64, bottom as f64);
        for (frac, label) in rows {
            let y = b - frac * (b - t);
            self.line((l, y), (r, y), GRID);
            self.text_right(label, LEFT - 8, y.round() as usize, INK);
        }
        let step_at = |s: u64| l + (r - l) * s as f64 / steps.max(1) as f64;
        for s in step_ticks(steps) {
            let x = step_at(s);
            self.line((x, t), (x, b), GRID);
            let label = s.to_string();
            let w = crate::tools::glyphs::text_width(&label, SCALE);
            self.text(&label, (x as usize).saturating_sub(w / 2), bottom + 8, INK);
        }
        self.text_right("step", RIGHT, bottom + 36, INK);
        for (p, q) in [
            ((l, t), (r, t)),
            ((l, b), (r, b)),
            ((l, t), (l, b)),
            ((r, t), (r, b)),
        ] {
            self.line(p, q, [90, 90, 90]);
        }
    }

    /// The polyline of `points` (step, position from the bottom in 0..=1) in the panel.
    fn series(&mut self, panel: (usize, usize), steps: u64, points: &[(u64, f64)], c: [u8; 3]) {
        let at = |(s, frac): (u64, f64)| {
            let x = LEFT as f64 + (RIGHT - LEFT) as f64 * s as f64 / steps.max(1) as f64;
            (
                x,
                panel.1 as f64 - frac.clamp(0.0, 1.0) * (panel.1 - panel.0) as f64,
            )
        };
        for w in points.windows(2) {
            self.line(at(w[0]), at(w[1]), c);
        }
        if let [only] = points {
            self.line(at(*only), at(*only), c);
        }
    }
}

/// Round step numbers from 0 to `steps`: multiples of 1, 2 or 5 × 10^k, at most 10 intervals.
fn step_ticks(steps: u64) -> Vec<u64> {
    let mut unit = 1u64;
    let every = loop {
        if let Some(&m) = [1, 2, 5].iter().find(|&&m| steps <= 10 * m * unit) {
            break m * unit;
        }
        unit *= 10;
    };
    (0..=steps / every).map(|k| k * every).collect()
}

/// The decades a log axis spans to hold `lo..=hi` (both > 0): (first exponent, last exponent),
/// at least one decade apart.
fn decades(lo: f64, hi: f64) -> (i32, i32) {
    let first = lo.log10().floor() as i32;
    let last = (hi.log10().ceil() as i32).max(first + 1);
    (first, last)
}

/// `10^e` written out (`0.01`, `1`, `1000`; `1e-5` below a thousandth).
fn decade_label(e: i32) -> String {
    match e {
        e if e >= 0 => format!("1{}", "0".repeat(e as usize)),
        -3..=-1 => format!("0.{}1", "0".repeat((-e - 1) as usize)),
        e => format!("1e{e}"),
    }
}

/// A panel's labelled grid rows: (fraction from the bottom, label).
type AxisRows = Vec<(f64, String)>;
/// A polyline: (step, fraction from the bottom).
type Series = Vec<(u64, f64)>;

/// The loss panel's series on its log axis, with the axis's labelled rows.
fn loss_series(losses: &[LossPoint]) -> (AxisRows, [Series; 3]) {
    let positive = |v: f32| (v.is_finite() && v > 0.0).then_some(v as f64);
    let terms = |p: &LossPoint| [p.total, p.cross_entropy, 3.0 * p.lovasz];
    let all = losses.iter().flat_map(terms).filter_map(positive);
    let (lo, hi) = all.fold((f64::MAX, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (first, last) = if hi > 0.0 { decades(lo, hi) } else { (-1, 1) };
    let span = (last - first) as f64;
    let frac = |v: f64| (v.log10() - first as f64) / span;
    let rows = (first..=last)
        .map(|e| ((e - first) as f64 / span, decade_label(e)))
        .collect();
    let pick = |k: usize| -> Vec<(u64, f64)> {
        losses
            .iter()
            .filter_map(|p| positive(terms(p)[k]).map(|v| (p.step, frac(v))))
            .collect()
    };
    (rows, [pick(0), pick(1), pick(2)])
}

/// The picture (RGB8, `WIDTH` × `HEIGHT` pixels) of a run of `steps` steps.
pub fn draw(losses: &[LossPoint], val: &[ValPoint], steps: u64) -> (usize, usize, Vec<u8>) {
    let mut c = Canvas::new();
    let (loss_rows, [total, ce, lovasz]) = loss_series(losses);
    c.legend(
        LOSS_PANEL.0 - 34,
        "loss (log)",
        &[
            ("total", TOTAL),
            ("cross-entropy", CE),
            ("3 × Lovasz", LOVASZ),
        ],
    );
    c.frame(LOSS_PANEL, &loss_rows, steps);
    c.series(LOSS_PANEL, steps, &ce, CE);
    c.series(LOSS_PANEL, steps, &lovasz, LOVASZ);
    c.series(LOSS_PANEL, steps, &total, TOTAL);
    c.legend(
        VAL_PANEL.0 - 34,
        "validation mIoU",
        &[("present classes", PRESENT), ("19 classes", API)],
    );
    let val_rows: Vec<(f64, String)> = (0..=5)
        .map(|k| (k as f64 / 5.0, format!("{}%", 20 * k)))
        .collect();
    c.frame(VAL_PANEL, &val_rows, steps);
    let pick = |f: fn(&ValPoint) -> f64| -> Vec<(u64, f64)> {
        val.iter().map(|v| (v.step, f(v))).collect()
    };
    c.series(VAL_PANEL, steps, &pick(|v| v.miou_present), PRESENT);
    c.series(VAL_PANEL, steps, &pick(|v| v.miou), API);
    if val.is_empty() {
        c.text("no validation (--val)", LEFT + 16, VAL_PANEL.0 + 16, INK);
    }
    (WIDTH, HEIGHT, c.rgb)
}

/// Draws and writes `curves.png` atomically.
pub fn write(path: &Path, losses: &[LossPoint], val: &[ValPoint], steps: u64) -> Result<()> {
    let (w, h, rgb) = draw(losses, val, steps);
    crate::tools::viz::write_png_rgb(path, w, h, &rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_ticks_are_round_and_at_most_ten_intervals() {
        assert_eq!(
            step_ticks(1200),
            (0..=6).map(|k| k * 200).collect::<Vec<_>>()
        );
        assert_eq!(
            step_ticks(2400),
            (0..=4).map(|k| k * 500).collect::<Vec<_>>()
        );
        assert_eq!(step_ticks(7), (0..=7).collect::<Vec<_>>());
        assert_eq!(step_ticks(10), (0..=10).collect::<Vec<_>>());
        assert_eq!(step_ticks(11), (0..=5).map(|k| k * 2).collect::<Vec<_>>());
        assert_eq!(step_ticks(0), [0]);
    }

    #[test]
    fn the_loss_axis_spans_whole_decades() {
        assert_eq!(decades(0.31, 42.0), (-1, 2));
        assert_eq!(decades(2.0, 3.0), (0, 1));
        assert_eq!(decades(1.0, 1.0), (0, 1));
        let labels: Vec<String> = (-5..=3).map(decade_label).collect();
        assert_eq!(
            labels,
            ["1e-5", "1e-4", "0.001", "0.01", "0.1", "1", "10", "100", "1000"]
        );
    }
}
