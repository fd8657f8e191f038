//! The implicit-GEMM convolution on subgroups (`shaders/conv_subgroup.wgsl`, `subgroup-4x32`): one
//! subgroup per workgroup, [`SUBGROUP_LANE_PIXELS`] pixels per lane × 32 output channels, the weights
//! shared between lanes by subgroup shuffles instead of workgroup memory, no barrier. It reads the
//! direct weight layout. Only where the device has subgroups of one fixed size of 8–64.

use crate::gpu::conv::algorithm::{CallPlan, ConvAlgorithm, ConvEnv, WeightLayout};
use crate::gpu::conv::call::{invalid, ConvCall};
use crate::gpu::conv::algo::direct::GemmKernel;
use crate::gpu::conv::interface::{SUBGROUP_BLOCKS, SUBGROUP_LANE_PIXELS, SUBGROUP_SIZES};
use crate::gpu::conv::family::{ConvShader, ConvShaderFamily, ConvShaderParams};
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::{pack_weights, LayerWeights};
use crate::error::Result;
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::device::precision::Precision;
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
        kernel: Kernel::Conv(ConvShader::new(
            &SUBGROUP_SHADER,
            ConvShaderParams::of(kernel, stride, precision).subgroup(sg),
        )),
        pixels: sg as usize * SUBGROUP_LANE_PIXELS,
        channels: SUBGROUP_BLOCKS * 4,
    })
}

/// `conv_subgroup.wgsl`'s 1×1 path on f32: the GEMMs of `winograd-f4-subgroup`.
pub(crate) fn gemm_1x1(env: &ConvEnv<'_>) -> Result<GemmKernel> {
    subgroup_kernel(env.ctx, 1, 1, Precision::F32)
}

/// `conv_subgroup.wgsl`: `size`, `stride`, `precision` as for `conv.wgsl`, one subgroup of
/// `subgroup` lanes (the device's fixed size: 8, 16, 32 or 64) per workgroup.
pub(crate) struct SubgroupShader;

static SUBGROUP_SHADER: SubgroupShader = SubgroupShader;

impl ConvShaderFamily for SubgroupShader {
    fn key(&self) -> &'static str {
        "conv_subgroup"
    }

    fn name(&self) -> &'static str {
        "conv_subgroup"
    }

    fn all(&self) -> Vec<ConvShaderParams> {
        let mut out = vec![];
        for precision in [Precision::F32, Precision::F16] {
            for (size, stride) in ConvShaderParams::SHAPES {
                for subgroup in SUBGROUP_SIZES {
                    out.push(ConvShaderParams::of(size, stride, precision).subgroup(subgroup));
                }
            }
        }
        out
    }

    fn roots(&self) -> &'static [&'static str] {
        &["conv_subgroup.wgsl"]
    }

    fn shared_constants(&self, p: &ConvShaderParams) -> Vec<(&'static str, u32)> {
        let subgroup = u32::from(p.subgroup);
        vec![
            ("SG", subgroup),
            ("SP", SUBGROUP_LANE_PIXELS as u32),
            ("SNB", SUBGROUP_BLOCKS as u32),
            ("SQ", (4 * SUBGROUP_BLOCKS as u32).div_ceil(subgroup)),
        ]
    }

    fn invocations(&self, p: &ConvShaderParams) -> u32 {
        u32::from(p.subgroup)
    }

    fn constants(&self, p: &ConvShaderParams) -> Vec<(&'static str, f64)> {
        vec![("KSIZE", f64::from(p.size)), ("STRIDE", f64::from(p.stride))]
    }

    /// Always unchecked: its private arrays are indexed by constants only and every storage index is
    /// clamped.
    fn runtime_checks(&self, _p: &ConvShaderParams) -> wgpu::ShaderRuntimeChecks {
        wgpu::ShaderRuntimeChecks::unchecked()
    }

    fn identity(&self, p: &ConvShaderParams) -> String {
        let (size, stride, precision, subgroup) = (p.size, p.stride, p.precision, p.subgroup);
        format!("ConvSubgroup {{ size: {size}, stride: {stride}, precision: {precision:?}, subgroup: {subgroup} }}")
    }

    fn label(&self, p: &ConvShaderParams) -> String {
        let (size, stride, precision, sg) = (p.size, p.stride, p.precision, p.subgroup);
        format!("conv subgroup k{size} s{stride} {precision:?} sg{sg}")
    }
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

    fn shaders(&self) -> Vec<&'static dyn ConvShaderFamily> {
        vec![&SUBGROUP_SHADER]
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
