//! The pure-Rust CPU reference of the network: clear code, multithreaded, walking the same
//! [`crate::model::Network`] description as the GPU executor.

pub mod conv;
pub mod forward;

pub use forward::{forward, CpuForward, FeatureMap};
