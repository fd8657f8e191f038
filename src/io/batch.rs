//! The one output rule of every command and of the Python API ([`RunOutputs`]): before anything is
//! written, every output path of a run is resolved and compared with every input and every other
//! output (by resolved path and, where the file exists, by device and inode, which also catches hard
//! links); a collision is an error naming both. And a run over many scans ([`plan`]), planned before
//! any work: where each scan's outputs go, checked by that rule and so that no two inputs write the
//! same output.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::io::fsutil::{file_id, resolve, Protected};
use crate::io::output::{gt_label_for, label_path, sibling};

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
    let mut run = RunOutputs::new();
    for w in other_inputs {
        run = run.input("weights", w);
    }
    for j in &jobs {
        run = run.input("scan", &j.scan);
        if let Some(g) = &j.gt {
            run = run.input("ground truth", g);
        }
    }
    for j in &jobs {
        for o in j.outputs(kinds) {
            run = run.output(output_kind(&o), o);
        }
    }
    run.check()?;
    Ok(jobs)
}

/// Removes the temporary files interrupted runs of fidnet left in the output folders of `jobs`
/// ([`crate::io::fsutil::remove_stale_temps`]), never one of the jobs' scans or ground truth nor any of
/// `other_inputs`; returns how many.
pub fn remove_stale_temps(jobs: &[ScanJob], other_inputs: &[PathBuf]) -> usize {
    let mut dirs: Vec<&Path> = jobs.iter().filter_map(|j| j.label.parent()).collect();
    dirs.sort();
    dirs.dedup();
    let mut inputs: Vec<PathBuf> = other_inputs.to_vec();
    for j in jobs {
        inputs.push(j.scan.clone());
        inputs.extend(j.gt.clone());
    }
    dirs.iter()
        .map(|d| crate::io::fsutil::remove_stale_temps(d, &inputs))
        .sum()
}

/// The weight file a `--weights` spec reads (none for the embedded `demo` and for `random`).
pub fn weight_inputs(spec: &str) -> Vec<PathBuf> {
    match spec {
        crate::model::DEMO_NAME | "random" => vec![],
        w => vec![PathBuf::from(w)],
    }
}

/// What an output of `segment` is, by its name (for messages).
fn output_kind(o: &Path) -> &'static str {
    let name = o.file_name().unwrap_or_default().to_string_lossy();
    match () {
        _ if name.ends_with(".label") => "label file",
        _ if name.ends_with(".npy") => "logits file",
        _ if name.ends_with(".ply") => "PLY file",
        _ => "picture",
    }
}

/// Every file a run reads and writes, checked before anything is written ([`RunOutputs::check`]).
/// Every command builds one (segment through [`plan`], bag, eval, the Python API), so that a new
/// command gets the rule by construction.
#[derive(Clone, Debug, Default)]
pub struct RunOutputs {
    inputs: Vec<(String, PathBuf)>,
    outputs: Vec<(String, PathBuf)>,
    numbered: Vec<Numbered>,
}

/// Outputs numbered by scan whose count is known only once the input is read: `DIR/NNNNNN{suffix}`
/// (at least six digits) for any index, e.g. `fidnet bag --labels-dir`.
#[derive(Clone, Debug)]
struct Numbered {
    kind: String,
    dir: PathBuf,
    suffix: String,
}

impl Numbered {
    /// Whether `name` is one of these outputs' names.
    fn matches(&self, name: &std::ffi::OsStr) -> bool {
        let name = name.to_string_lossy();
        name.strip_suffix(self.suffix.as_str())
            .is_some_and(|d| d.len() >= 6 && d.bytes().all(|b| b.is_ascii_digit()))
    }

    /// Whether the (resolved) path `p` is one of these outputs.
    fn holds(&self, resolved_dir: &Path, p: &Path) -> bool {
        let r = resolve(p);
        r.parent() == Some(resolved_dir) && r.file_name().is_some_and(|n| self.matches(n))
    }
}

impl RunOutputs {
    /// No files yet.
    pub fn new() -> RunOutputs {
        RunOutputs::default()
    }

    /// A file (or folder) the run reads, with what it is ("scan", "bag", "weights", …).
    pub fn input(mut self, kind: &str, path: impl AsRef<Path>) -> RunOutputs {
        self.inputs
            .push((kind.to_string(), path.as_ref().to_path_buf()));
        self
    }

    /// A file the run writes, with what it is ("output bag", "label file", …).
    pub fn output(mut self, kind: &str, path: impl AsRef<Path>) -> RunOutputs {
        self.outputs
            .push((kind.to_string(), path.as_ref().to_path_buf()));
        self
    }

    /// Files `DIR/NNNNNN{suffix}` the run writes, one per scan, as many as the input holds.
    pub fn numbered(mut self, kind: &str, dir: impl AsRef<Path>, suffix: &str) -> RunOutputs {
        self.numbered.push(Numbered {
            kind: kind.to_string(),
            dir: dir.as_ref().to_path_buf(),
            suffix: suffix.to_string(),
        });
        self
    }

    /// Refuses the run when an output is an input ([`Error::OutputIsInput`]) or two outputs are one
    /// file ([`Error::OutputClash`]), naming both; reads nothing but metadata.
    pub fn check(&self) -> Result<()> {
        let named: Vec<(&str, PathBuf)> = self
            .inputs
            .iter()
            .map(|(k, p)| (k.as_str(), p.clone()))
            .collect();
        let protected = Protected::new(&named);
        let mut by_path: HashMap<PathBuf, usize> = HashMap::new();
        let mut by_id: HashMap<(u64, u64), usize> = HashMap::new();
        for (i, (_, o)) in self.outputs.iter().enumerate() {
            protected.check(o)?;
            let first = by_path.entry(resolve(o)).or_insert(i);
            let first = match file_id(o) {
                Some(id) if *first == i => *by_id.entry(id).or_insert(i),
                _ => *first,
            };
            if first != i {
                return Err(self.clash(first, i));
            }
        }
        for (n, family) in self.numbered.iter().enumerate() {
            self.check_numbered(family, &self.numbered[..n], &protected)?;
        }
        Ok(())
    }

    fn clash(&self, first: usize, second: usize) -> Error {
        let (k1, p1) = &self.outputs[first];
        let (k2, p2) = &self.outputs[second];
        Error::OutputClash {
            first: p2.clone(),
            first_kind: k2.clone(),
            second: p1.clone(),
            second_kind: k1.clone(),
        }
    }

    fn check_numbered(
        &self,
        f: &Numbered,
        earlier: &[Numbered],
        protected: &Protected,
    ) -> Result<()> {
        let dir = resolve(&f.dir);
        for (kind, input) in &self.inputs {
            if f.holds(&dir, input) {
                let name = resolve(input).file_name().unwrap_or_default().to_owned();
                return Err(Error::OutputIsInput {
                    output: f.dir.join(name),
                    kind: format!("{kind} (a name the {} take)", plural(&f.kind)),
                    input: input.clone(),
                });
            }
        }
        // Existing files of the family that are an input under another name (hard links).
        if let Ok(entries) = std::fs::read_dir(&f.dir) {
            for e in entries.flatten().filter(|e| f.matches(&e.file_name())) {
                protected.check(&e.path())?;
            }
        }
        for (kind, o) in &self.outputs {
            if f.holds(&dir, o) {
                let name = resolve(o).file_name().unwrap_or_default().to_owned();
                return Err(Error::OutputClash {
                    first: o.clone(),
                    first_kind: kind.clone(),
                    second: f.dir.join(name),
                    second_kind: f.kind.clone(),
                });
            }
        }
        for g in earlier {
            if g.suffix == f.suffix && resolve(&g.dir) == dir {
                return Err(Error::OutputClash {
                    first: f.dir.join(format!("000000{}", f.suffix)),
                    first_kind: f.kind.clone(),
                    second: g.dir.join(format!("000000{}", g.suffix)),
                    second_kind: g.kind.clone(),
                });
            }
        }
        Ok(())
    }
}

fn plural(kind: &str) -> String {
    format!("{kind}s")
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

/// Refuses a single output file named on the command line (`--json`, `--save-input`, …) when it is
/// one of `inputs`, or has the extension of a file fidnet reads (a scan, labels, weights): a report
/// is never meant to replace one.
pub fn check_single_output(output: &Path, inputs: &[PathBuf]) -> Result<()> {
    let mut run = RunOutputs::new().output("report", output);
    for p in inputs {
        run = run.input("input", p);
    }
    run.check()?;
    refuse_input_kind(output, "a report", None)
}

/// File name endings of what fidnet reads: scans, labels, weights, bags.
const INPUT_KINDS: [&str; 6] = [".label", ".bin", ".pcd", ".ply", ".safetensors", ".mcap"];

/// Refuses to write `what` (e.g. "a report", "labels") to a file whose name has the ending of a
/// file fidnet reads, other than `own` (a `.label` file may take labels): such an output would
/// replace a scan, weights or a bag.
pub fn refuse_input_kind(output: &Path, what: &str, own: Option<&str>) -> Result<()> {
    let name = output
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if let Some(ext) = INPUT_KINDS
        .iter()
        .find(|e| name.ends_with(*e) && Some(**e) != own)
    {
        return Err(Error::InvalidSetting(format!(
            "{}: refusing to write {what} to a '{ext}' file (that is an input kind); choose another name",
            output.display()
        )));
    }
    Ok(())
}
