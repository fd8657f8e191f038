//! The closed set of training kernels (`shaders/train/`): each one's root file, binding names and
//! the constants the host shares with it. [`crate::gpu::shader::kernels::Kernel::Train`] wraps one;
//! the kernel registry asks it here. A leaf: it imports nothing of the crate, so the registry (a
//! floor below) may name it without a circle.

/// Values of one channel a BatchNorm tile reduces (4 per invocation of a 256-wide workgroup).
pub const BN_TILE: u32 = 1024;
/// Side of the train-mode convolution kernels' workgroup tile (pixels or channels): 64 × 64 outputs, 4 × 4
/// per invocation. Fixed by the kernels' 16 × 16 invocation roles (`conv_grad.wgsl`); shared so the
/// host's grids and the kernels' tile origins agree.
pub const GRAD_TILE: u32 = 64;
/// Depth of one step of the convolution gradients' reduction (values of K staged per step; one per
/// row of 16 invocations, so fixed like [`GRAD_TILE`]).
pub const GRAD_STEP: u32 = 16;
/// Buckets of one pass of the Lovász radix sort (4-bit digits; `lovasz_digits.wgsl` packs exactly
/// this many 16-bit counters).
pub const LOVASZ_DIGITS: u32 = 16;
/// `sgd.wgsl`'s flag: keep a momentum buffer.
pub const SGD_FLAG_MOMENTUM: u32 = 1;
/// `sgd.wgsl`'s flag: the momentum buffer starts as this step's gradient.
pub const SGD_FLAG_FIRST: u32 = 2;
/// `sgd.wgsl`'s flag: Nesterov momentum.
pub const SGD_FLAG_NESTEROV: u32 = 4;

/// One training kernel (all f32, planar `[B][C][H][W]` tensors as `crate::train` holds them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TrainKernel {
    /// `leaky_relu_backward.wgsl`.
    LeakyReluBackward,
    /// `add_into.wgsl`: a gradient copied or added into another (the residual add's backward).
    AddInto,
    /// `channel_slice.wgsl`: a slice of channels copied or added out (the concatenation's backward).
    ChannelSlice,
    /// `adamw.wgsl`.
    AdamW,
    /// `sgd.wgsl`.
    Sgd,
    /// `bn_stats_tiles.wgsl`: count, mean and squared deviations of each tile of a channel.
    BnStatsTiles,
    /// `bn_stats_merge.wgsl`: a channel's tiles merged into its mean, variance and 1/√(var + ε).
    BnStatsMerge,
    /// `bn_running_stats.wgsl`.
    BnRunningStats,
    /// `bn_normalise.wgsl`.
    BnNormalise,
    /// `bn_grad_tiles.wgsl`: Σ dy and Σ dy·x̂ of each tile of a channel.
    BnGradTiles,
    /// `bn_grad_merge.wgsl`: a channel's tiles summed into dγ and dβ.
    BnGradMerge,
    /// `bn_input_grad.wgsl`.
    BnInputGrad,
    /// `upsample_backward.wgsl`.
    UpsampleBackward,
    /// `conv_forward.wgsl`: the convolution with its bias, unfolded (train mode).
    ConvForward,
    /// `conv_data_grad.wgsl`.
    ConvDataGrad,
    /// `conv_weight_grad.wgsl`: one chunk of pixels' share of the weight gradient.
    ConvWeightGrad,
    /// `conv_weight_grad_sum.wgsl`: the chunks' shares summed in order.
    ConvWeightGradSum,
    /// `channel_sum.wgsl`: each channel's sum (the convolution's bias gradient).
    ChannelSum,
    /// `softmax_cross_entropy.wgsl`.
    SoftmaxCrossEntropy,
    /// `hardest_histogram.wgsl`: one radix-select pass's histogram of the pixel losses' keys.
    HardestHistogram,
    /// `hardest_digit.wgsl`: the pass's digit decided.
    HardestDigit,
    /// `hardest_ties.wgsl`: each block's ties at the k-th largest loss.
    HardestTies,
    /// `hardest_offsets.wgsl`: the ties before each block (a prefix sum).
    HardestOffsets,
    /// `hardest_choose.wgsl`: the chosen pixels and each block's sum of their losses.
    HardestChoose,
    /// `hardest_loss.wgsl`: the mean of the chosen losses.
    HardestLoss,
    /// `hardest_apply.wgsl`: the gradient kept at the chosen pixels only.
    HardestApply,
    /// `lovasz_errors.wgsl`: each class's error keys and pixel indices, the sort's input.
    LovaszErrors,
    /// `lovasz_digit_counts.wgsl`: one radix pass's digit counts per block.
    LovaszDigitCounts,
    /// `lovasz_scan.wgsl`: an exclusive prefix sum of each row of counts, and its total.
    LovaszScan,
    /// `lovasz_scatter.wgsl`: one radix pass's stable moves.
    LovaszScatter,
    /// `lovasz_fg_counts.wgsl`: the foreground entries per block of the sorted rows.
    LovaszFgCounts,
    /// `lovasz_grad.wgsl`: the Lovász gradient, the probabilities' gradient, the loss per block.
    LovaszGrad,
    /// `lovasz_loss.wgsl`: the loss over the present classes.
    LovaszLoss,
    /// `softmax_backward.wgsl`: the softmax's backward, scaled, written or added.
    SoftmaxBackward,
}

impl TrainKernel {
    /// Every training kernel.
    pub const ALL: [TrainKernel; 34] = [
        TrainKernel::LeakyReluBackward,
        TrainKernel::AddInto,
        TrainKernel::ChannelSlice,
        TrainKernel::AdamW,
        TrainKernel::Sgd,
        TrainKernel::BnStatsTiles,
        TrainKernel::BnStatsMerge,
        TrainKernel::BnRunningStats,
        TrainKernel::BnNormalise,
        TrainKernel::BnGradTiles,
        TrainKernel::BnGradMerge,
        TrainKernel::BnInputGrad,
        TrainKernel::UpsampleBackward,
        TrainKernel::ConvForward,
        TrainKernel::ConvDataGrad,
        TrainKernel::ConvWeightGrad,
        TrainKernel::ConvWeightGradSum,
        TrainKernel::ChannelSum,
        TrainKernel::SoftmaxCrossEntropy,
        TrainKernel::HardestHistogram,
        TrainKernel::HardestDigit,
        TrainKernel::HardestTies,
        TrainKernel::HardestOffsets,
        TrainKernel::HardestChoose,
        TrainKernel::HardestLoss,
        TrainKernel::HardestApply,
        TrainKernel::LovaszErrors,
        TrainKernel::LovaszDigitCounts,
        TrainKernel::LovaszScan,
        TrainKernel::LovaszScatter,
        TrainKernel::LovaszFgCounts,
        TrainKernel::LovaszGrad,
        TrainKernel::LovaszLoss,
        TrainKernel::SoftmaxBackward,
    ];

    /// The kernel's name (its file's stem; also its pipeline label).
    pub fn name(self) -> &'static str {
        match self {
            TrainKernel::LeakyReluBackward => "leaky_relu_backward",
            TrainKernel::AddInto => "add_into",
            TrainKernel::ChannelSlice => "channel_slice",
            TrainKernel::AdamW => "adamw",
            TrainKernel::Sgd => "sgd",
            TrainKernel::BnStatsTiles => "bn_stats_tiles",
            TrainKernel::BnStatsMerge => "bn_stats_merge",
            TrainKernel::BnRunningStats => "bn_running_stats",
            TrainKernel::BnNormalise => "bn_normalise",
            TrainKernel::BnGradTiles => "bn_grad_tiles",
            TrainKernel::BnGradMerge => "bn_grad_merge",
            TrainKernel::BnInputGrad => "bn_input_grad",
            TrainKernel::UpsampleBackward => "upsample_backward",
            TrainKernel::ConvForward => "conv_forward",
            TrainKernel::ConvDataGrad => "conv_data_grad",
            TrainKernel::ConvWeightGrad => "conv_weight_grad",
            TrainKernel::ConvWeightGradSum => "conv_weight_grad_sum",
            TrainKernel::ChannelSum => "channel_sum",
            TrainKernel::SoftmaxCrossEntropy => "softmax_cross_entropy",
            TrainKernel::HardestHistogram => "hardest_histogram",
            TrainKernel::HardestDigit => "hardest_digit",
            TrainKernel::HardestTies => "hardest_ties",
            TrainKernel::HardestOffsets => "hardest_offsets",
            TrainKernel::HardestChoose => "hardest_choose",
            TrainKernel::HardestLoss => "hardest_loss",
            TrainKernel::HardestApply => "hardest_apply",
            TrainKernel::LovaszErrors => "lovasz_errors",
            TrainKernel::LovaszDigitCounts => "lovasz_digit_counts",
            TrainKernel::LovaszScan => "lovasz_scan",
            TrainKernel::LovaszScatter => "lovasz_scatter",
            TrainKernel::LovaszFgCounts => "lovasz_fg_counts",
            TrainKernel::LovaszGrad => "lovasz_grad",
            TrainKernel::LovaszLoss => "lovasz_loss",
            TrainKernel::SoftmaxBackward => "softmax_backward",
        }
    }

    /// The root file (with its imports) in `shaders/`.
    pub fn roots(self) -> &'static [&'static str] {
        match self {
            TrainKernel::LeakyReluBackward => &["train/leaky_relu_backward.wgsl"],
            TrainKernel::AddInto => &["train/add_into.wgsl"],
            TrainKernel::ChannelSlice => &["train/channel_slice.wgsl"],
            TrainKernel::AdamW => &["train/adamw.wgsl"],
            TrainKernel::Sgd => &["train/sgd.wgsl"],
            TrainKernel::BnStatsTiles => &["train/bn_stats_tiles.wgsl"],
            TrainKernel::BnStatsMerge => &["train/bn_stats_merge.wgsl"],
            TrainKernel::BnRunningStats => &["train/bn_running_stats.wgsl"],
            TrainKernel::BnNormalise => &["train/bn_normalise.wgsl"],
            TrainKernel::BnGradTiles => &["train/bn_grad_tiles.wgsl"],
            TrainKernel::BnGradMerge => &["train/bn_grad_merge.wgsl"],
            TrainKernel::BnInputGrad => &["train/bn_input_grad.wgsl"],
            TrainKernel::UpsampleBackward => &["train/upsample_backward.wgsl"],
            TrainKernel::ConvForward => &["train/conv_forward.wgsl"],
            TrainKernel::ConvDataGrad => &["train/conv_data_grad.wgsl"],
            TrainKernel::ConvWeightGrad => &["train/conv_weight_grad.wgsl"],
            TrainKernel::ConvWeightGradSum => &["train/conv_weight_grad_sum.wgsl"],
            TrainKernel::ChannelSum => &["train/channel_sum.wgsl"],
            TrainKernel::SoftmaxCrossEntropy => &["train/softmax_cross_entropy.wgsl"],
            TrainKernel::HardestHistogram => &["train/hardest_histogram.wgsl"],
            TrainKernel::HardestDigit => &["train/hardest_digit.wgsl"],
            TrainKernel::HardestTies => &["train/hardest_ties.wgsl"],
            TrainKernel::HardestOffsets => &["train/hardest_offsets.wgsl"],
            TrainKernel::HardestChoose => &["train/hardest_choose.wgsl"],
            TrainKernel::HardestLoss => &["train/hardest_loss.wgsl"],
            TrainKernel::HardestApply => &["train/hardest_apply.wgsl"],
            TrainKernel::LovaszErrors => &["train/lovasz_errors.wgsl"],
            TrainKernel::LovaszDigitCounts => &["train/lovasz_digit_counts.wgsl"],
            TrainKernel::LovaszScan => &["train/lovasz_scan.wgsl"],
            TrainKernel::LovaszScatter => &["train/lovasz_scatter.wgsl"],
            TrainKernel::LovaszFgCounts => &["train/lovasz_fg_counts.wgsl"],
            TrainKernel::LovaszGrad => &["train/lovasz_grad.wgsl"],
            TrainKernel::LovaszLoss => &["train/lovasz_loss.wgsl"],
            TrainKernel::SoftmaxBackward => &["train/softmax_backward.wgsl"],
        }
    }

    /// The names of its bindings by number, as its WGSL declares them.
    pub fn bindings(self) -> &'static [&'static str] {
        match self {
            TrainKernel::LeakyReluBackward => &["P", "y", "dy", "dx"],
            TrainKernel::AddInto => &["P", "src", "dst"],
            TrainKernel::ChannelSlice => &["P", "src", "dst"],
            TrainKernel::AdamW => &["P", "grad", "param", "exp_avg", "exp_avg_sq"],
            TrainKernel::Sgd => &["P", "grad", "param", "momentum_buffer"],
            TrainKernel::BnStatsTiles => &["P", "x", "tiles"],
            TrainKernel::BnStatsMerge => &["P", "tiles", "stats"],
            TrainKernel::BnRunningStats => &["P", "stats", "running_mean", "running_var"],
            TrainKernel::BnNormalise => &["P", "x", "stats", "gamma", "beta", "y"],
            TrainKernel::BnGradTiles => &["P", "x", "dy", "stats", "sums"],
            TrainKernel::BnGradMerge => &["P", "sums", "dgamma", "dbeta"],
            TrainKernel::BnInputGrad => &["P", "x", "dy", "stats", "gamma", "dgamma", "dbeta", "dx"],
            TrainKernel::UpsampleBackward => &["P", "dy", "dx"],
            TrainKernel::ConvForward => &["P", "x", "weight", "bias", "y"],
            TrainKernel::ConvDataGrad => &["P", "dy", "weight", "dx"],
            TrainKernel::ConvWeightGrad => &["P", "x", "dy", "partial"],
            TrainKernel::ConvWeightGradSum => &["P", "partial", "dw"],
            TrainKernel::ChannelSum => &["P", "x", "sums"],
            TrainKernel::SoftmaxCrossEntropy => &[
                "P", "logits", "labels", "mask", "weights", "losses", "grad", "probs",
            ],
            TrainKernel::HardestHistogram => &["P", "losses", "state", "histogram"],
            TrainKernel::HardestDigit => &["P", "histogram", "state"],
            TrainKernel::HardestTies => &["P", "losses", "state", "tie_counts"],
            TrainKernel::HardestOffsets => &["P", "tie_counts", "tie_offsets"],
            TrainKernel::HardestChoose => &["P", "losses", "state", "tie_offsets", "chosen", "loss_sums"],
            TrainKernel::HardestLoss => &["P", "loss_sums", "loss"],
            TrainKernel::HardestApply => &["P", "chosen", "grad"],
            TrainKernel::LovaszErrors => &["P", "probs", "labels", "keys", "pixels"],
            TrainKernel::LovaszDigitCounts => &["P", "keys", "counts"],
            TrainKernel::LovaszScan => &["P", "values", "totals"],
            TrainKernel::LovaszScatter => &[
                "P", "keys_in", "pixels_in", "offsets", "keys_out", "pixels_out",
            ],
            TrainKernel::LovaszFgCounts => &["P", "labels", "pixels", "fg_counts"],
            TrainKernel::LovaszGrad => &[
                "P", "probs", "labels", "pixels", "fg_offsets", "class_pixels", "grad", "loss_sums",
            ],
            TrainKernel::LovaszLoss => &["P", "class_pixels", "loss_sums", "loss"],
            TrainKernel::SoftmaxBackward => &["P", "probs", "dprobs", "grad"],
        }
    }

    /// Constants the host shares with the kernel (generated into its prelude).
    pub fn shared_constants(self) -> Vec<(&'static str, u32)> {
        match self {
            TrainKernel::Sgd => vec![
                ("SGD_FLAG_MOMENTUM", SGD_FLAG_MOMENTUM),
                ("SGD_FLAG_FIRST", SGD_FLAG_FIRST),
                ("SGD_FLAG_NESTEROV", SGD_FLAG_NESTEROV),
            ],
            TrainKernel::BnStatsTiles | TrainKernel::BnGradTiles => vec![("BN_TILE", BN_TILE)],
            TrainKernel::ConvForward
            | TrainKernel::ConvDataGrad
            | TrainKernel::ConvWeightGrad
            | TrainKernel::ConvWeightGradSum => vec![
                ("GRAD_TILE", GRAD_TILE),
                ("GRAD_STEP", GRAD_STEP),
            ],
            TrainKernel::LovaszDigitCounts | TrainKernel::LovaszScatter => {
                vec![("DIGITS", LOVASZ_DIGITS)]
            }
            _ => vec![],
        }
    }
}
