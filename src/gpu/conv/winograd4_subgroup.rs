//! `winograd-f4-subgroup`: the F(4×4, 3×3) Winograd of [`super::winograd4`] with its 36 GEMMs on
//! `conv_subgroup.wgsl`'s 1×1 path ([`super::subgroup`]), where the device has a fixed subgroup size.

use super::subgroup::{fixed_subgroup_size, gemm_1x1};
use super::variant::ConvVariant;
use super::winograd4::WinogradF4;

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
