//! The CPU executors of the network, both walking the same [`crate::model::Network`] description as
//! the GPU executor: the pure-Rust reference (plain direct convolution, what `fidnet verify` and the
//! golden tests compare against) and the fast executor ([`fast`]: Winograd, blocked layouts, fused
//! epilogues).

pub mod conv;
pub mod fast;
pub mod forward;
pub mod winograd;

pub use fast::bf16::Bf16Kernel;
pub use fast::{FastCpuNetwork, FastOptions};
pub use forward::{forward, CpuForward, FeatureMap};

use crate::error::{Error, Result};
use crate::model::Model;
use crate::stages::projection::InputTensor;

/// Which CPU executor runs the network.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CpuExecutor {
    /// The reference: direct convolution on planar tensors, concatenation materialised.
    Reference,
    /// [`FastCpuNetwork`].
    #[default]
    Fast,
}

/// The arithmetic of the CPU executor's GEMMs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CpuPrecision {
    /// f32 throughout.
    #[default]
    F32,
    /// bf16 inputs and weights with f32 sums, on this kernel (fast executor only; never chosen
    /// unless asked for).
    Bf16(Bf16Kernel),
}

impl CpuPrecision {
    /// bf16 on the fastest kernel this CPU has, or the error naming what is missing.
    pub fn bf16() -> Result<CpuPrecision> {
        Bf16Kernel::best()
            .map(CpuPrecision::Bf16)
            .ok_or_else(|| fast::bf16_missing("AMX-BF16 or AVX512-BF16"))
    }

    /// The bf16 kernel it runs, if any.
    pub fn bf16_kernel(self) -> Option<Bf16Kernel> {
        match self {
            CpuPrecision::F32 => None,
            CpuPrecision::Bf16(k) => Some(k),
        }
    }

    /// The fast executor's default options for this arithmetic.
    pub fn fast_options(self) -> FastOptions {
        FastOptions {
            bf16: self.bf16_kernel(),
            ..FastOptions::default()
        }
    }

    /// `f32`, `bf16 (AMX-BF16)` …, for reports.
    pub fn describe(self) -> String {
        match self {
            CpuPrecision::F32 => "f32".into(),
            CpuPrecision::Bf16(k) => format!("bf16 ({} kernel, f32 sums)", k.name()),
        }
    }
}

/// How the network runs on the CPU: the executor, its arithmetic and its measured kernel choices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CpuSetup {
    /// The executor.
    pub executor: CpuExecutor,
    /// Its arithmetic (bf16 needs the fast executor).
    pub precision: CpuPrecision,
    /// The fast executor's tuned choices for this CPU (`fast::tune`); none: its defaults.
    pub tuning: Option<std::sync::Arc<fast::tune::CpuTuning>>,
}

/// Runs `model` on `input` with `executor` (for one frame; to run many, prepare a
/// [`FastCpuNetwork`] once, which packs and transforms the weights, and call its `forward`).
pub fn run(executor: CpuExecutor, model: &Model, input: &InputTensor) -> Result<CpuForward> {
    match executor {
        CpuExecutor::Reference => forward(model, input, false),
        CpuExecutor::Fast => FastCpuNetwork::new(model)?.forward(input, false),
    }
}

/// A CPU executor prepared for one model (the fast one with its packed, transformed weights), to run
/// many frames.
#[derive(Debug)]
pub enum PreparedCpu {
    /// The reference.
    Reference,
    /// The fast executor.
    Fast(Box<FastCpuNetwork>),
}

impl PreparedCpu {
    /// Prepares `executor` for `model` in f32.
    pub fn new(executor: CpuExecutor, model: &Model) -> Result<PreparedCpu> {
        Self::with_setup(
            CpuSetup {
                executor,
                ..CpuSetup::default()
            },
            model,
        )
    }

    /// Prepares the executor and precision of `setup` for `model`; bf16 on the reference, or on
    /// a CPU without the kernel, is an error.
    pub fn with_setup(setup: CpuSetup, model: &Model) -> Result<PreparedCpu> {
        let bf16 = setup.precision.bf16_kernel();
        Ok(match setup.executor {
            CpuExecutor::Reference if bf16.is_some() => {
                return Err(Error::InvalidSetting(
                    "bf16 runs on the fast CPU executor only; the reference stays f32".into(),
                ))
            }
            CpuExecutor::Reference => PreparedCpu::Reference,
            CpuExecutor::Fast => {
                let options = setup.precision.fast_options();
                let tuning = setup.tuning.as_deref();
                PreparedCpu::Fast(Box::new(FastCpuNetwork::with_tuning(
                    model, options, tuning,
                )?))
            }
        })
    }

    /// The arithmetic it runs.
    pub fn precision(&self) -> CpuPrecision {
        match self {
            PreparedCpu::Fast(f) => f
                .options()
                .bf16
                .map_or(CpuPrecision::F32, CpuPrecision::Bf16),
            PreparedCpu::Reference => CpuPrecision::F32,
        }
    }

    /// How many layers run a tuned kernel choice (0 on the reference).
    pub fn tuned_layers(&self) -> usize {
        match self {
            PreparedCpu::Fast(f) => f.tuned_layers(),
            PreparedCpu::Reference => 0,
        }
    }

    /// Which executor this is.
    pub fn executor(&self) -> CpuExecutor {
        match self {
            PreparedCpu::Reference => CpuExecutor::Reference,
            PreparedCpu::Fast(_) => CpuExecutor::Fast,
        }
    }

    /// Runs the network on `input` (`model` must be the one prepared for).
    pub fn forward(
        &self,
        model: &Model,
        input: &InputTensor,
        keep_stages: bool,
    ) -> Result<CpuForward> {
        match self {
            PreparedCpu::Reference => forward(model, input, keep_stages),
            PreparedCpu::Fast(f) => f.forward(input, keep_stages),
        }
    }
}
