//! GPU executor: WGSL compute passes on wgpu. Each kernel in `shaders/` has a CPU twin in
//! `crate::stages` or `crate::cpu` that the tests compare it with.
//!
//! The rooms: [`device`] (context, compilation, dispatch, buffers, precision), `shader` (the kernel
//! set and its WGSL composition, host structs), `conv` (the convolution's vocabulary, `algo/` one
//! file per algorithm, `tune/`), [`network`] (plan, placement, layers, recording), [`frame`]
//! (projection, post-processing, the segmenter), [`export`] (the frame plan for WebGPU hosts) and
//! `train` (the training kernels' host side: each backward op of `crate::train` as dispatches).
//!
//! The embedding API is [`GpuContext`], [`frame::segmenter`] (the whole pipeline into an
//! application's encoder), [`frame::projection`], [`network`] and [`frame::postprocess`] (the stages
//! alone), [`tune`] (the tune cache), [`device::dispatch`] (the frame listing and buffer registry) and
//! [`export`] (a frame plan for
//! WebGPU hosts). Everything else is the executor's internals, private to the crate; fidnet's own
//! tests and benches see them through the `internals` feature (a dev-dependency of the crate on
//! itself turns it on), which is not a stable interface.

/// Declares the executor's internal modules: crate-private, public (and hidden from the
/// documentation) only under the `internals` feature.
macro_rules! internal_modules {
    ($($m:ident),* $(,)?) => {$(
        #[cfg(feature = "internals")]
        #[doc(hidden)]
        pub mod $m;
        // Without the feature, what only the tests and benches reach (CPU twins, layouts, test
        // constructors) is unused; with it, all of it is public.
        #[cfg(not(feature = "internals"))]
        #[allow(dead_code, unused_imports)]
        pub(crate) mod $m;
    )*};
}

internal_modules!(conv, shader, train);

pub mod device;
pub mod export;
pub mod frame;
pub mod network;

pub use conv::tune;
pub use device::compile::DUMP_SHADERS_ENV;
pub use device::context::{list_adapters, wanted_features, GpuContext, Region, TimestampQueries};
// The vocabulary the public modules speak (a tuned layer's shape and algorithm).
pub use conv::rule::{default_variant, AdapterTraits};
pub use conv::tune::table::{TuneKey, TuneTable};
pub use conv::{ConvShape, ConvVariant};
pub use device::precision::Precision;
// A training step's memory plan (`fidnet train --dry-run`), computed without a device.
pub use train::plan::{MemoryByCategory, PlannedBuffer, TrainPlan};
