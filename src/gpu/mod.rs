//! GPU executor: WGSL compute passes on wgpu. Each kernel in `shaders/` has a CPU twin in the
//! `projection`, `cpu` or `postprocess` module that the tests compare it with.
//!
//! The embedding API is [`GpuContext`], [`segmenter`] (the whole pipeline into an application's
//! encoder), [`projection`], [`network`] and [`postprocess`] (the stages alone), [`tune`] (the tune
//! cache), [`dispatch`] (the frame listing and buffer registry) and [`export`] (a frame plan for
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

internal_modules!(conv, kernels, layers, placement, plan, tuning, twins);

mod compile;
mod context;
pub mod dispatch;
pub mod export;
#[cfg_attr(not(feature = "internals"), allow(dead_code))]
pub(crate) mod host_struct;
pub mod network;
pub mod postprocess;
pub mod precision;
pub mod projection;
mod registry;
pub mod segmenter;
pub mod tune;

pub use compile::DUMP_SHADERS_ENV;
pub use context::{list_adapters, wanted_features, GpuContext, Region, TimestampQueries};
// The vocabulary the public modules speak (a tuned layer's shape and algorithm).
pub use conv::{ConvShape, ConvVariant};
pub use precision::Precision;
pub use tuning::{TuneKey, TuneTable};
