//! fidnet: FIDNet LiDAR semantic segmentation on wgpu (WGSL compute) with a pure-Rust CPU reference.
#![warn(missing_docs)]
pub mod batch;
pub mod bench;
pub mod classes;
pub mod cpu;
pub mod error;
pub mod eval;
pub mod fsutil;
pub mod gpu;
pub mod limits;
pub mod model;
pub mod npy;
pub mod output;
pub mod parity;
pub mod pipeline;
pub mod postprocess;
pub mod projection;
pub mod ros;
pub mod scan;
pub mod sensor;
pub mod viz;

pub use error::{Error, Result};
