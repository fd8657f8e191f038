//! The variant a layer runs without a tuned choice: a rule over what the adapter offers and the
//! layer's shape, derived from `fidnet tune` tables on every adapter measured
//! (`docs/default-rule.md`, the tables in `docs/measurements/default-rule/`). It reads a
//! description of the adapter ([`AdapterTraits`]), never the device, so a test pins its choices
//! for each adapter class without a GPU.

use crate::gpu::conv::algo::coop::availability_of;
use crate::gpu::conv::algo::direct::NARROW_COUT;
use crate::gpu::conv::algo::subgroup::fixed_subgroup_of;
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::device::precision::Precision;
use crate::gpu::GpuContext;
use crate::model::shape::ConvShape;

/// What the rule reads of an adapter.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterTraits {
    /// Discrete, integrated, virtual, CPU (a software rasteriser: lavapipe, SwiftShader) or other.
    pub device_type: wgpu::DeviceType,
    /// The fixed subgroup size `conv_subgroup.wgsl` runs with (`None`: no subgroups, a size that
    /// varies, or one the kernel is not built for).
    pub subgroup: Option<u32>,
    /// `SHADER_F16`.
    pub shader_f16: bool,
    /// Cooperative matrices usable (features, a 16×16×16 f16 configuration, a fixed subgroup of
    /// 32 or 64, and on a context a self-check that has not failed).
    pub coop: bool,
}

impl AdapterTraits {
    /// The traits of an adapter described by its device type, features, subgroup size range and
    /// cooperative-matrix configurations (what wgpu reports; no device needed).
    pub fn describe(
        device_type: wgpu::DeviceType,
        features: wgpu::Features,
        subgroup_sizes: (u32, u32),
        coop: &[wgpu::CooperativeMatrixProperties],
    ) -> AdapterTraits {
        AdapterTraits {
            device_type,
            subgroup: fixed_subgroup_of(features, subgroup_sizes),
            shader_f16: features.contains(wgpu::Features::SHADER_F16),
            coop: availability_of(features, subgroup_sizes, coop).is_ok(),
        }
    }

    /// The traits of `ctx`'s adapter (an application-provided device without adapter information
    /// is described as `Other` with no subgroups).
    pub fn of(ctx: &GpuContext) -> AdapterTraits {
        let (device_type, sizes) = ctx.adapter_info.as_ref().map_or(
            (wgpu::DeviceType::Other, (0, 0)),
            |i| (i.device_type, (i.subgroup_min_size, i.subgroup_max_size)),
        );
        let mut traits = Self::describe(device_type, ctx.features, sizes, &ctx.cooperative_matrix);
        traits.coop &= ConvVariant::Coop.available_on(ctx, Precision::F16);
        traits
    }
}

/// Output pixels below which F(4×4) Winograd does not pay on a software rasteriser without
/// subgroups (SwiftShader: 1.27× slower than the direct tile at 8×64, 2.5× faster at 16×128: its
/// 38 dispatches per call cost more than the products they save on small images).
pub const SMALL_IMAGE_PIXELS: usize = 2048;

/// The variant of a layer of `shape` with `precision` activations on an adapter with `traits`,
/// when no tuned choice exists. Every variant it names computes `shape` with `precision` and runs
/// on such an adapter.
///
/// - Cooperative matrices, f16 activations: `coop-64x64` (tensor cores; unmeasured here, kept from
///   the rule this replaced).
/// - A software rasteriser (CPU device) with a fixed subgroup size (lavapipe):
///   `winograd-f4-subgroup` on 3×3 stride 1, `subgroup-4x32` elsewhere — the tuner's choice on every
///   shape of its tables: lane-varying workgroup-memory loads are loops over lanes there, shuffles
///   are not.
/// - A software rasteriser without (SwiftShader): `winograd-f4-gemm` on 3×3 stride 1 of at least
///   `SMALL_IMAGE_PIXELS` (2048) output pixels, `direct-128x32` on narrow layers (at most
///   `NARROW_COUT` (64) output channels), `direct-128x128-16x8` elsewhere — again the tuner's choice on
///   every shape.
/// - Every other adapter: `direct-128x128` (no table of a GPU yet; the shared-memory tile is the
///   layout GPUs are built for).
pub fn default_variant(traits: &AdapterTraits, shape: &ConvShape, precision: Precision) -> ConvVariant {
    if traits.coop && precision == Precision::F16 {
        return ConvVariant::Coop;
    }
    if traits.device_type != wgpu::DeviceType::Cpu {
        return ConvVariant::Direct;
    }
    match traits.subgroup {
        Some(_) if shape.is_3x3_s1() => ConvVariant::WinogradF4Subgroup,
        Some(_) => ConvVariant::Subgroup,
        None => software_without_subgroups(shape),
    }
}

/// [`default_variant`] on a software rasteriser without usable subgroups.
fn software_without_subgroups(shape: &ConvShape) -> ConvVariant {
    let pixels = shape.out_h() * shape.out_w();
    if shape.is_3x3_s1() && pixels >= SMALL_IMAGE_PIXELS {
        ConvVariant::WinogradF4Gemm
    } else if shape.cout <= NARROW_COUT {
        ConvVariant::Direct32
    } else {
        ConvVariant::Direct16x8
    }
}
