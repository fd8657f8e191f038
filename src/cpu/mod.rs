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
