//! [`ConvPipelines`]: what the network and the tuner prepare convolutions with — one per device and
//! precision; each call goes to the algorithm its weights were packed for.

use std::sync::OnceLock;

use crate::gpu::conv::algorithm::{prepare_with, ConvEnv, Scratch};
use crate::gpu::conv::call::{flops, invalid, ConvCall, ConvKernel, ConvRequest};
use crate::gpu::conv::algo::direct;
use crate::gpu::conv::interface::DirectTile;
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::{ConvWeights, LayerWeights};
use crate::error::{Error, Result};
use crate::gpu::device::precision::Precision;
use crate::gpu::GpuContext;

/// The convolutions of one precision on one device: validates each call and makes the dispatches
/// of the variant its weights were packed for. Create once per device and precision.
#[derive(Debug)]
pub struct ConvPipelines {
    precision: Precision,
    /// Whether the kernels keep wgpu's runtime checks.
    checked: bool,
    /// The scratch of the variants that use one (the F(4×4) Winograd's V and M), created on the
    /// first call that needs it and shared by all of them.
    scratch: OnceLock<Scratch>,
}

impl ConvPipelines {
    /// Checks the device and compiles the default kernel's four specialisations (1×1 / 3×3 ×
    /// stride 1 / 2) for `precision` (F16 needs `Features::SHADER_F16`).
    ///
    /// The modules are created without wgpu's runtime checks (no index clamping, no loop-bounding
    /// counters, which otherwise sit in the inner loop): every storage index in the conv kernels is
    /// clamped into the bound range by the shader itself, the bound ranges are validated against the
    /// shapes in [`ConvPipelines::prepare`], workgroup indices are in range by construction, divisors
    /// are non-zero (`out_w ≥ 1`, `KSIZE`), and every loop has a uniform finite trip count.
    pub fn new(ctx: &GpuContext, precision: Precision) -> Result<Self> {
        Self::build(ctx, precision, false)
    }

    /// As [`ConvPipelines::new`] but with wgpu's runtime checks left in (for debugging and for the
    /// tests that compare both).
    pub fn new_checked(ctx: &GpuContext, precision: Precision) -> Result<Self> {
        Self::build(ctx, precision, true)
    }

    fn build(ctx: &GpuContext, precision: Precision, checked: bool) -> Result<Self> {
        if precision == Precision::F16 && !ctx.features.contains(wgpu::Features::SHADER_F16) {
            return Err(Error::MissingFeature {
                adapter: ctx.describe(),
                feature: "SHADER_F16".into(),
                needed_for: "f16 convolution (use --precision f32)".into(),
            });
        }
        let lim = &ctx.limits;
        if lim.max_compute_invocations_per_workgroup < 256
            || lim.max_compute_workgroup_storage_size < 16384
        {
            return Err(Error::MissingFeature {
                adapter: ctx.describe(),
                feature: "256 invocations and 16 KiB workgroup memory per workgroup".into(),
                needed_for: "the conv kernel".into(),
            });
        }
        for (k, s) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
            ctx.kernel(direct::kernel(DirectTile::Wide, precision, checked, k, s))?;
        }
        Ok(ConvPipelines {
            precision,
            checked,
            scratch: OnceLock::new(),
        })
    }

    /// The precision these pipelines were built for.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Bytes of the variants' scratch (zero until a call that needs it is prepared).
    pub fn scratch_bytes(&self) -> u64 {
        self.scratch.get().map_or(0, Scratch::total_bytes)
    }

    /// 2·M·N·K for a conv producing `out_h`×`out_w` pixels of `cout` channels from `cin` channels
    /// with a `kernel`×`kernel` window.
    pub fn flops(out_h: usize, out_w: usize, cout: usize, cin: usize, kernel: usize) -> u64 {
        flops(out_h, out_w, cout, cin, kernel)
    }
}

impl ConvKernel for ConvPipelines {
    fn precision(&self) -> Precision {
        self.precision
    }

    /// Validates the call against `weights` and the buffers and creates the dispatches of the
    /// algorithm the weights were packed for (uniform buffers, bind groups, grids). Do this once per
    /// layer and buffer assignment, not per frame.
    fn prepare_in(&self, ctx: &GpuContext, call: ConvRequest<'_>) -> Result<ConvCall> {
        let env = ConvEnv {
            ctx,
            precision: self.precision,
            checked: self.checked,
            scratch: &self.scratch,
        };
        prepare_with(call.weights.variant().algorithm(), &env, &call)
    }
}

impl ConvWeights {
    /// Packs OIHW `weight_oihw` (`[cout][cin][k][k]`) and `bias` (`[cout]`, or none) and uploads them
    /// for the [`ConvVariant::Direct`] kernel.
    pub fn upload(
        ctx: &GpuContext,
        precision: Precision,
        weight_oihw: &[f32],
        bias: Option<&[f32]>,
        cout: usize,
        cin: usize,
        kernel: usize,
    ) -> Result<Self> {
        let layer = LayerWeights {
            weight_oihw,
            bias,
            cout,
            cin,
            kernel,
        };
        Self::upload_for(ctx, precision, ConvVariant::Direct, &layer)
    }

    /// [`ConvWeights::upload`] packed for `variant` (the Winograd variants transform the weights
    /// here, once).
    pub fn upload_for(
        ctx: &GpuContext,
        precision: Precision,
        variant: ConvVariant,
        layer: &LayerWeights<'_>,
    ) -> Result<Self> {
        let LayerWeights {
            weight_oihw,
            bias,
            cout,
            cin,
            kernel,
        } = *layer;
        let algorithm = variant.algorithm();
        if !algorithm.supports(kernel, 1) || !algorithm.supports_precision(precision) {
            return Err(invalid(format!(
                "{} does not compute {kernel}×{kernel} kernels on {precision:?} activations",
                variant.name()
            )));
        }
        if kernel != 1 && kernel != 3 {
            return Err(invalid(format!("kernel {kernel} (only 1 and 3)")));
        }
        if cin == 0 || cout == 0 {
            return Err(invalid("zero channels"));
        }
        if weight_oihw.len() != cout * cin * kernel * kernel {
            return Err(invalid(format!(
                "weight has {} values, expected {cout}×{cin}×{kernel}×{kernel}",
                weight_oihw.len()
            )));
        }
        if let Some(b) = bias.filter(|b| b.len() != cout) {
            return Err(invalid(format!(
                "bias has {} values, expected {cout}",
                b.len()
            )));
        }
        Self::from_packed(ctx, precision, variant, layer, &algorithm.pack(layer))
    }
}
