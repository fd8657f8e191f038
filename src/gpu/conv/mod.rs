//! GPU convolution: 1×1 (pad 0) and 3×3 (pad 1) kernels, stride 1 or 2, with a fused epilogue (bias,
//! residual, LeakyReLU, accumulate), on channel-blocked C4HW4 tensors, computed by one of several
//! algorithms ([`ConvVariant`], chosen per layer by `fidnet tune`).
//!
//! The files:
//! - vocabulary (leaves): [`variant`] ([`ConvVariant`]), [`interface`] (the uniform block, flags,
//!   binding names and tile constants the kernels' prelude is written from), [`family`] (a conv
//!   kernel as the kernel set sees it: [`family::ConvShaderFamily`] and its parameters); the shape
//!   is [`crate::model::shape::ConvShape`];
//! - what every variant is made of: [`call`] (a call's description, validated sizes, bind groups by
//!   name, the prepared [`ConvCall`]), [`weights`] (packed weights, C4HW4 helpers), `algorithm`
//!   (the `ConvAlgorithm` trait);
//! - [`algo`]: one file per algorithm, each with its shaders' families: `direct` (four workgroup
//!   tiles of `conv.wgsl`), `subgroup`, `winograd2` (the fused F(2×2) family), `winograd4` (F(4×4)
//!   as transforms + GEMMs), `winograd4_subgroup`, `coop` (cooperative matrices);
//! - [`algorithms`]: the list of algorithms the tuner and the planner iterate (and `Kernel::all`);
//! - [`pipelines`]: [`ConvPipelines`], which prepares a call with its weights' algorithm;
//! - [`rule`]: the variant a layer runs without a tuned choice (from the adapter's traits and the
//!   layer's shape);
//! - [`tune`]: the tuner that times the algorithms per layer, and its cache ([`tune::table`]).
//!
//! Everything that can be made ahead of time is: [`ConvPipelines`] once per device and precision,
//! [`ConvWeights`] once per layer, [`ConvCall`] (bind groups, uniforms, grids) once per layer and
//! buffer assignment, so that a frame only records `set_pipeline` / `set_bind_group` / `dispatch`.
//!
//! Tensors larger than one storage binding are held as several buffers ("chunks"), each a contiguous
//! range of channel blocks. A conv over a chunked input is one call per input chunk, all but the first
//! with `accumulate`, and only the last with `epilogue` (bias, residual, activation); a chunked output
//! is one call per output chunk (`out_channels`).

pub mod algo;
pub(crate) mod algorithm;
pub mod algorithms;
pub mod call;
pub mod family;
pub mod interface;
pub mod pipelines;
pub mod rule;
pub mod tune;
pub mod variant;
pub mod weights;

pub use call::{ConvArgs, ConvCall, ConvKernel, ConvRegions, ConvRequest, ConvSpec};
pub use algo::direct::NARROW_COUT;
pub use interface::{DirectTile, TILE_CHANNELS, TILE_PIXELS};
pub use pipelines::ConvPipelines;
pub use crate::model::shape::{conv_out_size, ConvShape};
pub use algo::subgroup::{fixed_subgroup_of, fixed_subgroup_size};
pub use variant::ConvVariant;
pub use weights::{
    activation_bytes, from_blocked, pack_weights, read_blocked, read_blocked_at, to_blocked,
    upload_blocked, ConvWeights, LayerWeights,
};
pub use algo::winograd2::pack_winograd_weights;
// Every GPU module names it `crate::gpu::device::precision::Precision`; this path is kept for the
// front ends.
pub use crate::gpu::device::precision::Precision;
