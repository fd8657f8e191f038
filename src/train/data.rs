//! The training set: the scans `segment` takes (files, folders, SemanticKITTI sequences), each with
//! its ground truth found as `segment` finds it, projected on the CPU into what a step needs: the
//! network's input tensor, the learning class of every pixel, the cross-entropy's pixel weight
//! (projected mask × range / 100) and the range image (`docs/reference.md` §8).
//!
//! Augmentation is the authors' (`Dataset_semanticKITTI.py`): x and y negated, each with p = ½,
//! before the projection, then every image rolled by a whole number of columns `s` drawn from
//! `[100, W − 100]`, as their `concat([:, s:], [:, :s])` (column `j` takes column `(j + s) mod W`).

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::classes::learning_map;
use crate::error::{Error, Result};
use crate::io::output::{gt_label_for, list_scans, scan_stem};
use crate::io::scan::{read_labels, read_scan, Scan, ScanFormat};
use crate::sensor::Sensor;
use crate::stages::projection::{build_input, project, Projection};
use crate::train::dims::Dims;
use crate::train::network::Batch;
use crate::train::rng::{Purpose, SplitMix64};

/// The roll's distance from either end of the image (`random.randint(100, W − 100)`).
pub const ROLL_MARGIN: usize = 100;
/// The range that gives a pixel cross-entropy weight 1 (`proj_range / 100`).
pub const MASK_RANGE: f32 = 100.0;

/// A scan and its ground truth.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LabelledScan {
    /// The scan.
    pub scan: PathBuf,
    /// Its `.label` file.
    pub labels: PathBuf,
}

/// Every scan named by `inputs` (as `segment` lists them), each with its ground truth
/// (`NAME.label` beside it, or `../labels/NAME.label` beside a `velodyne/` folder), checked before
/// anything runs: a scan without one is an [`Error::NoGroundTruth`], a folder without scans an
/// [`Error::Format`] naming it; every label file is read once (in parallel) and refused, naming it,
/// when it holds ids outside the learning map or, where a format's point count follows from its
/// file size (KITTI and nuScenes `.bin`), another count of labels than the scan has points (other
/// formats are checked as each scan is read).
pub fn find_labelled_scans(
    inputs: &[PathBuf],
    format: Option<ScanFormat>,
) -> Result<Vec<LabelledScan>> {
    if inputs.is_empty() {
        return Err(Error::InvalidSetting("no training data given".into()));
    }
    let mut found = vec![];
    for input in inputs {
        for scan in list_scans(input)? {
            let labels = gt_label_for(&scan).ok_or_else(|| no_ground_truth(&scan))?;
            found.push(LabelledScan { scan, labels });
        }
    }
    found
        .par_iter()
        .try_for_each(|item| check_labels(item, format))?;
    Ok(found)
}

fn no_ground_truth(scan: &Path) -> Error {
    Error::NoGroundTruth {
        scan: scan.to_path_buf(),
        expected: scan.with_file_name(format!("{}.label", scan_stem(scan))),
    }
}

/// Bytes per point of the formats whose point count is their file size over a constant.
fn fixed_point_bytes(scan: &Path, format: Option<ScanFormat>) -> Option<u64> {
    match format.or_else(|| ScanFormat::from_path(scan))? {
        ScanFormat::KittiBin => Some(16),
        ScanFormat::NuScenesBin => Some(20),
        ScanFormat::Pcd | ScanFormat::Ply => None,
    }
}

/// Refuses a label file with ids outside the learning map, or one that cannot have one label per
/// point by the scan's file size.
fn check_labels(item: &LabelledScan, format: Option<ScanFormat>) -> Result<()> {
    let raw = read_labels(&item.labels)?;
    check_known_ids(&raw, &item.labels)?;
    let Some(per_point) = fixed_point_bytes(&item.scan, format) else {
        return Ok(());
    };
    let scan_bytes = std::fs::metadata(&item.scan)
        .map_err(|e| Error::io(&item.scan, e))?
        .len();
    if scan_bytes % per_point != 0 || raw.len() as u64 == scan_bytes / per_point {
        return Ok(()); // A scan of a broken size is refused by its reader, naming it.
    }
    Err(label_count_error(
        &item.labels,
        raw.len() as u64,
        &item.scan,
        (scan_bytes / per_point) as usize,
    ))
}

/// Refuses labels with an id that is not a SemanticKITTI class (a key of `learning_map`): it would
/// silently train as class 0.
fn check_known_ids(raw: &[u32], labels: &Path) -> Result<()> {
    let (unknown, first) = crate::tools::eval::unknown_ids(raw);
    match first {
        None => Ok(()),
        Some((i, v)) => Err(Error::format(
            labels,
            format!(
                "{unknown} of {} labels have ids outside SemanticKITTI's learning map (first: point \
                 {i}, id {}); training would learn them as class 0 (unlabeled)",
                raw.len(),
                v & 0xFFFF
            ),
        )),
    }
}

fn label_count_error(labels: &Path, found: u64, scan: &Path, points: usize) -> Error {
    Error::format(
        labels,
        format!(
            "has {found} labels but {} has {points} points (one label per point is needed to train)",
            scan.display()
        ),
    )
}

/// Reads the ground truth of `scan` and refuses it unless it has one label per point and every id
/// is a SemanticKITTI class (the files may have changed since they were found).
pub fn read_ground_truth(labels: &Path, scan: &Scan) -> Result<Vec<u32>> {
    let raw = read_labels(labels)?;
    if raw.len() != scan.points.len() {
        return Err(label_count_error(
            labels,
            raw.len() as u64,
            &scan.source,
            scan.points.len(),
        ));
    }
    check_known_ids(&raw, labels)?;
    Ok(raw)
}

/// How the scans of a run are augmented.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Augment {
    /// The authors': x and y sign flips (p = ½ each), a roll by `[100, W − 100]` columns.
    Authors,
    /// None: every scan as it is.
    None,
}

/// One scan's draw of the augmentation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Augmentation {
    /// x negated.
    pub flip_x: bool,
    /// y negated.
    pub flip_y: bool,
    /// Columns rolled: column `j` of every image takes column `(j + roll) mod W`.
    pub roll: usize,
    /// The window of columns kept after the roll (all of them when `None`).
    pub window: Option<ColumnWindow>,
}

/// Columns `start..start + width` of every row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ColumnWindow {
    /// The first column kept.
    pub start: usize,
    /// Columns kept.
    pub width: usize,
}

impl ColumnWindow {
    /// A window of `crop` columns at a start drawn from `0..=W − crop` (`crop` ≤ `width`).
    pub fn draw(rng: &mut SplitMix64, width: usize, crop: usize) -> ColumnWindow {
        ColumnWindow {
            start: rng.below((width + 1 - crop) as u64) as usize,
            width: crop,
        }
    }

    /// Keeps the window's columns of every `width`-long row of `v`.
    fn apply<T: Copy>(self, v: &[T], width: usize) -> Vec<T> {
        v.chunks_exact(width)
            .flat_map(|row| &row[self.start..self.start + self.width])
            .copied()
            .collect()
    }
}

impl Augment {
    /// Refuses an image too narrow for the roll's `[100, W − 100]`.
    pub fn check_width(self, width: usize) -> Result<()> {
        if self == Augment::Authors && width < 2 * ROLL_MARGIN {
            return Err(Error::InvalidSetting(format!(
                "--augment authors rolls the image by {ROLL_MARGIN}..=W−{ROLL_MARGIN} columns, which \
                 needs a width of at least {}; the width is {width} (use --augment none)",
                2 * ROLL_MARGIN
            )));
        }
        Ok(())
    }

    /// The draw for one scan: flip x, flip y, then the roll (the order their code draws them).
    pub fn draw(self, rng: &mut SplitMix64, width: usize) -> Augmentation {
        match self {
            Augment::None => Augmentation::default(),
            Augment::Authors => Augmentation {
                flip_x: rng.coin(),
                flip_y: rng.coin(),
                roll: ROLL_MARGIN + rng.below((width + 1 - 2 * ROLL_MARGIN) as u64) as usize,
                window: None,
            },
        }
    }
}

/// Whether each epoch visits the scans in a new random order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shuffle {
    /// A seeded permutation per epoch.
    On,
    /// The order the scans were given (each folder sorted by name).
    Off,
}

/// The order of the `n` scans in `epoch` (0-based): the identity, or a Fisher–Yates permutation
/// drawn from the run's seed and the epoch.
pub fn epoch_order(n: usize, shuffle: Shuffle, seed: u64, epoch: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    if shuffle == Shuffle::On {
        let mut rng = SplitMix64::stream(seed, Purpose::Shuffle, epoch, 0);
        for i in (1..n).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
    }
    order
}

/// One projected, labelled scan: what a step needs of it.
#[derive(Clone, Debug, PartialEq)]
pub struct Example {
    /// The network's input, `[C][H][W]`.
    pub input: Vec<f32>,
    /// Learning class per pixel (0 where no point landed), `[H·W]`.
    pub labels: Vec<u32>,
    /// The cross-entropy's pixel weight: `range / 100` where `proj_idx > 0`, else 0.
    pub mask: Vec<f32>,
    /// The range image (−1 where empty).
    pub range: Vec<f32>,
}

/// Negates x and/or y of every point.
fn flip(scan: &mut Scan, aug: &Augmentation) {
    for p in &mut scan.points {
        if aug.flip_x {
            p[0] = -p[0];
        }
        if aug.flip_y {
            p[1] = -p[1];
        }
    }
}

/// The learning class of every pixel (`proj_idx >= 0`) and its weight (`proj_idx > 0`, the
/// authors' mask, times range / 100).
fn pixel_targets(p: &Projection, raw: &[u32]) -> (Vec<u32>, Vec<f32>) {
    let labels = p
        .idx
        .iter()
        .map(|&i| match i >= 0 {
            true => learning_map((raw[i as usize] & 0xFFFF) as u16),
            false => 0,
        })
        .collect();
    let mask = p
        .idx
        .iter()
        .zip(&p.range)
        .map(|(&i, &r)| if i > 0 { r / MASK_RANGE } else { 0.0 })
        .collect();
    (labels, mask)
}

/// Rolls every `width`-long row of `v` left by `s`: `out[j] = in[(j + s) mod W]`.
fn roll_rows<T: Copy>(v: &mut [T], width: usize, s: usize) {
    if !s.is_multiple_of(width) {
        v.chunks_exact_mut(width)
            .for_each(|row| row.rotate_left(s % width));
    }
}

/// Projects `scan` (flipped first as `aug` says) with its raw ground truth (`raw`, one per point)
/// into an [`Example`], rolled and cut to its column window as `aug` says.
pub fn example_from_scan(
    mut scan: Scan,
    raw: &[u32],
    sensor: &Sensor,
    normals: bool,
    aug: &Augmentation,
) -> Result<Example> {
    flip(&mut scan, aug);
    let p = project(&scan, sensor)?;
    let (mut labels, mut mask) = pixel_targets(&p, raw);
    let mut input = build_input(&p, sensor, normals).data;
    let mut range = p.range;
    let w = sensor.width as usize;
    roll_rows(&mut input, w, aug.roll);
    roll_rows(&mut labels, w, aug.roll);
    roll_rows(&mut mask, w, aug.roll);
    roll_rows(&mut range, w, aug.roll);
    let example = Example {
        input,
        labels,
        mask,
        range,
    };
    Ok(match aug.window {
        Some(window) => example.cut(window, w),
        None => example,
    })
}

impl Example {
    /// The example's columns of `window` (its images `width` wide).
    fn cut(&self, window: ColumnWindow, width: usize) -> Example {
        Example {
            input: window.apply(&self.input, width),
            labels: window.apply(&self.labels, width),
            mask: window.apply(&self.mask, width),
            range: window.apply(&self.range, width),
        }
    }
}

/// The scans of a run and how they are read and projected.
#[derive(Clone, Debug)]
pub struct DataSet {
    /// The scans, in the order given.
    pub items: Vec<LabelledScan>,
    /// The projection's sensor.
    pub sensor: Sensor,
    /// Whether the input has the normals (the model's input channels say).
    pub normals: bool,
    /// The scan format, when not taken from the file names.
    pub format: Option<ScanFormat>,
}

/// A batch of examples, stacked: `[B][C][H][W]` input, `[B·H·W]` labels and mask.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainBatch {
    /// The input.
    pub input: Vec<f32>,
    /// Its shape.
    pub dims: Dims,
    /// Learning class per pixel.
    pub labels: Vec<u32>,
    /// Cross-entropy weight per pixel.
    pub mask: Vec<f32>,
    /// The scans, in batch order (for messages).
    pub scans: Vec<PathBuf>,
}

impl TrainBatch {
    /// The batch as the network's loss takes it.
    pub fn as_batch(&self) -> Batch<'_, f32> {
        Batch {
            input: &self.input,
            dims: self.dims,
            labels: &self.labels,
            mask: &self.mask,
        }
    }
}

impl DataSet {
    /// Scan `i` projected with augmentation `aug`.
    pub fn example(&self, i: usize, aug: &Augmentation) -> Result<Example> {
        let item = &self.items[i];
        let scan = read_scan(&item.scan, self.format)?;
        let raw = read_ground_truth(&item.labels, &scan)?;
        example_from_scan(scan, &raw, &self.sensor, self.normals, aug)
    }

    /// The batch of scans `indices`, each with its augmentation (read and projected in parallel).
    pub fn batch(&self, indices: &[usize], augs: &[Augmentation]) -> Result<TrainBatch> {
        let examples: Vec<Example> = indices
            .par_iter()
            .zip(augs)
            .map(|(&i, aug)| self.example(i, aug))
            .collect::<Result<_>>()?;
        let h = self.sensor.height as usize;
        let w = augs
            .first()
            .and_then(|a| a.window)
            .map_or(self.sensor.width as usize, |c| c.width);
        let channels = crate::stages::projection::input_channels(self.normals);
        let dims = Dims::new(examples.len(), channels, h, w);
        let mut b = TrainBatch {
            input: Vec::with_capacity(dims.len()),
            dims,
            labels: Vec::with_capacity(dims.pixels()),
            mask: Vec::with_capacity(dims.pixels()),
            scans: indices
                .iter()
                .map(|&i| self.items[i].scan.clone())
                .collect(),
        };
        for e in examples {
            b.input.extend(e.input);
            b.labels.extend(e.labels);
            b.mask.extend(e.mask);
        }
        Ok(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roll_moves_column_s_to_the_front() {
        let mut v: Vec<u32> = (0..10).collect();
        roll_rows(&mut v, 5, 2);
        assert_eq!(v, [2, 3, 4, 0, 1, 7, 8, 9, 5, 6]);
    }

    #[test]
    fn the_roll_spans_both_ends_of_its_range() {
        let mut rolls = std::collections::BTreeSet::new();
        for k in 0..4000 {
            let mut rng = SplitMix64::stream(3, Purpose::Augment, 0, k);
            rolls.insert(Augment::Authors.draw(&mut rng, 203).roll);
        }
        assert_eq!(rolls.first(), Some(&100));
        assert_eq!(rolls.last(), Some(&103));
        assert_eq!(rolls.len(), 4);
    }

    #[test]
    fn a_window_keeps_its_columns_of_every_row_of_every_image() {
        // Two channels of 2×4 images: values 0..16 row-major; the window is columns 1 and 2.
        let e = Example {
            input: (0..16).map(|v| v as f32).collect(),
            labels: (0..8).collect(),
            mask: (0..8).map(|v| v as f32 * 0.5).collect(),
            range: (0..8).map(|v| -(v as f32)).collect(),
        };
        let cut = e.cut(ColumnWindow { start: 1, width: 2 }, 4);
        let input: Vec<f32> = [1, 2, 5, 6, 9, 10, 13, 14].map(|v| v as f32).to_vec();
        assert_eq!(cut.input, input);
        assert_eq!(cut.labels, [1, 2, 5, 6]);
        assert_eq!(cut.mask, [0.5, 1.0, 2.5, 3.0]);
        assert_eq!(cut.range, [-1.0, -2.0, -5.0, -6.0]);
    }

    #[test]
    fn window_starts_span_the_whole_image() {
        let mut starts = std::collections::BTreeSet::new();
        for k in 0..4000 {
            let mut rng = SplitMix64::stream(3, Purpose::Augment, 0, k);
            starts.insert(ColumnWindow::draw(&mut rng, 10, 7).start);
        }
        assert_eq!(starts.into_iter().collect::<Vec<_>>(), [0, 1, 2, 3]);
    }

    #[test]
    fn shuffled_orders_are_permutations_that_change_with_the_epoch() {
        let a = epoch_order(50, Shuffle::On, 1, 0);
        let b = epoch_order(50, Shuffle::On, 1, 1);
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>());
        assert_ne!(a, b);
        assert_eq!(a, epoch_order(50, Shuffle::On, 1, 0));
        assert_eq!(
            epoch_order(5, Shuffle::Off, 1, 3),
            (0..5).collect::<Vec<_>>()
        );
    }
}
