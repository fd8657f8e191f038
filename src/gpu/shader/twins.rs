//! The Rust twin of every WGSL struct the host writes into a kernel's uniform or storage bindings,
//! with its layout as compiled, for the reflection test (`tests/shaders_validate.rs`), which
//! compares each with the struct naga reflects from the kernel. Nothing imports this file.

use crate::gpu::shader::kernels::Kernel;
use crate::gpu::train::kernels::TrainKernel;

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
        (Kernel::Train(t), _) => return train_twin(*t, wgsl_struct),
        _ => return None,
    };
    Some(twin)
}

/// The host twin of a training kernel's struct.
fn train_twin(kernel: TrainKernel, wgsl_struct: &str) -> Option<HostStruct> {
    use crate::gpu::train::{batchnorm, conv, elementwise, fid, loss, lovasz, optim};
    use TrainKernel as T;
    let bn = matches!(
        kernel,
        T::BnStatsTiles
            | T::BnStatsMerge
            | T::BnRunningStats
            | T::BnNormalise
            | T::BnGradTiles
            | T::BnGradMerge
            | T::BnInputGrad
            | T::ChannelSum
    );
    let hardest = matches!(
        kernel,
        T::HardestHistogram
            | T::HardestDigit
            | T::HardestTies
            | T::HardestOffsets
            | T::HardestChoose
            | T::HardestLoss
            | T::HardestApply
    );
    let lovasz = matches!(
        kernel,
        T::LovaszErrors
            | T::LovaszDigitCounts
            | T::LovaszScan
            | T::LovaszScatter
            | T::LovaszFgCounts
            | T::LovaszGrad
            | T::LovaszLoss
    );
    let twin = match (kernel, wgsl_struct) {
        (_, "Params") if bn => batchnorm::bn_params_layout(),
        (_, "ChannelStats") if bn => batchnorm::channel_stats_layout(),
        (_, "TileMoments") if bn => batchnorm::tile_moments_layout(),
        (_, "GradSums") if bn => batchnorm::grad_sums_layout(),
        (T::LeakyReluBackward, "Params") => elementwise::leaky_params_layout(),
        (T::AddInto, "Params") => elementwise::add_params_layout(),
        (T::ChannelSlice, "Params") => fid::slice_params_layout(),
        (T::UpsampleBackward, "Params") => fid::upsample_params_layout(),
        (T::AdamW, "Params") => optim::adamw_params_layout(),
        (T::Sgd, "Params") => optim::sgd_params_layout(),
        (T::ConvForward | T::ConvDataGrad | T::ConvWeightGrad | T::ConvWeightGradSum, "Params") => {
            conv::conv_params_layout()
        }
        (T::SoftmaxCrossEntropy, "Params") => loss::cross_entropy_params_layout(),
        (_, "Params") if hardest => loss::hardest_params_layout(),
        (_, "SelectState") if hardest => loss::select_state_layout(),
        (_, "Params") if lovasz => lovasz::lovasz_params_layout(),
        (T::SoftmaxBackward, "Params") => loss::softmax_backward_params_layout(),
        _ => return None,
    };
    Some(twin)
}

pub use crate::gpu::shader::host_struct::{HostMember, HostStruct};
