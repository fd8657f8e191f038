//! The layout of a Rust `#[repr(C)]` struct shared with WGSL, as the compiler laid it out
//! (`offset_of!`, `size_of`), so that a test can compare it with the WGSL struct naga reflects
//! (`tests/shaders_validate.rs`) instead of trusting two hand-written copies. A leaf.

/// One member of a host struct.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HostMember {
    /// Field name (the WGSL member's).
    pub name: &'static str,
    /// Byte offset.
    pub offset: usize,
    /// Byte size.
    pub size: usize,
}

/// A host struct's layout.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HostStruct {
    /// Rust type name.
    pub name: &'static str,
    /// `size_of`.
    pub size: usize,
    /// Members in declaration order.
    pub members: Vec<HostMember>,
}

/// Size of the field `get` reads (a helper of [`host_struct`]).
pub fn field_size<T, F>(_get: fn(&T) -> &F) -> usize {
    std::mem::size_of::<F>()
}

/// `host_struct!(name, Type { a, b, c })` defines `pub(crate) fn name() -> HostStruct`: every
/// listed field's offset and size as compiled (list every field; the reflection test fails on a WGSL
/// member without a twin). The struct itself may stay private to its file.
macro_rules! host_struct {
    ($name:ident, $ty:ident { $($field:ident),* $(,)? }) => {
        /// The layout of the struct as compiled, for the reflection test (`crate::gpu::shader::twins`).
        #[cfg_attr(not(feature = "internals"), allow(dead_code))]
        pub(crate) fn $name() -> $crate::gpu::shader::host_struct::HostStruct {
                $crate::gpu::shader::host_struct::HostStruct {
                    name: concat!(module_path!(), "::", stringify!($ty)),
                    size: ::std::mem::size_of::<$ty>(),
                    members: vec![$($crate::gpu::shader::host_struct::HostMember {
                        name: stringify!($field),
                        offset: ::std::mem::offset_of!($ty, $field),
                        size: $crate::gpu::shader::host_struct::field_size(|s: &$ty| &s.$field),
                    }),*],
                }
        }
    };
}
pub(crate) use host_struct;
