//! The stages around the network, defined on the CPU (the reference the GPU frame is compared
//! with): the spherical [`projection`] of a scan into the network's input image, and the
//! [`postprocess`]ing that carries the image's labels back to every point.

pub mod postprocess;
pub mod projection;
