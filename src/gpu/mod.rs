//! GPU executor: WGSL compute passes on wgpu. Each kernel in `shaders/` has a CPU twin in the
//! `projection`, `cpu` or `postprocess` module that the tests compare it with.
//!
//! The embedding API is [`GpuContext`], [`segmenter`] (the whole pipeline into an application's
//! encoder), [`projection`] and [`postprocess`] (the stages alone) and [`dispatch`] (the frame
//! listing and buffer registry). The other modules are the executor's internals: public only so that
//! the integration tests, benches and the CLI can reach them, hidden from the documentation and not
//! a stable interface.

mod compile;
mod context;
#[doc(hidden)]
pub mod conv;
pub mod dispatch;
pub mod export;
pub(crate) mod host_struct;
#[doc(hidden)]
pub mod kernels;
#[doc(hidden)]
pub mod layers;
#[doc(hidden)]
pub mod network;
#[doc(hidden)]
pub mod placement;
#[doc(hidden)]
pub mod plan;
pub mod postprocess;
pub mod precision;
pub mod projection;
pub mod segmenter;
#[doc(hidden)]
pub mod tune;
#[doc(hidden)]
pub mod tuning;
#[doc(hidden)]
pub mod twins;

pub use compile::DUMP_SHADERS_ENV;
pub use context::{list_adapters, wanted_features, GpuContext, Region, TimestampQueries};
pub use conv::{coop, winograd4};
pub use precision::Precision;
