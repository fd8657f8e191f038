//! The crate's typed error. Every variant that concerns a file names it.

use std::path::{Path, PathBuf};

/// Everything that can go wrong in fidnet, as one enum so that applications can match on it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The file was read but its contents are not what the format requires.
    #[error("{}: {msg}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// The scan has no point that can be projected (empty, or all points invalid).
    #[error("{}: {msg}", path.display())]
    UnusableScan {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// A weight file is missing a tensor, has an unexpected one, or a wrong shape or dtype.
    #[error("{}: {msg}", path.display())]
    Weights {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        msg: String,
    },
    /// A setting (sensor, size, flag combination) is not valid.
    #[error("invalid setting: {0}")]
    InvalidSetting(String),
    /// No GPU adapter was found, or the one found lacks what is needed.
    #[error("GPU unavailable: {0}")]
    NoAdapter(String),
    /// A wgpu call failed (device lost, validation error, out of memory, mapping failed).
    #[error("GPU error: {0}")]
    Gpu(String),
    /// The adapter lacks a feature or limit the requested path needs.
    #[error("{adapter}: missing {feature} (needed for {needed_for})")]
    MissingFeature {
        /// The adapter (name and backend).
        adapter: String,
        /// The feature or limit.
        feature: String,
        /// What asked for it.
        needed_for: String,
    },
    /// wgpu reported an error (validation, out of memory, internal) while doing `context`.
    #[error("GPU error while {context}: {source}")]
    Wgpu {
        /// What fidnet was doing.
        context: String,
        /// wgpu's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// A tensor, buffer or array has a different shape than the operation needs.
    #[error("{what}: expected {expected}, found {found}")]
    ShapeMismatch {
        /// Which value.
        what: String,
        /// The shape required.
        expected: String,
        /// The shape given.
        found: String,
    },
    /// A resource limit of fidnet's own (file size, model width, flag range) was exceeded.
    #[error("{what}: {found} exceeds the limit of {limit}")]
    Limit {
        /// What was measured (names the file or flag).
        what: String,
        /// The limit, with its unit.
        limit: String,
        /// The value found, with its unit.
        found: String,
    },
    /// The network produced non-finite values (NaN or infinity) for a scan: its labels would be
    /// meaningless, so none are written.
    #[error("{}: the network's output has non-finite values (first non-finite stage: {stage}); no labels written", path.display())]
    NonFinite {
        /// The scan.
        path: PathBuf,
        /// The first stage (stem, layer1 … layer4, logits) whose output is not finite.
        stage: String,
    },
    /// An output would be written over one of the run's inputs (a scan, ground truth, weights).
    #[error("{}: refusing to write there: it is the {kind} {}", output.display(), input.display())]
    OutputIsInput {
        /// The output path asked for.
        output: PathBuf,
        /// What the input is (scan, ground truth, weights, input).
        kind: String,
        /// The input it resolves to (after following links).
        input: PathBuf,
    },
    /// Several inputs of one run would write the same output file.
    #[error("{}: {} inputs would write this output: {}; rename them or segment them separately", output.display(), inputs.len(), inputs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    OutputCollision {
        /// The shared output path.
        output: PathBuf,
        /// The inputs that map to it.
        inputs: Vec<PathBuf>,
    },
    /// Two outputs of one run resolve to the same file (after following links), e.g. `--out` inside
    /// `--labels-dir` under a label file's name.
    #[error("{}: refusing to write there: it is both the {first_kind} and the {second_kind} {}", first.display(), second.display())]
    OutputClash {
        /// One output, as named.
        first: PathBuf,
        /// What it is.
        first_kind: String,
        /// The other output, as named.
        second: PathBuf,
        /// What that is.
        second_kind: String,
    },
    /// Some scans of a run failed (each was reported when it failed). Each scan's outputs are
    /// written together when it succeeds, so the others' outputs are in place, the failed ones' not.
    #[error("{failed} of {total} scans failed (listed above); the outputs of the other {} scans were written, none of the failed ones'", total - failed)]
    BatchFailed {
        /// Scans that failed.
        failed: usize,
        /// Scans in the run.
        total: usize,
    },
    /// A ROS 2 bag (MCAP) could not be read or written, or one of its messages is unusable (the
    /// message says which, by index and log time).
    #[error("{}: {msg}", path.display())]
    Bag {
        /// The bag.
        path: PathBuf,
        /// What is wrong, naming the message.
        msg: String,
    },
    /// A training operation cannot run on the values it was given (a BatchNorm over one value per
    /// channel, a label outside the classes, a loss that selects no pixel); `op` names the operation.
    #[error("{op}: {msg}")]
    Training {
        /// The operation, e.g. `batch_norm_train`.
        op: String,
        /// What is wrong.
        msg: String,
    },
    /// A scan of a training or validation set has no ground truth beside it.
    #[error("{}: no ground truth: training needs its labels in {} (or in ../labels/ beside a velodyne/ folder, the SemanticKITTI layout)", scan.display(), expected.display())]
    NoGroundTruth {
        /// The scan.
        scan: PathBuf,
        /// Where its labels were looked for first.
        expected: PathBuf,
    },
    /// A training run's folder cannot be used as asked: `--out` onto an existing run, `--resume`
    /// of a folder that is not a run, of a finished run, or over files the run did not write.
    #[error("{}: {msg}", path.display())]
    RunFolder {
        /// The folder, or the file in it that is in the way.
        path: PathBuf,
        /// What is wrong and what to do.
        msg: String,
    },
    /// Training stopped at a step whose loss, or whose updated weights, are not finite; nothing of
    /// that step was saved.
    #[error("step {step} (epoch {epoch}): {what} on the batch of {}; training stopped, {}", scans.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "), match kept { Some(k) => format!("the last good checkpoint is {}", k.display()), None => "no checkpoint was written yet".to_string() })]
    NonFiniteLoss {
        /// The step (1-based).
        step: u64,
        /// Its epoch (1-based).
        epoch: u64,
        /// What is not finite: "the loss is not finite", "the weights after its update are not finite".
        what: String,
        /// The batch's scans.
        scans: Vec<PathBuf>,
        /// The run's last complete checkpoint.
        kept: Option<PathBuf>,
    },
    /// The ROS 2 node's middleware (Zenoh) failed.
    #[error("ROS 2 node: {0}")]
    Ros(String),
    /// An internal invariant of fidnet failed: a bug, never the user's input.
    #[error("internal error (please report): {0}")]
    Internal(String),
}

/// Result with the crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    /// A wgpu error with what fidnet was doing.
    pub fn wgpu(
        context: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Error::Wgpu {
            context: context.into(),
            source: Box::new(source),
        }
    }
    /// A shape mismatch on `what`.
    pub fn shape(what: impl Into<String>, expected: impl ToString, found: impl ToString) -> Self {
        Error::ShapeMismatch {
            what: what.into(),
            expected: expected.to_string(),
            found: found.to_string(),
        }
    }
    /// A format error on `path`.
    pub fn format(path: &Path, msg: impl Into<String>) -> Self {
        Error::Format {
            path: path.to_path_buf(),
            msg: msg.into(),
        }
    }
}
