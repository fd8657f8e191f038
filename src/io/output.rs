//! Where predictions go and how they are written (`docs/reference.md` §5): one `.label` per scan, one
//! little-endian u32 per input point in original order, `(instance << 16) | original_id` with instance
//! 0. Scans of a SemanticKITTI sequence (`…/sequences/SS/velodyne/NNNNNN.bin`) get
//! `OUT/sequences/SS/predictions/NNNNNN.label`, the layout the official `evaluate_semantics.py` reads.

use std::path::{Path, PathBuf};

use crate::classes::{LEARNING_MAP_INV, NUM_CLASSES};
use crate::error::{Error, Result};
use crate::io::scan::{write_labels, ScanFormat};

/// Scan file extensions recognised in folders, longest first so that `.pcd.bin` is stripped whole.
pub const SCAN_EXTENSIONS: [&str; 4] = [".pcd.bin", ".bin", ".pcd", ".ply"];

/// The scan's name without its extension: `000000.bin` → `000000`, `n015.pcd.bin` → `n015` (a known
/// extension is matched without regard to case; any other name loses only its last extension).
pub fn scan_stem(scan: &Path) -> String {
    let name = scan
        .file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned();
    let lower = name.to_ascii_lowercase();
    for ext in SCAN_EXTENSIONS {
        if lower.ends_with(ext) && lower.len() > ext.len() {
            return name[..name.len() - ext.len()].to_string();
        }
    }
    scan.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or(name)
}

/// The sequence name `SS` when `scan` is `…/sequences/SS/velodyne/NAME.ext`, else `None`.
pub fn sequence_of(scan: &Path) -> Option<String> {
    let velodyne = scan.parent()?;
    let seq = velodyne.parent()?;
    let sequences = seq.parent()?;
    let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned());
    (name(velodyne)? == "velodyne" && name(sequences)? == "sequences").then(|| name(seq))?
}

/// The output `.label` path of `scan` under `out_root`: `OUT/sequences/SS/predictions/NAME.label` for a
/// scan of a sequence folder (see [`sequence_of`]), else `OUT/NAME.label`.
pub fn label_path(scan: &Path, out_root: &Path) -> PathBuf {
    let file = format!("{}.label", scan_stem(scan));
    match sequence_of(scan) {
        Some(seq) => out_root
            .join("sequences")
            .join(seq)
            .join("predictions")
            .join(file),
        None => out_root.join(file),
    }
}

/// A file beside `label_path` with `suffix` instead of `.label`: `NAME.label` → `NAME{suffix}`.
pub fn sibling(label_path: &Path, suffix: &str) -> PathBuf {
    let stem = label_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    label_path.with_file_name(format!("{stem}{suffix}"))
}

/// Converts learning classes 0–19 to `.label` values (original ids via `learning_map_inv`, instance 0);
/// a class above 19 is an error.
pub fn to_original_ids(learning_labels: &[u32]) -> Result<Vec<u32>> {
    learning_labels
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            LEARNING_MAP_INV
                .get(c as usize)
                .map(|&id| id as u32)
                .ok_or_else(|| {
                    Error::InvalidSetting(format!(
                        "point {i}: learning class {c} is out of range 0..{}",
                        NUM_CLASSES - 1
                    ))
                })
        })
        .collect()
}

/// Writes per-point learning classes as a SemanticKITTI `.label` file (original ids, instance 0),
/// creating the parent folders; the file is written atomically (on failure `path` is untouched and no
/// temporary file remains).
pub fn write_predictions(path: &Path, learning_labels: &[u32]) -> Result<()> {
    let ids = to_original_ids(learning_labels)?;
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        crate::io::fsutil::create_dir_all(parent)?;
    }
    write_labels(path, &ids)
}

/// Whether a file name has a scan extension fidnet reads (see [`ScanFormat::from_path`]).
fn is_scan_file(path: &Path) -> bool {
    let hidden = path
        .file_name()
        .is_some_and(|n| n.to_string_lossy().starts_with('.'));
    !hidden && path.is_file() && ScanFormat::from_path(path).is_some()
}

fn sorted_scans(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        if is_scan_file(&p) {
            v.push(p);
        }
    }
    v.sort();
    Ok(v)
}

/// The scans named by `input`, in processing order:
///
/// * a file: that file (whatever its extension; reading it decides);
/// * a SemanticKITTI sequence folder `…/SS` containing `velodyne/`: the scans in `velodyne/`;
/// * a dataset root containing `sequences/`: the `velodyne/` scans of every sequence, sequences in name
///   order;
/// * any other folder: its scan files (`.bin`, `.pcd.bin`, `.pcd`, `.ply`), sorted by name.
///
/// A missing path is an [`Error::Io`]; a folder with no scans an [`Error::Format`] naming it.
pub fn list_scans(input: &Path) -> Result<Vec<PathBuf>> {
    let meta = std::fs::metadata(input).map_err(|e| Error::io(input, e))?;
    if !meta.is_dir() {
        return Ok(vec![input.to_path_buf()]);
    }
    let velodyne = input.join("velodyne");
    let sequences = input.join("sequences");
    let scans = if velodyne.is_dir() {
        sorted_scans(&velodyne)?
    } else if sequences.is_dir() {
        let mut seqs: Vec<PathBuf> = std::fs::read_dir(&sequences)
            .map_err(|e| Error::io(&sequences, e))?
            .filter_map(|e| e.ok().map(|e| e.path().join("velodyne")))
            .filter(|v| v.is_dir())
            .collect();
        seqs.sort();
        let mut all = Vec::new();
        for v in seqs {
            all.extend(sorted_scans(&v)?);
        }
        all
    } else {
        sorted_scans(input)?
    };
    if scans.is_empty() {
        return Err(Error::format(
            input,
            "no scans found (looked for .bin, .pcd.bin, .pcd and .ply files, in velodyne/ for a \
             sequence folder)",
        ));
    }
    Ok(scans)
}

/// Ground truth beside a scan, if it exists: `NAME.label` in the scan's folder, else
/// `../labels/NAME.label` when the scan is in a `velodyne/` folder (the SemanticKITTI layout).
pub fn gt_label_for(scan: &Path) -> Option<PathBuf> {
    let file = format!("{}.label", scan_stem(scan));
    let dir = scan.parent().unwrap_or(Path::new(""));
    let beside = dir.join(&file);
    if beside.is_file() {
        return Some(beside);
    }
    if dir.file_name()? == "velodyne" {
        let seq = dir
            .parent()
            .unwrap_or(Path::new(""))
            .join("labels")
            .join(&file);
        if seq.is_file() {
            return Some(seq);
        }
    }
    None
}
