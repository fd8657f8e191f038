//! GPU executor: WGSL compute passes on wgpu. Each kernel in `shaders/` has a CPU twin in the
//! `projection`, `cpu` or `postprocess` module that the tests compare it with.

mod context;
pub mod conv;
pub mod coop;
pub mod dispatch;
pub mod export;
pub mod kernels;
pub mod layers;
pub mod network;
pub mod placement;
pub mod plan;
pub mod postprocess;
pub mod projection;
pub mod segmenter;
pub mod tune;
pub mod winograd4;

pub use context::{list_adapters, wanted_features, GpuContext, Region, TimestampQueries};
