//! Evaluation with the semantic-kitti-api protocol (`docs/reference.md` §7; `evaluate_semantics.py` and
//! `auxiliary/np_ioueval.py`), reproduced exactly:
//!
//! * ground truth and predictions are read as 32-bit integers, masked to the low 16 bits and mapped
//!   through `learning_map` (so predictions may be in original ids, as fidnet writes them);
//! * one 20×20 confusion matrix (rows = prediction, columns = ground truth) is accumulated over all
//!   points of all scans — no per-scan averaging;
//! * the column of the ignored class 0 is zeroed before the statistics: points whose ground truth is 0
//!   do not count at all, while a prediction of 0 on a labelled point stays a false negative of its
//!   ground-truth class;
//! * IoU_c = TP/(TP+FP+FN+1e-15), mIoU = mean over classes 1–19 (a class absent from both sides counts
//!   0), accuracy = ΣTP / (ΣTP+ΣFP over classes 1–19 + 1e-15).
//!
//! Beside the API's mIoU the mean over the classes actually present (in ground truth or in predictions
//! on labelled points) is given, because on a single scan or a short sequence the absent classes
//! dominate the API's figure. Optional distance bins split the same statistics by point range.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::classes::{learning_map, NAMES, NUM_CLASSES};
use crate::error::{Error, Result};
use crate::io::scan::{read_labels, read_scan};

/// The ignored learning class (`learning_ignore` of `semantic-kitti.yaml`: only 0, "unlabeled").
pub const IGNORED_CLASS: usize = 0;

/// The API's epsilon in the IoU and accuracy denominators.
pub const EPSILON: f64 = 1e-15;

/// Lower edges of the distance bins in metres: 0–10, 10–20, 20–30, 30–40, 40–50 and > 50 m.
pub const DISTANCE_BIN_EDGES: [f32; 6] = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0];

/// Number of distance bins ([`DISTANCE_BIN_EDGES`]).
pub const NUM_DISTANCE_BINS: usize = DISTANCE_BIN_EDGES.len();

/// The learning class (0–19) of a raw label or prediction value, as the API computes it:
/// `learning_map[value & 0xFFFF]` (unknown ids map to 0).
#[inline]
pub fn learning_class(raw: u32) -> u32 {
    learning_map((raw & 0xFFFF) as u16)
}

/// Original ids that `learning_map` lists and maps to class 0 (unlabeled, outlier, other-structure,
/// other-object); any other id that maps to 0 is not a SemanticKITTI class.
pub const IDS_MAPPED_TO_UNLABELED: [u16; 4] = [0, 1, 52, 99];

/// Whether the semantic id of a `.label` value (its low 16 bits) is a key of `learning_map`.
pub fn is_known_id(raw: u32) -> bool {
    let id = (raw & 0xFFFF) as u16;
    learning_map(id) != 0 || IDS_MAPPED_TO_UNLABELED.contains(&id)
}

/// What evaluation does with ids that are not SemanticKITTI classes (see [`is_known_id`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum UnknownIds {
    /// Refuse the file, naming it, the count and the first such point (the default).
    #[default]
    Error,
    /// Score them as the API does (class 0, unlabeled) and report their count.
    Warn,
}

impl std::str::FromStr for UnknownIds {
    type Err = Error;
    fn from_str(s: &str) -> Result<UnknownIds> {
        match s.to_ascii_lowercase().as_str() {
            "error" => Ok(UnknownIds::Error),
            "warn" => Ok(UnknownIds::Warn),
            other => Err(Error::InvalidSetting(format!(
                "unknown ids policy '{other}' (known: error, warn)"
            ))),
        }
    }
}

/// Labels whose ids are not SemanticKITTI classes: how many, and the first (point index, value).
pub fn unknown_ids(labels: &[u32]) -> (u64, Option<(usize, u32)>) {
    let mut n = 0;
    let mut first = None;
    for (i, &v) in labels.iter().enumerate() {
        if !is_known_id(v) {
            n += 1;
            first.get_or_insert((i, v));
        }
    }
    (n, first)
}

/// Applies `policy` to the labels of `what` (a file, or an array's name): an error under
/// [`UnknownIds::Error`] when some ids are unknown, else their count.
pub fn check_ids(labels: &[u32], what: &Path, policy: UnknownIds) -> Result<u64> {
    let (n, first) = unknown_ids(labels);
    match (policy, first) {
        (UnknownIds::Error, Some((i, v))) => Err(Error::format(
            what,
            format!(
                "{n} of {} labels have ids that are not SemanticKITTI classes (first: point {i}, \
                 value {v}, id {}); the API would score them as class 0 (unlabeled); \
                 --unknown-ids warn (unknown_ids=\"warn\" in Python) scores them so and counts them",
                labels.len(),
                v & 0xFFFF
            ),
        )),
        _ => Ok(n),
    }
}

/// The distance bin of a point range in metres (see [`DISTANCE_BIN_EDGES`]); `None` for a range that
/// is not finite (such a point is left out of the bins, not out of the overall matrix).
pub fn distance_bin(range: f32) -> Option<usize> {
    if !range.is_finite() {
        return None;
    }
    Some(
        DISTANCE_BIN_EDGES
            .iter()
            .rposition(|&lo| range >= lo)
            .unwrap_or(0),
    )
}

/// A human-readable name of distance bin `bin`, e.g. `"10-20 m"` or `">50 m"`.
pub fn distance_bin_name(bin: usize) -> String {
    let lo = DISTANCE_BIN_EDGES[bin];
    match DISTANCE_BIN_EDGES.get(bin + 1) {
        Some(hi) => format!("{lo}-{hi} m"),
        None => format!(">{lo} m"),
    }
}

/// The API's 20×20 confusion matrix: `counts[prediction][ground_truth]` over learning classes.
///
/// The raw counts are kept as accumulated (including ground truth 0); the ignored column is zeroed only
/// when the statistics are computed, exactly as `getStats` does.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Confusion {
    counts: [[u64; NUM_CLASSES]; NUM_CLASSES],
}

impl Default for Confusion {
    fn default() -> Self {
        Self::new()
    }
}

impl Confusion {
    /// An empty matrix.
    pub fn new() -> Self {
        Confusion {
            counts: [[0; NUM_CLASSES]; NUM_CLASSES],
        }
    }

    /// Adds one scan given as raw `.label` values (ground truth) and raw predictions: both are masked
    /// to the low 16 bits and mapped through `learning_map`. Different lengths are an error (nothing is
    /// added then).
    pub fn add(&mut self, gt: &[u32], pred: &[u32]) -> Result<()> {
        check_lengths(gt.len(), pred.len())?;
        for (&g, &p) in gt.iter().zip(pred) {
            self.counts[learning_class(p) as usize][learning_class(g) as usize] += 1;
        }
        Ok(())
    }

    /// Adds one scan given directly as learning classes 0–19 (no masking or mapping). Different
    /// lengths or a class above 19 are an error (nothing is added then).
    pub fn add_classes(&mut self, gt: &[u32], pred: &[u32]) -> Result<()> {
        check_lengths(gt.len(), pred.len())?;
        if let Some(bad) = gt.iter().chain(pred).find(|&&c| c as usize >= NUM_CLASSES) {
            return Err(Error::InvalidSetting(format!(
                "learning class {bad} is out of range 0..{}",
                NUM_CLASSES - 1
            )));
        }
        for (&g, &p) in gt.iter().zip(pred) {
            self.counts[p as usize][g as usize] += 1;
        }
        Ok(())
    }

    /// Adds one point of learning class `gt` predicted as `pred` (both must be below 20).
    #[inline]
    pub fn add_one(&mut self, gt: u32, pred: u32) {
        self.counts[pred as usize][gt as usize] += 1;
    }

    /// Adds another matrix (e.g. one per scan accumulated in parallel).
    pub fn merge(&mut self, other: &Confusion) {
        for (row, orow) in self.counts.iter_mut().zip(&other.counts) {
            for (c, o) in row.iter_mut().zip(orow) {
                *c += o;
            }
        }
    }

    /// The raw matrix, `[prediction][ground_truth]`, before the ignored column is zeroed.
    pub fn matrix(&self) -> &[[u64; NUM_CLASSES]; NUM_CLASSES] {
        &self.counts
    }

    /// `getStats`: per-class (TP, FP, FN) after zeroing the column of the ignored class.
    pub fn stats(&self) -> ([u64; NUM_CLASSES], [u64; NUM_CLASSES], [u64; NUM_CLASSES]) {
        let mut conf = self.counts;
        for row in conf.iter_mut() {
            row[IGNORED_CLASS] = 0;
        }
        let mut tp = [0u64; NUM_CLASSES];
        let mut fp = [0u64; NUM_CLASSES];
        let mut fne = [0u64; NUM_CLASSES];
        for c in 0..NUM_CLASSES {
            tp[c] = conf[c][c];
            fp[c] = conf[c].iter().sum::<u64>() - tp[c];
            fne[c] = conf.iter().map(|row| row[c]).sum::<u64>() - tp[c];
        }
        (tp, fp, fne)
    }

    /// Points that count (ground truth other than 0), whatever was predicted.
    pub fn labelled_points(&self) -> u64 {
        self.counts
            .iter()
            .flat_map(|row| row.iter().enumerate())
            .filter(|(g, _)| *g != IGNORED_CLASS)
            .map(|(_, n)| n)
            .sum()
    }

    /// IoU of every class, TP/(TP+FP+FN+1e-15) (entry 0, the ignored class, is always 0).
    pub fn iou(&self) -> [f64; NUM_CLASSES] {
        let (tp, fp, fne) = self.stats();
        std::array::from_fn(|c| {
            tp[c] as f64 / (tp[c] as f64 + fp[c] as f64 + fne[c] as f64 + EPSILON)
        })
    }

    /// The API's mIoU: mean IoU over classes 1–19, a class absent from both sides counting 0.
    pub fn miou(&self) -> f64 {
        let iou = self.iou();
        let included: Vec<f64> = (0..NUM_CLASSES)
            .filter(|&c| c != IGNORED_CLASS)
            .map(|c| iou[c])
            .collect();
        included.iter().sum::<f64>() / included.len() as f64
    }

    /// Which classes 1–19 are present: TP+FP+FN > 0, i.e. in the ground truth or predicted on a
    /// labelled point (predictions on points with ground truth 0 do not count, as in the API).
    pub fn present(&self) -> [bool; NUM_CLASSES] {
        let (tp, fp, fne) = self.stats();
        std::array::from_fn(|c| c != IGNORED_CLASS && tp[c] + fp[c] + fne[c] > 0)
    }

    /// Mean IoU over the [present](Confusion::present) classes only (0 when none is present).
    pub fn miou_present(&self) -> f64 {
        let iou = self.iou();
        let present = self.present();
        let n = present.iter().filter(|&&p| p).count();
        if n == 0 {
            return 0.0;
        }
        (0..NUM_CLASSES)
            .filter(|&c| present[c])
            .map(|c| iou[c])
            .sum::<f64>()
            / n as f64
    }

    /// The API's accuracy: ΣTP / (ΣTP + ΣFP over classes 1–19 + 1e-15). A prediction of 0 on a
    /// labelled point is an FP of class 0, which is not included, so it leaves the denominator too.
    pub fn accuracy(&self) -> f64 {
        let (tp, fp, _) = self.stats();
        let total_tp: u64 = tp.iter().sum();
        let total: u64 = (0..NUM_CLASSES)
            .filter(|&c| c != IGNORED_CLASS)
            .map(|c| tp[c] + fp[c])
            .sum();
        total_tp as f64 / (total as f64 + EPSILON)
    }

    /// A text table: one line per class 1–19 (IoU, TP, FP, FN), then mIoU, the mean over present classes
    /// and accuracy.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let (tp, fp, fne) = self.stats();
        let iou = self.iou();
        let present = self.present();
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:>2}  {:<14} {:>7}  {:>12} {:>12} {:>12}",
            "#", "class", "IoU %", "TP", "FP", "FN"
        );
        for c in 1..NUM_CLASSES {
            let mark = if present[c] { "" } else { "  (absent)" };
            let _ = writeln!(
                s,
                "{c:>2}  {:<14} {:>7.2}  {:>12} {:>12} {:>12}{mark}",
                NAMES[c],
                100.0 * iou[c],
                tp[c],
                fp[c],
                fne[c]
            );
        }
        let n_present = present.iter().filter(|&&p| p).count();
        let _ = writeln!(
            s,
            "mIoU {:.2} % (API: mean over 19 classes, absent = 0)   mean over {n_present} present \
             classes {:.2} %   accuracy {:.2} %   labelled points {}",
            100.0 * self.miou(),
            100.0 * self.miou_present(),
            100.0 * self.accuracy(),
            self.labelled_points()
        );
        s
    }

    /// The statistics as a JSON object: `miou`, `miou_present`, `present_classes`, `accuracy`,
    /// `labelled_points`, `iou` (class name → IoU for classes 1–19), `tp`/`fp`/`fn` (arrays of 20) and
    /// `confusion` (20 rows = prediction, 20 columns = ground truth, raw counts). Numbers keep every
    /// digit (shortest round-trip form); a non-finite one, which JSON lacks, is `null`.
    pub fn to_json(&self) -> String {
        to_json_text(&self.json())
    }

    fn json(&self) -> ConfusionJson {
        let (tp, fp, fne) = self.stats();
        ConfusionJson {
            miou: self.miou(),
            miou_present: self.miou_present(),
            present_classes: self.present().iter().filter(|&&p| p).count(),
            accuracy: self.accuracy(),
            labelled_points: self.labelled_points(),
            iou: ClassIou(self.iou()),
            tp,
            fp,
            fn_: fne,
            confusion: self.counts,
        }
    }
}

/// [`Confusion::to_json`]'s object.
#[derive(Serialize)]
struct ConfusionJson {
    miou: f64,
    miou_present: f64,
    present_classes: usize,
    accuracy: f64,
    labelled_points: u64,
    iou: ClassIou,
    tp: [u64; NUM_CLASSES],
    fp: [u64; NUM_CLASSES],
    #[serde(rename = "fn")]
    fn_: [u64; NUM_CLASSES],
    confusion: [[u64; NUM_CLASSES]; NUM_CLASSES],
}

/// IoU by class name, classes 1–19 in class order (a map, not a struct: the names are data).
struct ClassIou([f64; NUM_CLASSES]);

impl Serialize for ClassIou {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(NUM_CLASSES - 1))?;
        for (name, iou) in NAMES.iter().zip(&self.0).skip(1) {
            m.serialize_entry(name, iou)?;
        }
        m.end()
    }
}

/// [`EvalReport::to_json`]'s object.
#[derive(Serialize)]
struct ReportJson {
    scans: usize,
    overall: ConfusionJson,
    distance_bins: Option<Vec<BinJson>>,
    unbinned_points: u64,
    unmatched_predictions: Vec<String>,
    unknown_ids: UnknownIdsJson,
}

/// One distance bin of [`ReportJson`].
#[derive(Serialize)]
struct BinJson {
    min_m: f64,
    /// `None` (null) for the open last bin.
    max_m: Option<f64>,
    points: u64,
    miou: f64,
    miou_present: f64,
    iou: ClassIou,
}

#[derive(Serialize)]
struct UnknownIdsJson {
    gt: u64,
    pred: u64,
}

/// Pretty-printed JSON of one of this file's report structs; their fields are numbers, strings,
/// arrays and maps with string keys, which serde_json always serialises.
fn to_json_text<T: Serialize>(v: &T) -> String {
    serde_json::to_string_pretty(v).expect("a report of numbers and strings serialises")
}

fn check_lengths(gt: usize, pred: usize) -> Result<()> {
    if gt != pred {
        return Err(Error::InvalidSetting(format!(
            "ground truth has {gt} labels but the prediction has {pred}"
        )));
    }
    Ok(())
}

/// One evaluated pair of files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EvalPair {
    /// The ground-truth `.label` file.
    pub gt: PathBuf,
    /// The prediction `.label` file.
    pub pred: PathBuf,
    /// The scan, when distance bins were asked for.
    pub scan: Option<PathBuf>,
}

/// What [`evaluate`] found.
#[derive(Clone, Debug)]
pub struct EvalReport {
    /// The matrix over all points of all pairs.
    pub confusion: Confusion,
    /// One matrix per distance bin ([`DISTANCE_BIN_EDGES`]) when scans were given.
    pub bins: Option<Vec<Confusion>>,
    /// Points of the bins' scans whose range is not finite (in [`EvalReport::confusion`], in no bin).
    pub unbinned_points: u64,
    /// The pairs, in evaluation order.
    pub pairs: Vec<EvalPair>,
    /// Prediction files with no ground truth (not evaluated; the API would refuse to run).
    pub unmatched_predictions: Vec<PathBuf>,
    /// Ground-truth and prediction labels whose ids are not SemanticKITTI classes (scored as class
    /// 0 under [`UnknownIds::Warn`]; under [`UnknownIds::Error`] they are an error).
    pub unknown_ids: (u64, u64),
}

impl EvalReport {
    /// Number of evaluated scans.
    pub fn scans(&self) -> usize {
        self.pairs.len()
    }

    /// The overall table, then (when scans were given) IoU per class and distance bin.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = format!("scans evaluated: {}\n", self.scans());
        if !self.unmatched_predictions.is_empty() {
            let _ = writeln!(
                s,
                "warning: {} prediction file(s) have no ground truth and were not evaluated (first: {})",
                self.unmatched_predictions.len(),
                self.unmatched_predictions[0].display()
            );
        }
        let (ug, up) = self.unknown_ids;
        if ug + up > 0 {
            let _ = writeln!(
                s,
                "warning: {ug} ground-truth and {up} predicted label(s) have ids that are not \
                 SemanticKITTI classes; they were scored as class 0 (unlabeled)"
            );
        }
        s.push_str(&self.confusion.table());
        if let Some(bins) = &self.bins {
            let _ = write!(s, "\nIoU % by distance\n{:>2}  {:<14}", "#", "class");
            for b in 0..bins.len() {
                let _ = write!(s, " {:>9}", distance_bin_name(b));
            }
            s.push('\n');
            let ious: Vec<[f64; NUM_CLASSES]> = bins.iter().map(Confusion::iou).collect();
            let present: Vec<[bool; NUM_CLASSES]> = bins.iter().map(Confusion::present).collect();
            for c in 1..NUM_CLASSES {
                let _ = write!(s, "{c:>2}  {:<14}", NAMES[c]);
                for (iou, p) in ious.iter().zip(&present) {
                    if p[c] {
                        let _ = write!(s, " {:>9.2}", 100.0 * iou[c]);
                    } else {
                        let _ = write!(s, " {:>9}", "-");
                    }
                }
                s.push('\n');
            }
            type Row = (&'static str, fn(&Confusion) -> String);
            let rows: [Row; 3] = [
                ("mIoU (API)", |b| format!("{:.2}", 100.0 * b.miou())),
                ("mIoU present", |b| {
                    format!("{:.2}", 100.0 * b.miou_present())
                }),
                ("points", |b| b.labelled_points().to_string()),
            ];
            for (name, f) in rows {
                let _ = write!(s, "    {name:<14}");
                for b in bins {
                    let _ = write!(s, " {:>9}", f(b));
                }
                s.push('\n');
            }
            if self.unbinned_points > 0 {
                let _ = writeln!(
                    s,
                    "{} point(s) with a non-finite range are in no bin",
                    self.unbinned_points
                );
            }
        }
        s
    }

    /// The report as JSON: `scans`, `overall` (see [`Confusion::to_json`]), `distance_bins` (null or a
    /// list of `{min_m, max_m (null = open), points, miou, miou_present, iou}`), `unbinned_points`,
    /// `unmatched_predictions` (paths, lossily as UTF-8) and `unknown_ids` (`{gt, pred}`).
    pub fn to_json(&self) -> String {
        let distance_bins = self.bins.as_ref().map(|bins| {
            bins.iter()
                .enumerate()
                .map(|(b, conf)| BinJson {
                    min_m: DISTANCE_BIN_EDGES[b] as f64,
                    max_m: DISTANCE_BIN_EDGES.get(b + 1).map(|m| *m as f64),
                    points: conf.labelled_points(),
                    miou: conf.miou(),
                    miou_present: conf.miou_present(),
                    iou: ClassIou(conf.iou()),
                })
                .collect()
        });
        to_json_text(&ReportJson {
            scans: self.scans(),
            overall: self.confusion.json(),
            distance_bins,
            unbinned_points: self.unbinned_points,
            unmatched_predictions: self
                .unmatched_predictions
                .iter()
                .map(|p| p.to_string_lossy().into_owned())
                .collect(),
            unknown_ids: UnknownIdsJson {
                gt: self.unknown_ids.0,
                pred: self.unknown_ids.1,
            },
        })
    }
}

/// Scan extensions tried when looking for the scan of a label file, in order.
const SCAN_EXTENSIONS: [&str; 4] = [".bin", ".pcd.bin", ".pcd", ".ply"];

/// Evaluates predictions against ground truth with the API's protocol.
///
/// `gt` and `pred` are either two `.label` files, or two folders whose `.label` files are paired by
/// name. A folder may be the label folder itself, a SemanticKITTI sequence folder (`…/sequences/08`,
/// whose `labels/` resp. `predictions/` is used), or a dataset root holding `sequences/` (every
/// sequence that has ground truth is evaluated; predictions are looked up in the same sequence).
/// Every ground-truth file needs its prediction (a missing one is an error naming it); predictions
/// without ground truth are listed in [`EvalReport::unmatched_predictions`].
///
/// `scans`, when given, enables the distance bins: a scan file (with two files), or a folder laid out
/// like `gt` (the scan folder itself, a sequence folder with `velodyne/`, or a root with `sequences/`),
/// where `NAME.bin` (or `.pcd.bin`, `.pcd`, `.ply`) is the scan of `NAME.label`.
///
/// A label and prediction (or scan and label) of different point counts are an error naming both files.
///
/// Ids that are not SemanticKITTI classes are an error naming the file (see [`evaluate_with`]).
pub fn evaluate(gt: &Path, pred: &Path, scans: Option<&Path>) -> Result<EvalReport> {
    evaluate_with(gt, pred, scans, UnknownIds::Error)
}

/// [`evaluate`] with a choice of what ids outside `learning_map` do ([`UnknownIds`]).
pub fn evaluate_with(
    gt: &Path,
    pred: &Path,
    scans: Option<&Path>,
    unknown: UnknownIds,
) -> Result<EvalReport> {
    let (pairs, unmatched_predictions) = pair_files(gt, pred, scans)?;
    let with_bins = scans.is_some();
    let mut confusion = Confusion::new();
    let mut bins = vec![Confusion::new(); NUM_DISTANCE_BINS];
    let mut unbinned_points = 0u64;
    let mut unknown_ids = (0, 0);
    // Files are read in parallel, a chunk at a time, and merged in order so that the first error in
    // evaluation order is the one reported (integer counts make the order irrelevant otherwise).
    for chunk in pairs.chunks(64) {
        let results: Vec<Result<PairResult>> = chunk
            .par_iter()
            .map(|p| evaluate_pair(p, unknown))
            .collect();
        for r in results {
            let r = r?;
            unknown_ids.0 += r.unknown.0;
            unknown_ids.1 += r.unknown.1;
            confusion.merge(&r.confusion);
            if let Some(b) = &r.bins {
                for (acc, one) in bins.iter_mut().zip(b) {
                    acc.merge(one);
                }
            }
            unbinned_points += r.unbinned;
        }
    }
    Ok(EvalReport {
        confusion,
        bins: with_bins.then_some(bins),
        unbinned_points,
        pairs,
        unmatched_predictions,
        unknown_ids,
    })
}

struct PairResult {
    confusion: Confusion,
    bins: Option<Vec<Confusion>>,
    unbinned: u64,
    /// Unknown ids in the ground truth and the predictions.
    unknown: (u64, u64),
}

fn evaluate_pair(pair: &EvalPair, policy: UnknownIds) -> Result<PairResult> {
    let gt = read_labels(&pair.gt)?;
    let pred = read_labels(&pair.pred)?;
    let unknown = (
        check_ids(&gt, &pair.gt, policy)?,
        check_ids(&pred, &pair.pred, policy)?,
    );
    if gt.len() != pred.len() {
        return Err(Error::format(
            &pair.pred,
            format!(
                "{} predictions, but the ground truth {} has {} labels",
                pred.len(),
                pair.gt.display(),
                gt.len()
            ),
        ));
    }
    let mut confusion = Confusion::new();
    confusion.add(&gt, &pred)?;
    let mut result = PairResult {
        confusion,
        bins: None,
        unbinned: 0,
        unknown,
    };
    if let Some(scan_path) = &pair.scan {
        let scan = read_scan(scan_path, None)?;
        if scan.points.len() != gt.len() {
            return Err(Error::format(
                &pair.gt,
                format!(
                    "{} labels, but the scan {} has {} points",
                    gt.len(),
                    scan_path.display(),
                    scan.points.len()
                ),
            ));
        }
        let mut bins = vec![Confusion::new(); NUM_DISTANCE_BINS];
        for ((p, &g), &q) in scan.points.iter().zip(&gt).zip(&pred) {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            match distance_bin(r) {
                Some(b) => bins[b].add_one(learning_class(g), learning_class(q)),
                None => result.unbinned += 1,
            }
        }
        result.bins = Some(bins);
    }
    Ok(result)
}

/// Pairs ground-truth, prediction and scan files (see [`evaluate`]).
fn pair_files(
    gt: &Path,
    pred: &Path,
    scans: Option<&Path>,
) -> Result<(Vec<EvalPair>, Vec<PathBuf>)> {
    let meta = |p: &Path| std::fs::metadata(p).map_err(|e| Error::io(p, e));
    let (gt_meta, pred_meta) = (meta(gt)?, meta(pred)?);
    if gt_meta.is_file() && pred_meta.is_file() {
        let scan = match scans {
            None => None,
            Some(s) if s.is_dir() => Some(find_scan(s, &label_stem(gt), gt)?),
            Some(s) => Some(s.to_path_buf()),
        };
        let pair = EvalPair {
            gt: gt.to_path_buf(),
            pred: pred.to_path_buf(),
            scan,
        };
        return Ok((vec![pair], Vec::new()));
    }
    if !(gt_meta.is_dir() && pred_meta.is_dir()) {
        return Err(Error::InvalidSetting(format!(
            "give two .label files or two folders (ground truth {}, predictions {})",
            gt.display(),
            pred.display()
        )));
    }
    if let Some(s) = scans {
        if !s.is_dir() {
            return Err(Error::InvalidSetting(format!(
                "with folders of labels, the scans must be a folder too (got {})",
                s.display()
            )));
        }
    }

    // Dataset roots: walk the sequences of the ground truth.
    let gt_seqs = gt.join("sequences");
    if gt_seqs.is_dir() {
        let pred_seqs = pred.join("sequences");
        let pred_root = if pred_seqs.is_dir() {
            pred_seqs
        } else {
            pred.to_path_buf()
        };
        let scan_root = scans.map(|s| {
            let q = s.join("sequences");
            if q.is_dir() {
                q
            } else {
                s.to_path_buf()
            }
        });
        let mut pairs = Vec::new();
        let mut unmatched = Vec::new();
        for seq in sorted_entries(&gt_seqs)?.into_iter().filter(|p| p.is_dir()) {
            let name = seq.file_name().unwrap_or_default().to_os_string();
            let gt_dir = seq.join("labels");
            if !gt_dir.is_dir() {
                continue;
            }
            let pred_dir = sub_dir(&pred_root.join(&name), "predictions");
            let scan_dir = scan_root
                .as_ref()
                .map(|r| sub_dir(&r.join(&name), "velodyne"));
            let (p, u) = pair_dirs(&gt_dir, &pred_dir, scan_dir.as_deref())?;
            pairs.extend(p);
            unmatched.extend(u);
        }
        if pairs.is_empty() {
            return Err(Error::format(
                gt,
                "no sequences/SS/labels/*.label files found",
            ));
        }
        return Ok((pairs, unmatched));
    }

    let gt_dir = sub_dir(gt, "labels");
    let pred_dir = sub_dir(pred, "predictions");
    let scan_dir = scans.map(|s| sub_dir(s, "velodyne"));
    let (pairs, unmatched) = pair_dirs(&gt_dir, &pred_dir, scan_dir.as_deref())?;
    if pairs.is_empty() {
        return Err(Error::format(&gt_dir, "no .label files found"));
    }
    Ok((pairs, unmatched))
}

/// `dir/sub` when that is a folder (a sequence folder), else `dir` itself.
fn sub_dir(dir: &Path, sub: &str) -> PathBuf {
    let d = dir.join(sub);
    if d.is_dir() {
        d
    } else {
        dir.to_path_buf()
    }
}

fn pair_dirs(
    gt_dir: &Path,
    pred_dir: &Path,
    scan_dir: Option<&Path>,
) -> Result<(Vec<EvalPair>, Vec<PathBuf>)> {
    let gts = label_files(gt_dir)?;
    let preds = if pred_dir.is_dir() {
        label_files(pred_dir)?
    } else {
        Vec::new()
    };
    let mut pairs = Vec::with_capacity(gts.len());
    for g in &gts {
        let name = g.file_name().unwrap_or_default();
        let p = pred_dir.join(name);
        if !p.is_file() {
            return Err(Error::format(
                g,
                format!(
                    "no prediction for this ground truth (expected {})",
                    p.display()
                ),
            ));
        }
        let scan = match scan_dir {
            Some(d) => Some(find_scan(d, &label_stem(g), g)?),
            None => None,
        };
        pairs.push(EvalPair {
            gt: g.clone(),
            pred: p,
            scan,
        });
    }
    let unmatched = preds
        .into_iter()
        .filter(|p| !gt_dir.join(p.file_name().unwrap_or_default()).is_file())
        .collect();
    Ok((pairs, unmatched))
}

/// The `.label` files of a folder, sorted by name (hidden files, e.g. temporaries, are skipped).
fn label_files(dir: &Path) -> Result<Vec<PathBuf>> {
    Ok(sorted_entries(dir)?
        .into_iter()
        .filter(|p| {
            let name = p.file_name().unwrap_or_default().to_string_lossy();
            !name.starts_with('.') && name.ends_with(".label") && p.is_file()
        })
        .collect())
}

fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .map(|e| e.map(|e| e.path()).map_err(|e| Error::io(dir, e)))
        .collect::<Result<_>>()?;
    v.sort();
    Ok(v)
}

fn label_stem(label: &Path) -> String {
    let name = label
        .file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned();
    name.strip_suffix(".label")
        .map(str::to_owned)
        .unwrap_or(name)
}

fn find_scan(dir: &Path, stem: &str, label: &Path) -> Result<PathBuf> {
    SCAN_EXTENSIONS
        .iter()
        .map(|ext| dir.join(format!("{stem}{ext}")))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            Error::format(
                label,
                format!(
                    "no scan {stem}{{{}}} in {} for the distance bins",
                    SCAN_EXTENSIONS.join(","),
                    dir.display()
                ),
            )
        })
}
