//! `curves.png`: a run's loss and validation mIoU over its steps, drawn as plain lines (no text:
//! the numbers are in `log.csv` and `val.csv`). Top panel: the loss of every step (total dark
//! blue, cross-entropy orange, 3 × Lovász green) from 0 to the largest; bottom panel: validation
//! mIoU from 0 to 100 % (the API's over 19 classes red, over the present classes purple); both
//! over steps 0 to the run's last; grid lines at tenths.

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

const WIDTH: usize = 900;
const HEIGHT: usize = 560;
const LEFT: usize = 50;
const RIGHT: usize = WIDTH - 20;
/// (top, bottom) of each panel.
const LOSS_PANEL: (usize, usize) = (20, 320);
const VAL_PANEL: (usize, usize) = (360, 540);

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

    fn frame(&mut self, (top, bottom): (usize, usize)) {
        let grid = [225, 225, 225];
        for k in 1..10 {
            let y = top as f64 + k as f64 * (bottom - top) as f64 / 10.0;
            let x = LEFT as f64 + k as f64 * (RIGHT - LEFT) as f64 / 10.0;
            self.line((LEFT as f64, y), (RIGHT as f64, y), grid);
            self.line((x, top as f64), (x, bottom as f64), grid);
        }
        let axis = [90, 90, 90];
        let (l, r, t, b) = (LEFT as f64, RIGHT as f64, top as f64, bottom as f64);
        for (p, q) in [
            ((l, t), (r, t)),
            ((l, b), (r, b)),
            ((l, t), (l, b)),
            ((r, t), (r, b)),
        ] {
            self.line(p, q, axis);
        }
    }

    /// The polyline of `points` (step, value in `0..=top_value`) in the panel.
    fn series(
        &mut self,
        panel: (usize, usize),
        steps: u64,
        top_value: f64,
        points: &[(u64, f64)],
        c: [u8; 3],
    ) {
        let at = |(s, v): (u64, f64)| {
            let x = LEFT as f64 + (RIGHT - LEFT) as f64 * s as f64 / steps.max(1) as f64;
            let frac = if top_value > 0.0 {
                (v / top_value).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (x, panel.1 as f64 - frac * (panel.1 - panel.0) as f64)
        };
        for w in points.windows(2) {
            self.line(at(w[0]), at(w[1]), c);
        }
        if let [only] = points {
            self.line(at(*only), at(*only), c);
        }
    }
}

/// The picture (RGB8, `WIDTH` × `HEIGHT` pixels) of a run of `steps` steps.
pub fn draw(losses: &[LossPoint], val: &[ValPoint], steps: u64) -> (usize, usize, Vec<u8>) {
    let mut c = Canvas::new();
    c.frame(LOSS_PANEL);
    c.frame(VAL_PANEL);
    let finite = |v: f32| v.is_finite().then_some(v as f64);
    let top = losses
        .iter()
        .filter_map(|p| finite(p.total))
        .fold(0.0f64, f64::max);
    let pick = |f: &dyn Fn(&LossPoint) -> f32| -> Vec<(u64, f64)> {
        losses
            .iter()
            .filter_map(|p| finite(f(p)).map(|v| (p.step, v)))
            .collect()
    };
    c.series(
        LOSS_PANEL,
        steps,
        top,
        &pick(&|p| p.cross_entropy),
        [230, 120, 20],
    );
    c.series(
        LOSS_PANEL,
        steps,
        top,
        &pick(&|p| 3.0 * p.lovasz),
        [30, 160, 60],
    );
    c.series(LOSS_PANEL, steps, top, &pick(&|p| p.total), [20, 40, 150]);
    let miou: Vec<(u64, f64)> = val.iter().map(|v| (v.step, v.miou)).collect();
    let present: Vec<(u64, f64)> = val.iter().map(|v| (v.step, v.miou_present)).collect();
    c.series(VAL_PANEL, steps, 1.0, &present, [140, 40, 170]);
    c.series(VAL_PANEL, steps, 1.0, &miou, [210, 30, 30]);
    (WIDTH, HEIGHT, c.rgb)
}

/// Draws and writes `curves.png` atomically.
pub fn write(path: &Path, losses: &[LossPoint], val: &[ValPoint], steps: u64) -> Result<()> {
    let (w, h, rgb) = draw(losses, val, steps);
    crate::tools::viz::write_png_rgb(path, w, h, &rgb)
}
