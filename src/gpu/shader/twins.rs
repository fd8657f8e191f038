//! The Rust twin of every WGSL struct the host writes into a kernel's uniform or storage bindings,
//! with its layout as compiled, for the reflection test (`tests/shaders_validate.rs`), which
//! compares each with the struct naga reflects from the kernel. Nothing imports this file.

use crate::gpu::shader::kernels::Kernel;

/// The host twin of the WGSL struct `wgsl_struct` that `kernel` binds, if the host writes one.
pub fn host_twin(kernel: &Kernel, wgsl_struct: &str) -> Option<HostStruct> {
    use crate::gpu::conv;
    use crate::gpu::frame::{postprocess, projection};
    use crate::gpu::network::layers;
    let twin = match (kernel, wgsl_struct) {
        (k, "Params") if k.is_conv() => conv::interface::params_layout(),
        (Kernel::PackInput(_), "Params") => layers::pack_params_layout(),
        (Kernel::FidUpsampleAdd(_), "Params") => layers::fid_params_layout(),
        (Kernel::FidUpsampleAdd(_), "Source") => layers::fid_source_layout(),
        (Kernel::CopyRows(_), "Params") => layers::copy_rows_layout(),
        (Kernel::Argmax(_), "Params") => layers::argmax_layout(),
        (Kernel::Nla | Kernel::NlaX80, "Params") => postprocess::nla_layout(),
        (Kernel::Knn, "Params") => postprocess::knn_layout(),
        (k, "Params") if Kernel::projection().contains(k) => projection::params_layout(),
        _ => return None,
    };
    Some(twin)
}

pub use crate::gpu::shader::host_struct::{HostMember, HostStruct};
