//! GPU executor: WGSL compute passes on wgpu. Each kernel in `shaders/` has a CPU twin in the
//! `projection`, `cpu` or `postprocess` module that the tests compare it with.

mod compile;
mod context;
pub mod conv;
pub mod dispatch;
pub(crate) mod host_struct;
pub mod kernels;
pub mod layers;
pub mod network;
pub mod placement;
pub mod plan;
pub mod postprocess;
pub mod precision;
pub mod projection;
pub mod segmenter;
pub mod tune;
pub mod tuning;
pub mod twins;

pub use compile::DUMP_SHADERS_ENV;
pub use context::{list_adapters, wanted_features, GpuContext, Region, TimestampQueries};
pub use conv::{coop, winograd4};
pub use precision::Precision;
