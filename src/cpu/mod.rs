//! The CPU executors of the network, both walking the same [`crate::model::Network`] description as
//! the GPU executor: the pure-Rust reference (plain direct convolution, what `fidnet verify` and the
//! golden tests compare against) and the fast executor ([`fast`]: Winograd, blocked layouts, fused
//! epilogues).

pub mod conv;
pub mod fast;
pub mod forward;

pub use fast::{FastCpuNetwork, FastOptions};
pub use forward::{forward, CpuForward, FeatureMap};

use crate::error::Result;
use crate::model::Model;
use crate::projection::InputTensor;

/// Which CPU executor runs the network.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CpuExecutor {
    /// The reference: direct convolution on planar tensors, concatenation materialised.
    Reference,
    /// [`FastCpuNetwork`].
    #[default]
    Fast,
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
    /// Prepares `executor` for `model`.
    pub fn new(executor: CpuExecutor, model: &Model) -> Result<PreparedCpu> {
        Ok(match executor {
            CpuExecutor::Reference => PreparedCpu::Reference,
            CpuExecutor::Fast => PreparedCpu::Fast(Box::new(FastCpuNetwork::new(model)?)),
        })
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
