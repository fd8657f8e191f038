//! One file per convolution algorithm: what it is (a `ConvAlgorithm`), the shader families it owns
//! (their prelude, overrides and labels) and its dispatches. A new variant is a new file here and
//! one line in [`super::algorithms`].

pub mod coop;
pub mod direct;
pub mod subgroup;
pub mod winograd2;
pub mod winograd4;
pub mod winograd4_subgroup;
