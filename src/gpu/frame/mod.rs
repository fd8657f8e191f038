//! One frame on the GPU: the spherical [`projection`], the network (in [`super::network`]), the
//! [`postprocess`]ing back to points, and the [`segmenter`] that records them all into one encoder.

pub mod postprocess;
pub mod projection;
pub mod segmenter;
