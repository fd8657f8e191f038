//! A run over many scans, planned before any work: where each scan's outputs go, checked so that no
//! output is written over an input (a scan, its ground truth, the weights; after following links)
//! and no two inputs write the same output.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::output::{gt_label_for, label_path, sibling};

/// Which files a scan produces besides its `.label`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputKinds {
    /// `NAME.png`, `NAME_bev.png` and (with ground truth) `NAME_compare.png`.
    pub pictures: bool,
    /// `NAME.ply`.
    pub ply: bool,
    /// The logits: `None` for none, `Some(None)` for `NAME_logits.npy`, `Some(Some(F))` for file F
    /// (one scan only).
    pub logits: Option<Option<PathBuf>>,
}

/// One scan of a run and every file it will write.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanJob {
    /// The scan.
    pub scan: PathBuf,
    /// Its `.label` output.
    pub label: PathBuf,
    /// Ground truth found beside it.
    pub gt: Option<PathBuf>,
    /// The logits output, when asked for.
    pub logits: Option<PathBuf>,
}

impl ScanJob {
    /// Every output path of the job for `kinds`.
    pub fn outputs(&self, kinds: &OutputKinds) -> Vec<PathBuf> {
        let mut v = vec![self.label.clone()];
        if kinds.pictures {
            v.push(sibling(&self.label, ".png"));
            v.push(sibling(&self.label, "_bev.png"));
            if self.gt.is_some() {
                v.push(sibling(&self.label, "_compare.png"));
            }
        }
        if kinds.ply {
            v.push(sibling(&self.label, ".ply"));
        }
        v.extend(self.logits.clone());
        v
    }
}

/// Plans the outputs of `scans` under `out`. `other_inputs` are further files the run reads (the
/// weights). Fails with [`Error::OutputCollision`] or [`Error::OutputIsInput`] before anything runs.
pub fn plan(
    scans: &[PathBuf],
    out: &Path,
    kinds: &OutputKinds,
    other_inputs: &[PathBuf],
) -> Result<Vec<ScanJob>> {
    let single_logits = match &kinds.logits {
        Some(Some(f)) if scans.len() == 1 => Some(f.clone()),
        _ => None,
    };
    let jobs: Vec<ScanJob> = scans
        .iter()
        .map(|s| {
            let label = label_path(s, out);
            let logits = kinds.logits.as_ref().map(|_| {
                single_logits
                    .clone()
                    .unwrap_or_else(|| sibling(&label, "_logits.npy"))
            });
            ScanJob {
                scan: s.clone(),
                gt: gt_label_for(s),
                label,
                logits,
            }
        })
        .collect();
    check_collisions(&jobs, kinds)?;
    let mut inputs: Vec<(&str, PathBuf)> = other_inputs
        .iter()
        .map(|p| ("weights", p.clone()))
        .collect();
    for j in &jobs {
        inputs.push(("scan", j.scan.clone()));
        inputs.extend(j.gt.clone().map(|g| ("ground truth", g)));
    }
    let protected = Protected::new(&inputs);
    for j in &jobs {
        for o in j.outputs(kinds) {
            protected.check(&o)?;
        }
    }
    Ok(jobs)
}

fn check_collisions(jobs: &[ScanJob], kinds: &OutputKinds) -> Result<()> {
    let mut owner: HashMap<PathBuf, Vec<PathBuf>> = HashMap::new();
    let mut order = vec![];
    for j in jobs {
        for o in j.outputs(kinds) {
            let key = resolve(&o);
            let e = owner.entry(key.clone()).or_default();
            if !e.contains(&j.scan) {
                e.push(j.scan.clone());
            }
            order.push((key, o));
        }
    }
    for (key, o) in order {
        if owner[&key].len() > 1 {
            return Err(Error::OutputCollision {
                output: o,
                inputs: owner[&key].clone(),
            });
        }
    }
    Ok(())
}

/// Input files no output may replace, compared by resolved path and, on Unix, by device and inode
/// (which also catches hard links).
#[derive(Debug)]
pub struct Protected {
    files: Vec<ProtectedFile>,
}

/// What an input is, the input as named, its resolved path, and its (device, inode) when it exists.
type ProtectedFile = (String, PathBuf, PathBuf, Option<(u64, u64)>);

impl Protected {
    /// Protects `inputs`, each with what it is (paths that do not exist protect nothing).
    pub fn new(inputs: &[(&str, PathBuf)]) -> Protected {
        let files = inputs
            .iter()
            .map(|(kind, p)| (kind.to_string(), p.clone(), resolve(p), file_id(p)))
            .collect();
        Protected { files }
    }

    /// Refuses `output` when it is one of the inputs.
    pub fn check(&self, output: &Path) -> Result<()> {
        let r = resolve(output);
        let id = file_id(output);
        for (kind, input, resolved, input_id) in &self.files {
            if *resolved == r || (id.is_some() && id == *input_id) {
                return Err(Error::OutputIsInput {
                    output: output.to_path_buf(),
                    kind: kind.clone(),
                    input: input.clone(),
                });
            }
        }
        Ok(())
    }
}

/// The path with links followed: the file itself when it exists, else its folder's real path joined
/// with its name, else the absolute path.
pub fn resolve(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    if let (Some(parent), Some(name)) = (p.parent(), p.file_name()) {
        let parent = if parent.as_os_str().is_empty() {
            Path::new(".")
        } else {
            parent
        };
        if let Ok(c) = std::fs::canonicalize(parent) {
            return c.join(name);
        }
    }
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

#[cfg(unix)]
fn file_id(p: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(p).ok().map(|m| (m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn file_id(_: &Path) -> Option<(u64, u64)> {
    None
}

/// Refuses a single output file named on the command line (`--json`, `--save-input`, …) when it is
/// one of `inputs`, or has the extension of a file fidnet reads (a scan, labels, weights): a report
/// is never meant to replace one.
pub fn check_single_output(output: &Path, inputs: &[PathBuf]) -> Result<()> {
    let named: Vec<(&str, PathBuf)> = inputs.iter().map(|p| ("input", p.clone())).collect();
    Protected::new(&named).check(output)?;
    let name = output
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let input_kinds = [".label", ".bin", ".pcd", ".ply", ".safetensors", ".mcap"];
    if let Some(ext) = input_kinds.iter().find(|e| name.ends_with(*e)) {
        return Err(Error::InvalidSetting(format!(
            "{}: refusing to write a report to a '{ext}' file (that is an input kind); choose another name",
            output.display()
        )));
    }
    Ok(())
}
