//! `winograd-f4-subgroup`: the F(4×4, 3×3) Winograd of [`crate::gpu::conv::algo::winograd4`] with its 36 GEMMs on
//! `conv_subgroup.wgsl`'s 1×1 path ([`crate::gpu::conv::algo::subgroup`]), where the device has a fixed subgroup size.

use crate::gpu::conv::algo::subgroup::{fixed_subgroup_size, gemm_1x1};
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::algo::winograd4::WinogradF4;

#[allow(non_upper_case_globals)]
impl ConvVariant {
    /// [`ConvVariant::WinogradF4Gemm`] with its 36 GEMMs on `conv_subgroup.wgsl` (3×3 stride 1,
    /// where `fixed_subgroup_size` is some).
    pub const WinogradF4Subgroup: ConvVariant = ConvVariant::named("winograd-f4-subgroup");
}

/// The algorithm.
pub(crate) static WINOGRAD4_SUBGROUP: WinogradF4 = WinogradF4 {
    variant: ConvVariant::WinogradF4Subgroup,
    gemm: gemm_1x1,
    runs_on: |ctx| fixed_subgroup_size(ctx).is_some(),
    owns: &[],
};
