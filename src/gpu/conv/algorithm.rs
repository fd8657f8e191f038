//! [`ConvAlgorithm`]: what one convolution variant is — where it applies (pure questions on a shape,
//! a precision and a device's features, which run nothing), how it packs a layer's weights, the
//! kernels it needs and the dispatches of one call. Each variant is one file implementing it, listed
//! once in [`crate::gpu::conv::algorithms::ALGORITHMS`].

use std::sync::OnceLock;

use crate::gpu::conv::call::{invalid, Bound, ConvCall, ConvDims, ConvRegions, ConvRequest, ConvSpec, Grid};
use crate::gpu::conv::family::ConvShaderFamily;
use crate::model::shape::ConvShape;
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::{ConvWeights, LayerWeights};
use crate::error::Result;
use crate::gpu::device::dispatch::BufferCategory;
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::device::precision::Precision;
use crate::gpu::GpuContext;

/// How a variant lays out its packed weights (variants of one layout can run each other's weights).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum WeightLayout {
    /// [`crate::gpu::conv::weights::pack_weights`]: taps × input channels × output channels.
    Direct,
    /// The F(2×2, 3×3) transform `U = G g Gᵀ` ([`crate::gpu::conv::algo::winograd2`]).
    WinogradF2,
    /// The F(4×4, 3×3) transform ([`crate::gpu::conv::algo::winograd4`]).
    WinogradF4,
}

/// What a variant's dispatches are made with: the device, the activation precision, whether the
/// kernels keep wgpu's runtime checks, and the scratch shared by the calls of one
/// [`crate::gpu::conv::ConvPipelines`] (created on first use, by the variants that need one).
pub(crate) struct ConvEnv<'a> {
    pub(crate) ctx: &'a GpuContext,
    pub(crate) precision: Precision,
    pub(crate) checked: bool,
    pub(crate) scratch: &'a OnceLock<Scratch>,
}

impl ConvEnv<'_> {
    /// The device's largest workgroup count per grid dimension.
    pub(crate) fn max_dim(&self) -> usize {
        self.ctx.limits.max_compute_workgroups_per_dimension as usize
    }
}

/// One convolution algorithm (a [`ConvVariant`]).
pub(crate) trait ConvAlgorithm: Sync {
    /// Its name and handle.
    fn variant(&self) -> ConvVariant;

    /// Whether it computes a `kernel`×`kernel` stride-`stride` convolution.
    fn supports(&self, _kernel: usize, _stride: usize) -> bool {
        true
    }

    /// Whether it runs with `precision` activations (the f16-arithmetic ones only with f16, whose
    /// tolerance their rounding is within).
    fn supports_precision(&self, _precision: Precision) -> bool {
        true
    }

    /// Whether `ctx`'s device has what it needs (features, subgroup size, a cooperative-matrix
    /// self-check that has not failed). Reads the context; runs nothing on the device.
    fn runs_on(&self, _ctx: &GpuContext) -> bool {
        true
    }

    /// Whether the tuner times it on `shape` (a variant that cannot win there is left out).
    fn worth_timing(&self, _shape: &ConvShape) -> bool {
        true
    }

    /// Its weight layout.
    fn layout(&self) -> WeightLayout;

    /// `layer`'s weights in its layout (f32 values).
    fn pack(&self, layer: &LayerWeights<'_>) -> Vec<f32>;

    /// The shader families it owns (what it adds to `Kernel::all`; the kernels it borrows from
    /// another algorithm, as the F(4×4) GEMMs do, are listed by their owner).
    fn shaders(&self) -> Vec<&'static dyn ConvShaderFamily>;

    /// The kernels its dispatches of a `kernel`×`kernel` stride-`stride` call run, in order.
    fn kernels(&self, env: &ConvEnv<'_>, kernel: usize, stride: usize) -> Result<Vec<Kernel>>;

    /// The dispatches of one validated call.
    fn dispatches(&self, plan: &CallPlan<'_>) -> Result<ConvCall>;
}

/// One call validated by [`prepare_with`] (`dims` from [`ConvDims::check`], the regions checked by
/// [`ConvDims::check_regions`], the shape by [`ConvAlgorithm::supports`]): what a variant's
/// dispatches are made from.
pub(crate) struct CallPlan<'a> {
    pub(crate) env: &'a ConvEnv<'a>,
    pub(crate) weights: &'a ConvWeights,
    pub(crate) spec: &'a ConvSpec,
    pub(crate) dims: &'a ConvDims,
    pub(crate) at: &'a ConvRegions<'a>,
}

impl CallPlan<'_> {
    /// One dispatch of `kernel` over `grid` reading the call's regions, its K loop `(k_steps,
    /// pairs)` as the kernel runs it.
    pub(crate) fn single(
        &self,
        kernel: Kernel,
        grid: Grid,
        k_loop: (usize, usize),
    ) -> Result<ConvCall> {
        let (d, w) = (self.dims, self.weights);
        let params = d.params(self.spec, w, (grid.m_tiles, grid.y), k_loop);
        let bound = Bound::of_call(w, d, self.at);
        let flops = d.flops(self.spec, w.kernel());
        ConvCall::single(self.env.ctx, kernel, &params, &bound, &grid, flops, d)
    }

    /// An implicit GEMM: output pixels × channels in workgroup tiles of `tile`, the K loop over taps
    /// × steps of `blocks_per_step` input channel blocks.
    pub(crate) fn implicit_gemm(
        &self,
        kernel: Kernel,
        (pixels, channels): (usize, usize),
        blocks_per_step: usize,
    ) -> Result<ConvCall> {
        let d = self.dims;
        let grid = d.grid(self.env.max_dim(), d.oh * d.ow, pixels, channels)?;
        let steps = d.in_blocks.div_ceil(blocks_per_step);
        let taps = self.weights.kernel() * self.weights.kernel();
        self.single(kernel, grid, (taps * steps, steps))
    }
}

/// Bytes of each of the V and M scratch buffers (or the device's binding limit, if smaller).
pub const SCRATCH_BYTES: u64 = 64 << 20;
/// Scratch sizes are multiples of this (WebGPU's largest storage-offset alignment).
const SCRATCH_ALIGN: u64 = 256;

/// Two f32 scratch buffers shared by every call of one [`crate::gpu::conv::ConvPipelines`] (the dispatches of
/// one device queue run in order): the F(4×4) Winograd's V (transformed input) and M (products).
#[derive(Debug)]
pub(crate) struct Scratch {
    pub(crate) v: wgpu::Buffer,
    pub(crate) m: wgpu::Buffer,
}

impl Scratch {
    /// Both buffers, [`SCRATCH_BYTES`] each or the device's storage-binding limit if smaller.
    pub(crate) fn new(ctx: &GpuContext) -> Scratch {
        let lim = &ctx.limits;
        let bytes = SCRATCH_BYTES
            .min(lim.max_storage_buffer_binding_size)
            .min(lim.max_buffer_size)
            / SCRATCH_ALIGN
            * SCRATCH_ALIGN;
        Scratch {
            v: ctx.storage("winograd f4 V", bytes, BufferCategory::Scratch),
            m: ctx.storage("winograd f4 M", bytes, BufferCategory::Scratch),
        }
    }

    /// Bytes of the smaller buffer (what one plane set may use).
    pub(crate) fn bytes(&self) -> u64 {
        self.v.size().min(self.m.size())
    }

    /// Bytes of both buffers.
    pub(crate) fn total_bytes(&self) -> u64 {
        self.v.size() + self.m.size()
    }
}

/// Validates one call of `algorithm` and makes its dispatches.
pub(crate) fn prepare_with(
    algorithm: &dyn ConvAlgorithm,
    env: &ConvEnv<'_>,
    call: &ConvRequest<'_>,
) -> Result<ConvCall> {
    let (k, s) = (call.weights.kernel(), call.spec.stride);
    if !algorithm.supports(k, s) {
        return Err(invalid(format!(
            "{} does not compute {k}×{k} stride {s}",
            algorithm.variant().name()
        )));
    }
    with_plan(env, call, |plan| algorithm.dispatches(plan))
}

/// Validates one call (the shapes, channel ranges and regions every conv kernel needs) and makes
/// its dispatches with `make`.
pub(crate) fn with_plan(
    env: &ConvEnv<'_>,
    call: &ConvRequest<'_>,
    make: impl FnOnce(&CallPlan<'_>) -> Result<ConvCall>,
) -> Result<ConvCall> {
    let dims = ConvDims::check(env.precision, call.weights, call.spec)?;
    let max_binding = env.ctx.limits.max_storage_buffer_binding_size;
    dims.check_regions(env.precision, max_binding, &call.at)?;
    make(&CallPlan {
        env,
        weights: call.weights,
        spec: call.spec,
        dims: &dims,
        at: &call.at,
    })
}
