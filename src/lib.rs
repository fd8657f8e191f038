//! fidnet: FIDNet LiDAR semantic segmentation on wgpu (WGSL compute) with a pure-Rust CPU reference.
//!
//! The crate by what each room is (ARCHITECTURE.md walks them):
//! - vocabulary: [`error`], [`limits`], [`classes`], [`sensor`], [`model`] (the one description of
//!   the network every executor walks, its weights and shapes);
//! - [`io`]: scans and labels in, labels and arrays out, the file-safety rules and batches;
//! - [`stages`]: the CPU definitions of the stages around the network (spherical projection,
//!   post-processing), which the GPU frame mirrors;
//! - executors: [`cpu`] (the reference and the fast path) and [`gpu`] (WGSL compute passes);
//! - [`pipeline`]: the front door every front end (binary, Python, page exporter) uses;
//! - [`tools`]: benchmarks, evaluation, parity checks and pictures, over the front door;
//! - [`train`]: the reference backward of every operation of the network and the authors' loss,
//!   and the optimizers;
//! - [`ros`]: ROS 2 bags and the node.
#![warn(missing_docs)]
pub mod classes;
pub mod cpu;
pub mod error;
pub mod gpu;
pub mod io;
pub mod limits;
pub mod model;
pub mod pipeline;
pub mod ros;
pub mod sensor;
pub mod stages;
pub mod tools;
pub mod train;

pub use error::{Error, Result};
