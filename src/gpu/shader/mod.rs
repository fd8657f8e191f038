//! WGSL as the host sees it: the kernel set and how each kernel's source is composed from
//! `shaders/` ([`kernels`]), the structs shared with the shaders and their checked layouts
//! ([`host_struct`], [`twins`]).

pub mod host_struct;
pub mod kernels;
pub mod twins;
