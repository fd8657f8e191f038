//! Tools over the front door ([`crate::pipeline`]): timing ([`mod@bench`]), accuracy against labels
//! ([`eval`]), executor-against-executor checks ([`parity`]) and pictures ([`viz`], labelled
//! with [`glyphs`]).

pub mod bench;
pub mod eval;
pub mod glyphs;
pub mod parity;
pub mod viz;
