//! The device: `GpuContext` (`context.rs`: adapter, device, queue, limits), how kernels are
//! compiled and cached (`compile.rs`), how a prepared dispatch is recorded ([`dispatch`]), how a
//! frame's steps are played into a command encoder ([`player`]), the
//! buffers a frame binds by name (`buffers.rs`, a leaf) and the activation storage ([`precision`]).

pub(crate) mod buffers;
pub(crate) mod compile;
pub(crate) mod context;
pub mod dispatch;
pub mod player;
pub mod precision;
