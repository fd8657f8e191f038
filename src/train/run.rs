//! A training run, the library's front door to training ([`start`], [`resume`]; `fidnet train`
//! is a thin shell over them). A run lives in its folder RUN:
//!
//! - `run.json`: what the run is (its id, the scans with their labels, the validation scans, the
//!   architecture's tensors, the recipe, the sensor), written once; `--resume` reads it back;
//! - `init.safetensors`: the weights it started from, in f32;
//! - `checkpoint-EEEE.safetensors` after each epoch (EEEE epochs done) or, with `save_every`,
//!   every N steps (EEEE steps done), with `optimizer-EEEE.safetensors` beside the latest;
//!   `final.safetensors` at the end: the state_dict's tensors in f32 ([`super::checkpoint`]);
//! - `log.csv`, `val.csv` ([`super::log`]) and `curves.png` ([`super::curves`]).
//!
//! Every file is written atomically; a checkpoint's optimizer state is committed before its
//! weights, so the newest weights with their optimizer state beside them are always a complete
//! pair, and a killed run resumes from it. A resumed run draws exactly what the uninterrupted one
//! would (every random draw is a function of the seed, the epoch and the position,
//! [`super::rng`]) and computes the same steps, so it ends with the same weights, bit for bit.
//! A run never writes into a folder it did not make, and never over a file another run wrote.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::fsutil::{create_dir_all, write_atomic, Staging};
use crate::io::scan::{read_scan, ScanFormat};
use crate::model::weights::WeightFile;
use crate::model::{Model, Network};
use crate::pipeline::Pipeline;
use crate::sensor::Sensor;
use crate::stages::postprocess::PostProcess;
use crate::tools::eval::Confusion;
use crate::train::batchnorm::BN_MOMENTUM;
use crate::train::checkpoint::{
    architecture, check_architecture, encode_optimizer, encode_weights, load_optimizer,
    read_header, weight_file, Stamp,
};
use crate::train::data::{
    find_labelled_scans, read_ground_truth, ColumnWindow, DataSet, LabelledScan,
};
use crate::train::init::{kaiming_state_dict, Arch};
use crate::train::log::{
    log_columns, loss_points, rows_until, val_columns, val_header, val_line, val_points, StepRow,
    Table, LOG_HEADER,
};
use crate::train::loss::LossRecipe;
use crate::train::network::{loss_and_gradients, update_all_running_stats};
use crate::train::params::{params_from_weights, LayerParams};
use crate::train::recipe::{Optimizer, Plan, Recipe};
use crate::train::rng::{Purpose, SplitMix64};

/// The run's description.
pub const MANIFEST: &str = "run.json";
/// The weights it started from.
pub const INIT: &str = "init.safetensors";
/// The weights at its end.
pub const FINAL: &str = "final.safetensors";
/// One row per step.
pub const LOG: &str = "log.csv";
/// One row per validation.
pub const VAL_LOG: &str = "val.csv";
/// Loss and validation mIoU over the steps.
pub const CURVES: &str = "curves.png";
/// `run.json`'s `format`.
pub const MANIFEST_FORMAT: &str = "fidnet-train-run 1";

/// `checkpoint-EEEE.safetensors`.
pub fn checkpoint_name(n: u64) -> String {
    format!("checkpoint-{n:04}.safetensors")
}

/// `optimizer-EEEE.safetensors`.
pub fn optimizer_name(n: u64) -> String {
    format!("optimizer-{n:04}.safetensors")
}

/// Where a run's weights start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Init {
    /// Fine-tuning: a safetensors file (a converted checkpoint, a fidnet checkpoint) or `demo`.
    Weights {
        /// The file, or `demo` for the embedded demo model.
        path: String,
    },
    /// A fresh model of an architecture, as PyTorch initialises it, from the recipe's seed.
    Kaiming {
        /// Which.
        arch: Arch,
    },
}

/// What [`start`] is asked to do.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSpec {
    /// Scans to train on: files, folders, SemanticKITTI sequences or roots (as `segment` takes).
    pub data: Vec<PathBuf>,
    /// Scans evaluated after each epoch (none: no validation).
    pub val: Vec<PathBuf>,
    /// The starting weights.
    pub init: Init,
    /// The recipe.
    pub recipe: Recipe,
    /// The projection.
    pub sensor: Sensor,
    /// The scans' format, when not taken from their names.
    pub format: Option<ScanFormat>,
    /// A checkpoint every this many steps instead of after each epoch.
    pub save_every: Option<u64>,
    /// The run folder (new, or empty).
    pub out: PathBuf,
}

/// `run.json`: everything a resumed run needs to go on as the first session would have.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_FORMAT`].
    pub format: String,
    /// Stamped into every file the run writes.
    pub run_id: String,
    /// Where the weights started.
    pub init: Init,
    /// The training scans with their labels, as found when the run started.
    pub data: Vec<LabelledScan>,
    /// The validation scans.
    pub val: Vec<LabelledScan>,
    /// Every tensor's name and shape.
    pub architecture: Vec<(String, Vec<usize>)>,
    /// The recipe.
    pub recipe: Recipe,
    /// The projection.
    pub sensor: Sensor,
    /// The scans' format, when not taken from their names.
    pub scan_format: Option<ScanFormat>,
    /// A checkpoint every this many steps instead of after each epoch.
    pub save_every: Option<u64>,
}

/// What a run is about to do.
#[derive(Clone, Debug)]
pub struct RunInfo {
    /// The folder.
    pub dir: PathBuf,
    /// Training scans.
    pub scans: usize,
    /// Validation scans.
    pub val_scans: usize,
    /// Its steps.
    pub plan: Plan,
    /// Steps already done (a resumed run).
    pub done: u64,
    /// The model, in a paragraph.
    pub model: String,
    /// Its trainable parameters.
    pub parameters: usize,
}

/// One step done.
#[derive(Clone, Copy, Debug)]
pub struct StepDone {
    /// Its row of `log.csv`.
    pub row: StepRow,
    /// The run's steps.
    pub plan: Plan,
    /// Seconds the step took.
    pub step_seconds: f64,
}

/// One validation done.
#[derive(Clone, Debug)]
pub struct Validation {
    /// The step it followed.
    pub step: u64,
    /// The epoch (1-based).
    pub epoch: u64,
    /// Over every validation point.
    pub confusion: Confusion,
}

/// What a front end hears of a run as it goes (every method has a silent default).
pub trait Observer {
    /// The run begins (or goes on).
    fn begin(&mut self, _run: &RunInfo) {}
    /// A step is done.
    fn step(&mut self, _step: &StepDone) {}
    /// A validation is done.
    fn validated(&mut self, _v: &Validation) {}
    /// A checkpoint (or the final weights) is in place.
    fn saved(&mut self, _path: &Path) {}
    /// The run stopped on an error; `kept` is its last complete checkpoint.
    fn stopped(&mut self, _kept: &Path) {}
}

/// An observer that hears nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Quiet;

impl Observer for Quiet {}

/// How a run ended.
#[derive(Clone, Debug)]
pub struct Finished {
    /// `RUN/final.safetensors`.
    pub weights: PathBuf,
    /// Steps of the run.
    pub steps: u64,
    /// Seconds of training (all sessions).
    pub seconds: f64,
}

/// Trains as `spec` says, in a new run folder.
pub fn start(spec: &TrainSpec, obs: &mut dyn Observer) -> Result<Finished> {
    crate::cpu::fast::simd::requested()?;
    spec.sensor.validate()?;
    spec.recipe.validate(spec.sensor.width as usize)?;
    if spec.save_every == Some(0) {
        return Err(Error::InvalidSetting(
            "--save-every must be at least 1".into(),
        ));
    }
    let data = absolute(find_labelled_scans(&spec.data, spec.format)?);
    let val = match spec.val.is_empty() {
        true => vec![],
        false => absolute(find_labelled_scans(&spec.val, spec.format)?),
    };
    let wf = initial_weights(&spec.init, spec.recipe.seed)?;
    let net = Network::from_weights(&wf)?;
    let mut params = params_from_weights(&net, &wf)?;
    check_new_run_folder(&spec.out)?;
    check_outputs(spec, &data, &val)?;
    let manifest = Manifest {
        format: MANIFEST_FORMAT.into(),
        run_id: new_run_id(),
        init: spec.init.clone(),
        data,
        val,
        architecture: architecture(&net),
        recipe: spec.recipe.clone(),
        sensor: spec.sensor.clone(),
        scan_format: spec.format,
        save_every: spec.save_every,
    };
    let stamp = Stamp {
        run_id: manifest.run_id.clone(),
        step: 0,
        seconds: 0.0,
    };
    create_run_folder(&spec.out, &manifest, &net, &params, &stamp)?;
    let optimizer = Optimizer::new(spec.recipe.optimizer, spec.recipe.weight_decay, &mut params);
    let state = State {
        params,
        optimizer,
        stamp,
        kept: spec.out.join(INIT),
    };
    Trainer::new(&spec.out, manifest, net, state, &[], &[])?.run(obs)
}

/// Goes on with the run in `dir` from its last complete checkpoint.
pub fn resume(dir: &Path, obs: &mut dyn Observer) -> Result<Finished> {
    crate::cpu::fast::simd::requested()?;
    let manifest = read_manifest(dir)?;
    if dir.join(FINAL).exists() {
        return Err(Error::RunFolder {
            path: dir.to_path_buf(),
            msg: format!(
                "the run is finished ({FINAL} is there); to train further, start a new run from it \
                 (--weights {})",
                dir.join(FINAL).display()
            ),
        });
    }
    let from = survey(dir, &manifest)?;
    remove_stale_temps(dir, &manifest);
    let wf = WeightFile::load(&from.weights)?;
    let net = Network::from_weights(&wf)?;
    let mut params = params_from_weights(&net, &wf)?;
    let r = &manifest.recipe;
    let optimizer = match &from.optimizer {
        Some(p) => load_optimizer(
            p,
            &net,
            r.optimizer,
            r.weight_decay,
            &mut params,
            from.stamp.step,
        )?,
        None => Optimizer::new(r.optimizer, r.weight_decay, &mut params),
    };
    let log_rows = rows_until(&dir.join(LOG), log_columns(), from.stamp.step)?;
    let val_rows = rows_until(&dir.join(VAL_LOG), val_columns(), from.stamp.step)?;
    let state = State {
        params,
        optimizer,
        stamp: from.stamp,
        kept: from.weights,
    };
    Trainer::new(dir, manifest, net, state, &log_rows, &val_rows)?.run(obs)
}

fn absolute(items: Vec<LabelledScan>) -> Vec<LabelledScan> {
    let abs = |p: PathBuf| std::path::absolute(&p).unwrap_or(p);
    items
        .into_iter()
        .map(|i| LabelledScan {
            scan: abs(i.scan),
            labels: abs(i.labels),
        })
        .collect()
}

/// The network the run starts from (its architecture; `fidnet train --dry-run` plans its memory).
pub fn initial_network(init: &Init, seed: u64) -> Result<crate::model::Network> {
    crate::model::Network::from_weights(&initial_weights(init, seed)?)
}

/// The starting weights as stored (any dtype; read as f32).
fn initial_weights(init: &Init, seed: u64) -> Result<WeightFile> {
    match init {
        Init::Weights { path } if path == crate::model::DEMO_NAME => {
            crate::model::demo_weight_file()
        }
        Init::Weights { path } => WeightFile::load(Path::new(path)),
        Init::Kaiming { arch } => {
            let tensors = kaiming_state_dict(&arch.topology(), seed)
                .into_iter()
                .map(|(name, shape, data)| {
                    let t = crate::model::weights::RawTensor {
                        shape,
                        data,
                        dtype: "F32".into(),
                    };
                    (name, t)
                })
                .collect();
            Ok(WeightFile {
                path: format!("--init kaiming --arch {arch:?} (seed {seed})").into(),
                tensors,
            })
        }
    }
}

fn new_run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!("{nanos:x}-{:x}", std::process::id())
}

/// Refuses an `--out` that exists and is not an empty folder: a run never writes into an existing
/// run (that is `--resume`) or among a user's files.
fn check_new_run_folder(out: &Path) -> Result<()> {
    let refuse = |msg: String| {
        Err(Error::RunFolder {
            path: out.to_path_buf(),
            msg,
        })
    };
    match std::fs::metadata(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io(out, e)),
        Ok(m) if !m.is_dir() => refuse("exists and is not a folder; --out names a new run folder".into()),
        Ok(_) if out.join(MANIFEST).exists() => refuse(format!(
            "is a training run already; `fidnet train --resume {}` goes on with it, a new run needs \
             a new --out (nothing was written)",
            out.display()
        )),
        Ok(_) => match std::fs::read_dir(out).map_err(|e| Error::io(out, e))?.next() {
            None => Ok(()),
            Some(_) => refuse(
                "exists and is not empty; --out names a new (or empty) run folder (nothing was written)"
                    .into(),
            ),
        },
    }
}

/// Every file the run writes against every file it reads (the crate's one output rule).
fn check_outputs(spec: &TrainSpec, data: &[LabelledScan], val: &[LabelledScan]) -> Result<()> {
    let mut run = crate::io::batch::RunOutputs::new();
    for i in data.iter().chain(val) {
        run = run.input("scan", &i.scan).input("ground truth", &i.labels);
    }
    if let Init::Weights { path } = &spec.init {
        for w in crate::io::batch::weight_inputs(path) {
            run = run.input("weights", w);
        }
    }
    for (kind, name) in [
        ("run description", MANIFEST),
        ("weights", INIT),
        ("weights", FINAL),
        ("log", LOG),
        ("log", VAL_LOG),
        ("picture", CURVES),
    ] {
        run = run.output(kind, spec.out.join(name));
    }
    run.check()
}

/// Makes the run folder with `run.json` and `init.safetensors` (the logs follow).
fn create_run_folder(
    out: &Path,
    manifest: &Manifest,
    net: &Network,
    params: &[LayerParams<f32>],
    stamp: &Stamp,
) -> Result<()> {
    create_dir_all(out)?;
    let json = serde_json::to_string_pretty(manifest)
        .map_err(|e| Error::Internal(format!("run.json: {e}")))?;
    write_atomic(&out.join(MANIFEST), json.as_bytes())?;
    let init = out.join(INIT);
    write_atomic(&init, &encode_weights(net, params, stamp, &init)?)
}

fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST);
    let not_a_run = |why: String| Error::RunFolder {
        path: dir.to_path_buf(),
        msg: format!("is not a fidnet training run: {why}"),
    };
    let bytes = std::fs::read(&path).map_err(|e| not_a_run(format!("{MANIFEST}: {e}")))?;
    let m: Manifest = serde_json::from_slice(&bytes)
        .map_err(|e| not_a_run(format!("{MANIFEST} does not parse: {e}")))?;
    if m.format != MANIFEST_FORMAT {
        return Err(not_a_run(format!("{MANIFEST} is format '{}'", m.format)));
    }
    Ok(m)
}

/// Where a resumed run goes on from.
struct Resumable {
    weights: PathBuf,
    optimizer: Option<PathBuf>,
    stamp: Stamp,
}

/// Which of the run's files a name is.
#[derive(Clone, Copy, PartialEq, Eq)]
enum RunFile {
    Weights,
    OptimizerState,
}

fn run_file(name: &str) -> Option<RunFile> {
    let numbered = |prefix: &str| {
        name.strip_prefix(prefix)
            .and_then(|r| r.strip_suffix(".safetensors"))
            .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
    };
    match () {
        _ if name == INIT || numbered("checkpoint-") => Some(RunFile::Weights),
        _ if numbered("optimizer-") => Some(RunFile::OptimizerState),
        _ => None,
    }
}

/// Checks every weights and optimizer file in `dir` (the architecture of the weights, the stamp
/// of all: a file another run wrote is refused, never overwritten) and picks the newest weights
/// with their optimizer state beside them (or `init.safetensors`).
fn survey(dir: &Path, m: &Manifest) -> Result<Resumable> {
    let mut weights: Vec<(Stamp, PathBuf)> = vec![];
    let mut states: Vec<(u64, PathBuf)> = vec![];
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    for path in entries {
        let name = path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let Some(kind) = run_file(&name) else {
            continue;
        };
        let header = read_header(&path)?;
        if kind == RunFile::Weights {
            check_architecture(&path, &header, &m.architecture)?;
        }
        let stamp = own_stamp(&path, header.stamp, m)?;
        match kind {
            RunFile::Weights => weights.push((stamp, path)),
            RunFile::OptimizerState => states.push((stamp.step, path)),
        }
    }
    let resumable = weights
        .into_iter()
        .filter_map(|(stamp, w)| {
            let state = states
                .iter()
                .find(|(s, _)| *s == stamp.step)
                .map(|(_, p)| p.clone());
            (stamp.step == 0 || state.is_some()).then_some((stamp, w, state))
        })
        .max_by_key(|(s, _, _)| s.step);
    match resumable {
        Some((stamp, weights, optimizer)) => Ok(Resumable {
            weights,
            optimizer: optimizer.filter(|_| stamp.step > 0),
            stamp,
        }),
        None => Err(Error::RunFolder {
            path: dir.join(INIT),
            msg: "is missing: the run has no complete checkpoint to go on from".into(),
        }),
    }
}

/// The stamp of a file of the run, or an error when another run (or none) wrote it.
fn own_stamp(path: &Path, stamp: Option<Stamp>, m: &Manifest) -> Result<Stamp> {
    match stamp {
        Some(s) if s.run_id == m.run_id => Ok(s),
        _ => Err(Error::RunFolder {
            path: path.to_path_buf(),
            msg: "was not written by this run (its stamp names another run, or none); the run \
                  would overwrite it, so it does not go on: move the file away first"
                .into(),
        }),
    }
}

fn remove_stale_temps(dir: &Path, m: &Manifest) {
    let inputs: Vec<PathBuf> = m
        .data
        .iter()
        .chain(&m.val)
        .flat_map(|i| [i.scan.clone(), i.labels.clone()])
        .collect();
    crate::io::fsutil::remove_stale_temps(dir, &inputs);
}

/// What changes from step to step.
struct State {
    params: Vec<LayerParams<f32>>,
    optimizer: Optimizer,
    /// The run and the steps done (seconds: of the sessions before this one).
    stamp: Stamp,
    /// The last complete checkpoint.
    kept: PathBuf,
}

/// A run going on.
struct Trainer {
    dir: PathBuf,
    manifest: Manifest,
    net: Network,
    state: State,
    data: DataSet,
    val: DataSet,
    plan: Plan,
    loss: LossRecipe,
    log: Table,
    val_log: Option<Table>,
    clock: Instant,
    /// The epoch whose scan order is held, and the order.
    order: Option<(u64, Vec<usize>)>,
}

impl Trainer {
    fn new(
        dir: &Path,
        manifest: Manifest,
        net: Network,
        state: State,
        log_rows: &[String],
        val_rows: &[String],
    ) -> Result<Trainer> {
        let set = |items: &[LabelledScan]| DataSet {
            items: items.to_vec(),
            sensor: manifest.sensor.clone(),
            normals: net.wants_normals(),
            format: manifest.scan_format,
        };
        let (data, val) = (set(&manifest.data), set(&manifest.val));
        let log = Table::create(&dir.join(LOG), LOG_HEADER, log_rows)?;
        let val_log = match manifest.val.is_empty() {
            true => None,
            false => Some(Table::create(&dir.join(VAL_LOG), &val_header(), val_rows)?),
        };
        Ok(Trainer {
            dir: dir.to_path_buf(),
            plan: manifest.recipe.plan(manifest.data.len()),
            loss: manifest.recipe.loss(),
            manifest,
            net,
            state,
            data,
            val,
            log,
            val_log,
            clock: Instant::now(),
            order: None,
        })
    }

    fn run(mut self, obs: &mut dyn Observer) -> Result<Finished> {
        obs.begin(&RunInfo {
            dir: self.dir.clone(),
            scans: self.data.items.len(),
            val_scans: self.val.items.len(),
            plan: self.plan,
            done: self.state.stamp.step,
            model: self.net.summary(),
            parameters: self.net.trainable_params,
        });
        let result = self.train(obs);
        if result.is_err() {
            obs.stopped(&self.state.kept);
        }
        result
    }

    fn train(&mut self, obs: &mut dyn Observer) -> Result<Finished> {
        while self.done() < self.plan.total_steps {
            self.step(obs)?;
            let done = self.done();
            if self.plan.ends_epoch(done) && self.val_log.is_some() {
                self.validate(obs)?;
            }
            if self.save_due(done) {
                self.save_checkpoint(obs)?;
            }
        }
        self.save_final(obs)
    }

    fn done(&self) -> u64 {
        self.state.stamp.step
    }

    fn seconds(&self) -> f64 {
        self.state.stamp.seconds + self.clock.elapsed().as_secs_f64()
    }

    /// The scan order of `epoch` (0-based).
    fn order(&mut self, epoch: u64) -> &[usize] {
        if self.order.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let r = &self.manifest.recipe;
            let order =
                crate::train::data::epoch_order(self.data.items.len(), r.shuffle, r.seed, epoch);
            self.order = Some((epoch, order));
        }
        match &self.order {
            Some((_, order)) => order,
            None => &[],
        }
    }

    /// The scans of step `step` (0-based) and their augmentation.
    fn batch_of(&mut self, step: u64) -> Result<crate::train::data::TrainBatch> {
        let (epoch, index) = self.plan.position(step);
        let span = self.plan.batch_span(index);
        let r = self.manifest.recipe.clone();
        let width = self.data.sensor.width as usize;
        let augs: Vec<_> = span
            .clone()
            .map(|pos| {
                let mut rng = SplitMix64::stream(r.seed, Purpose::Augment, epoch, pos as u64);
                let mut aug = r.augment.draw(&mut rng, width);
                aug.window = r.crop_width.map(|c| ColumnWindow::draw(&mut rng, width, c));
                aug
            })
            .collect();
        let indices = self.order(epoch)[span].to_vec();
        self.data.batch(&indices, &augs)
    }

    /// One forward, backward and update.
    fn step(&mut self, obs: &mut dyn Observer) -> Result<()> {
        let t = Instant::now();
        let step = self.done();
        let batch = self.batch_of(step)?;
        let g = loss_and_gradients(&self.net, &self.state.params, &batch.as_batch(), &self.loss)?;
        let epoch = self.plan.position(step).0 + 1;
        let diverged = |what: &str, kept: &Path| Error::NonFiniteLoss {
            step: step + 1,
            epoch,
            what: what.into(),
            scans: batch.scans.clone(),
            kept: Some(kept.to_path_buf()),
        };
        if !g.loss.total.is_finite() {
            return Err(diverged("the loss is not finite", &self.state.kept));
        }
        update_all_running_stats(&mut self.state.params, &g.tape, BN_MOMENTUM)?;
        let lr = self.manifest.recipe.learning_rate(&self.plan, step);
        self.state
            .optimizer
            .step(&mut self.state.params, &g.grads, lr)?;
        if !all_finite(&self.state.params) {
            return Err(diverged(
                "the weights after its update are not finite",
                &self.state.kept,
            ));
        }
        self.state.stamp.step += 1;
        let row = StepRow {
            step: step + 1,
            epoch,
            loss: g.loss.total,
            cross_entropy: g.loss.cross_entropy,
            lovasz: g.loss.lovasz,
            lr,
            seconds: self.seconds(),
        };
        self.log.append(&row.line())?;
        obs.step(&StepDone {
            row,
            plan: self.plan,
            step_seconds: t.elapsed().as_secs_f64(),
        });
        Ok(())
    }

    /// Segments every validation scan with the weights as they are (BatchNorm folded with its
    /// running statistics, the CPU pipeline, NLA) and scores it as `segment` does.
    fn validate(&mut self, obs: &mut dyn Observer) -> Result<()> {
        let wf = weight_file(&self.net, &self.state.params, "the weights being trained");
        let model = Model::from_weight_file(&wf)?;
        let pipe = Pipeline::cpu(model, self.val.sensor.clone(), PostProcess::Nla)?;
        let mut confusion = Confusion::new();
        for item in &self.val.items {
            let scan = read_scan(&item.scan, self.val.format)?;
            let raw = read_ground_truth(&item.labels, &scan)?;
            let seg = pipe.segment(&scan, false)?;
            let pred = crate::io::output::to_original_ids(&seg.point_labels)?;
            confusion.add(&raw, &pred)?;
        }
        let (step, epoch) = (self.done(), self.plan.position(self.done() - 1).0 + 1);
        let line = val_line(step, epoch, &confusion, self.seconds());
        if let Some(log) = self.val_log.as_mut() {
            log.append(&line)?;
        }
        obs.validated(&Validation {
            step,
            epoch,
            confusion,
        });
        Ok(())
    }

    fn save_due(&self, done: u64) -> bool {
        match self.manifest.save_every {
            Some(n) => done.is_multiple_of(n),
            None => done.is_multiple_of(self.plan.steps_per_epoch),
        }
    }

    /// The checkpoint's number: steps done with `save_every`, else epochs done.
    fn checkpoint_number(&self) -> u64 {
        match self.manifest.save_every {
            Some(_) => self.done(),
            None => self.done() / self.plan.steps_per_epoch,
        }
    }

    /// The optimizer state, then the weights (a complete pair once the weights are in place),
    /// then the older optimizer states go.
    fn save_checkpoint(&mut self, obs: &mut dyn Observer) -> Result<()> {
        let n = self.checkpoint_number();
        let (weights, state) = (
            self.dir.join(checkpoint_name(n)),
            self.dir.join(optimizer_name(n)),
        );
        self.sync_logs()?;
        let stamp = self.stamp_now();
        let mut stage = Staging::new();
        stage.write(
            &state,
            &encode_optimizer(&self.net, &self.state.optimizer, &stamp, &state)?,
        )?;
        stage.write(
            &weights,
            &encode_weights(&self.net, &self.state.params, &stamp, &weights)?,
        )?;
        stage.commit()?;
        self.state.kept = weights.clone();
        self.drop_older_states(&state)?;
        self.draw_curves()?;
        obs.saved(&weights);
        Ok(())
    }

    fn save_final(&mut self, obs: &mut dyn Observer) -> Result<Finished> {
        self.sync_logs()?;
        let path = self.dir.join(FINAL);
        let stamp = self.stamp_now();
        write_atomic(
            &path,
            &encode_weights(&self.net, &self.state.params, &stamp, &path)?,
        )?;
        self.draw_curves()?;
        obs.saved(&path);
        Ok(Finished {
            weights: path,
            steps: self.done(),
            seconds: stamp.seconds,
        })
    }

    fn stamp_now(&self) -> Stamp {
        Stamp {
            seconds: self.seconds(),
            ..self.state.stamp.clone()
        }
    }

    fn sync_logs(&self) -> Result<()> {
        self.log.sync()?;
        self.val_log.as_ref().map_or(Ok(()), Table::sync)
    }

    /// Removes the run's optimizer states older than `keep` (only files this run stamped).
    fn drop_older_states(&self, keep: &Path) -> Result<()> {
        let entries = std::fs::read_dir(&self.dir).map_err(|e| Error::io(&self.dir, e))?;
        for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
            let name = path
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            if path == keep || run_file(&name) != Some(RunFile::OptimizerState) {
                continue;
            }
            let ours = read_header(&path)
                .ok()
                .and_then(|h| h.stamp)
                .is_some_and(|s| s.run_id == self.manifest.run_id && s.step < self.done());
            if ours {
                std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
            }
        }
        Ok(())
    }

    fn draw_curves(&self) -> Result<()> {
        let losses = loss_points(&rows_until(&self.dir.join(LOG), log_columns(), u64::MAX)?);
        let vals = val_points(&rows_until(
            &self.dir.join(VAL_LOG),
            val_columns(),
            u64::MAX,
        )?);
        crate::train::curves::write(
            &self.dir.join(CURVES),
            &losses,
            &vals,
            self.plan.total_steps,
        )
    }
}

fn all_finite(params: &[LayerParams<f32>]) -> bool {
    params.iter().all(|p| {
        let bn =
            p.bn.iter()
                .flat_map(|b| [&b.gamma, &b.beta, &b.running_mean, &b.running_var]);
        std::iter::once(&p.weight)
            .chain(p.bias.iter())
            .chain(bn)
            .all(|t| t.iter().all(|v| v.is_finite()))
    })
}
