//! The implicit-GEMM convolution on subgroups (`shaders/conv_subgroup.wgsl`, `subgroup-4x32`): one
//! subgroup per workgroup, [`SUBGROUP_LANE_PIXELS`] pixels per lane × 32 output channels, the weights
//! shared between lanes by subgroup shuffles instead of workgroup memory, no barrier. It reads the
//! direct weight layout. Only where the device has subgroups of one fixed size of 8–64.

use super::algorithm::{CallPlan, ConvAlgorithm, ConvEnv, WeightLayout};
use super::call::{invalid, ConvCall};
use super::direct::GemmKernel;
use super::interface::{SUBGROUP_BLOCKS, SUBGROUP_LANE_PIXELS, SUBGROUP_SIZES};
use super::variant::ConvVariant;
use super::weights::{pack_weights, LayerWeights};
use crate::error::Result;
use crate::gpu::kernels::Kernel;
use crate::gpu::precision::Precision;
use crate::gpu::GpuContext;

#[allow(non_upper_case_globals)]
impl ConvVariant {
    /// `conv_subgroup.wgsl`: implicit GEMM with the direct weight layout, one subgroup per
    /// workgroup, weights shared by subgroup shuffles. Only where `fixed_subgroup_size` is some.
    pub const Subgroup: ConvVariant = ConvVariant::named("subgroup-4x32");
}

/// The device's subgroup size where it has subgroups and the size is fixed and one that
/// `conv_subgroup.wgsl` is built for ([`SUBGROUP_SIZES`]); `None` otherwise (a device whose size
/// varies per pipeline could run the kernel with another lane count than its workgroup).
pub fn fixed_subgroup_size(ctx: &GpuContext) -> Option<u32> {
    let info = ctx.adapter_info.as_ref()?;
    fixed_subgroup_of(
        ctx.features,
        (info.subgroup_min_size, info.subgroup_max_size),
    )
}

/// [`fixed_subgroup_size`] for a device with `features` and subgroup sizes `(min, max)`.
pub fn fixed_subgroup_of(features: wgpu::Features, (min, max): (u32, u32)) -> Option<u32> {
    (features.contains(wgpu::Features::SUBGROUP) && min == max && SUBGROUP_SIZES.contains(&min))
        .then_some(min)
}

/// `conv_subgroup.wgsl` for `kernel` × `stride` and `precision` on `ctx`'s subgroup size, with its
/// tile (one subgroup × [`SUBGROUP_LANE_PIXELS`] pixels, [`SUBGROUP_BLOCKS`] channel blocks).
pub(crate) fn subgroup_kernel(
    ctx: &GpuContext,
    kernel: usize,
    stride: usize,
    precision: Precision,
) -> Result<GemmKernel> {
    let sg = fixed_subgroup_size(ctx)
        .ok_or_else(|| invalid("the subgroup kernels need subgroups of a fixed size of 8-64"))?;
    Ok(GemmKernel {
        kernel: Kernel::ConvSubgroup {
            size: kernel as u8,
            stride: stride as u8,
            precision,
            subgroup: sg as u8,
        },
        pixels: sg as usize * SUBGROUP_LANE_PIXELS,
        channels: SUBGROUP_BLOCKS * 4,
    })
}

/// `conv_subgroup.wgsl`'s 1×1 path on f32: the GEMMs of `winograd-f4-subgroup`.
pub(crate) fn gemm_1x1(env: &ConvEnv<'_>) -> Result<GemmKernel> {
    subgroup_kernel(env.ctx, 1, 1, Precision::F32)
}

/// The `subgroup-4x32` algorithm.
pub(crate) struct Subgroup;

pub(crate) static SUBGROUP: Subgroup = Subgroup;

impl ConvAlgorithm for Subgroup {
    fn variant(&self) -> ConvVariant {
        ConvVariant::Subgroup
    }

    fn runs_on(&self, ctx: &GpuContext) -> bool {
        fixed_subgroup_size(ctx).is_some()
    }

    fn layout(&self) -> WeightLayout {
        WeightLayout::Direct
    }

    fn pack(&self, l: &LayerWeights<'_>) -> Vec<f32> {
        pack_weights(l.weight_oihw, l.cout, l.cin, l.kernel)
    }

    fn kernels(&self, env: &ConvEnv<'_>, k: usize, stride: usize) -> Result<Vec<Kernel>> {
        Ok(vec![
            subgroup_kernel(env.ctx, k, stride, env.precision)?.kernel,
        ])
    }

    fn dispatches(&self, plan: &CallPlan<'_>) -> Result<ConvCall> {
        let (env, k) = (plan.env, plan.weights.kernel());
        let sub = subgroup_kernel(env.ctx, k, plan.spec.stride, env.precision)?;
        // K-steps of two input channel blocks of one tap, as `conv.wgsl`.
        plan.implicit_gemm(sub.kernel, (sub.pixels, sub.channels), 2)
    }
}
