//! A run's two tables: `log.csv`, one row per step (`step,epoch,loss,ce,lovasz,lr,seconds`: the
//! loss terms of the step's forward, before its update; the rate it stepped with; seconds of
//! training so far), and `val.csv`, one row per validation (the API's mIoU, the mean over the
//! present classes, accuracy and the IoU of classes 1–19, all 0–1). Rows are appended as they come
//! and synced before every checkpoint; a resumed run keeps the rows up to its checkpoint's step
//! (a killed run may have left later or half-written ones).

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::classes::{NAMES, NUM_CLASSES};
use crate::error::{Error, Result};
use crate::tools::eval::Confusion;
use crate::train::curves::{LossPoint, ValPoint};

/// `log.csv`'s header.
pub const LOG_HEADER: &str = "step,epoch,loss,ce,lovasz,lr,seconds";

/// `val.csv`'s header: `step,epoch,miou,miou_present,accuracy,iou_car,…,iou_traffic-sign,seconds`.
pub fn val_header() -> String {
    let classes: Vec<String> = NAMES[1..].iter().map(|n| format!("iou_{n}")).collect();
    format!(
        "step,epoch,miou,miou_present,accuracy,{},seconds",
        classes.join(",")
    )
}

/// One row of `log.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepRow {
    /// The step (1-based).
    pub step: u64,
    /// Its epoch (1-based).
    pub epoch: u64,
    /// The total loss.
    pub loss: f32,
    /// The cross-entropy term.
    pub cross_entropy: f32,
    /// The Lovász term.
    pub lovasz: f32,
    /// The learning rate of its update.
    pub lr: f64,
    /// Seconds of training when it ended.
    pub seconds: f64,
}

impl StepRow {
    /// The CSV line (every float in its shortest exact form, so rows of two runs compare).
    pub fn line(&self) -> String {
        format!(
            "{},{},{},{},{},{},{:.3}",
            self.step,
            self.epoch,
            self.loss,
            self.cross_entropy,
            self.lovasz,
            self.lr,
            self.seconds
        )
    }
}

/// The CSV line of a validation after `step` of `epoch`.
pub fn val_line(step: u64, epoch: u64, c: &Confusion, seconds: f64) -> String {
    let iou = c.iou();
    let classes: Vec<String> = (1..NUM_CLASSES).map(|k| format!("{}", iou[k])).collect();
    format!(
        "{step},{epoch},{},{},{},{},{seconds:.3}",
        c.miou(),
        c.miou_present(),
        c.accuracy(),
        classes.join(",")
    )
}

/// A table appended to row by row.
#[derive(Debug)]
pub struct Table {
    path: PathBuf,
    file: std::fs::File,
}

impl Table {
    /// Writes a new table holding `header` and `rows` (atomically), then opens it to append.
    pub fn create(path: &Path, header: &str, rows: &[String]) -> Result<Table> {
        let mut text = format!("{header}\n");
        for r in rows {
            text.push_str(r);
            text.push('\n');
        }
        crate::io::fsutil::write_atomic(path, text.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        Ok(Table {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends one row.
    pub fn append(&mut self, row: &str) -> Result<()> {
        writeln!(self.file, "{row}").map_err(|e| Error::io(&self.path, e))
    }

    /// Makes what was appended durable.
    pub fn sync(&self) -> Result<()> {
        self.file.sync_data().map_err(|e| Error::io(&self.path, e))
    }
}

/// The complete rows of the table at `path` (those with `columns` fields) up to `step`, in order.
pub fn rows_until(path: &Path, columns: usize, step: u64) -> Result<Vec<String>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(Error::io(path, e)),
    };
    Ok(text
        .lines()
        .skip(1)
        .filter(|l| l.split(',').count() == columns)
        .filter(|l| {
            l.split(',')
                .next()
                .and_then(|s| s.parse::<u64>().ok())
                .is_some_and(|s| s <= step)
        })
        .map(str::to_string)
        .collect())
}

/// The loss points of `log.csv` rows.
pub fn loss_points(rows: &[String]) -> Vec<LossPoint> {
    rows.iter()
        .filter_map(|r| {
            let f: Vec<&str> = r.split(',').collect();
            Some(LossPoint {
                step: f.first()?.parse().ok()?,
                total: f.get(2)?.parse().ok()?,
                cross_entropy: f.get(3)?.parse().ok()?,
                lovasz: f.get(4)?.parse().ok()?,
            })
        })
        .collect()
}

/// The validation points of `val.csv` rows.
pub fn val_points(rows: &[String]) -> Vec<ValPoint> {
    rows.iter()
        .filter_map(|r| {
            let f: Vec<&str> = r.split(',').collect();
            Some(ValPoint {
                step: f.first()?.parse().ok()?,
                miou: f.get(2)?.parse().ok()?,
                miou_present: f.get(3)?.parse().ok()?,
            })
        })
        .collect()
}

/// Fields of a row of `log.csv`.
pub fn log_columns() -> usize {
    LOG_HEADER.split(',').count()
}

/// Fields of a row of `val.csv`.
pub fn val_columns() -> usize {
    val_header().split(',').count()
}
