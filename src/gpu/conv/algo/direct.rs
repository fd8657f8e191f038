//! The direct implicit-GEMM convolution (`shaders/conv.wgsl`) with one of four workgroup tiles
//! ([`DirectTile`]): 1×1 (pad 0) and 3×3 (pad 1) kernels, stride 1 or 2, with the fused epilogue.
//! CPU twin: [`crate::cpu::conv::conv2d`] plus `add_inplace` / `leaky_relu_inplace`.
//!
//! Kernel design (details in the shader's header): workgroup tile 128 output pixels × 128 output
//! channels, 256 invocations with an 8-pixel × 8-channel register tile each (64 accumulators: 16
//! workgroup-memory vec4 reads feed 256 FMAs), K-steps of 8 (two input channel blocks of one tap),
//! A and B step tiles double-buffered in exactly the 16 KiB WebGPU default (one barrier per step).
//! 128 output channels is FIDNet's backbone width, so the dominant 3×3 layers read each input patch
//! once; the 64×2048 image gives 1024 workgroups per layer, several waves on any current GPU. The
//! 128×64 and 128×32 tiles keep the 8×4 register tile for layers a 128-channel tile would mostly pad
//! (the 20-class classifier computes 20 of 128 channels in the wide tile); the 16×8 register tile
//! with 128 invocations halves the workgroup-memory reads per FMA of the 128×128 tile at twice the
//! accumulators (a win where reads, not registers, bound the kernel: the tuner says).

use crate::gpu::conv::algorithm::{CallPlan, ConvAlgorithm, ConvEnv, WeightLayout};
use crate::gpu::conv::call::ConvCall;
use crate::gpu::conv::interface::{DirectTile, TILE_PIXELS};
use crate::gpu::conv::family::{checked_suffix, ConvShader, ConvShaderFamily, ConvShaderParams};
use crate::model::shape::ConvShape;
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::{pack_weights, LayerWeights};
use crate::error::Result;
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::device::precision::Precision;

/// The widest layer (output channels) the tuner times `direct-128x32` on: on wide layers it reads
/// every input patch once per 32 channels instead of once per 128.
pub const NARROW_COUT: usize = 64;

#[allow(non_upper_case_globals)]
impl ConvVariant {
    /// `conv.wgsl`: 128 pixels × 128 channels per workgroup, 8×8 register tile.
    pub const Direct: ConvVariant = ConvVariant::named("direct-128x128");
    /// `conv.wgsl`: 128 pixels × 64 channels per workgroup, 8×4 register tile.
    pub const Direct64: ConvVariant = ConvVariant::named("direct-128x64");
    /// `conv.wgsl`: 128 pixels × 32 channels per workgroup, 8×4 register tile, 128 invocations
    /// (tuned only for layers of at most `NARROW_COUT` (64) output channels).
    pub const Direct32: ConvVariant = ConvVariant::named("direct-128x32");
    /// `conv.wgsl`: 128 pixels × 128 channels per workgroup, 128 invocations with a 16×8 register
    /// tile.
    pub const Direct16x8: ConvVariant = ConvVariant::named("direct-128x128-16x8");
}

/// `conv.wgsl` with one workgroup tile.
pub(crate) struct Direct {
    variant: ConvVariant,
    tile: DirectTile,
}

pub(crate) static WIDE: Direct = Direct::new(ConvVariant::Direct, DirectTile::Wide);
pub(crate) static HALF: Direct = Direct::new(ConvVariant::Direct64, DirectTile::Half);
pub(crate) static QUARTER: Direct = Direct::new(ConvVariant::Direct32, DirectTile::Quarter);
pub(crate) static TALL: Direct = Direct::new(ConvVariant::Direct16x8, DirectTile::Tall);

impl Direct {
    const fn new(variant: ConvVariant, tile: DirectTile) -> Direct {
        Direct { variant, tile }
    }
}

/// The `conv.wgsl` kernel of `tile` for `kernel` × `stride`.
pub fn kernel(
    tile: DirectTile,
    precision: Precision,
    checked: bool,
    kernel: usize,
    stride: usize,
) -> Kernel {
    let params = ConvShaderParams::of(kernel, stride, precision).checked(checked);
    Kernel::Conv(ConvShader::new(shader(tile), params))
}

/// `conv.wgsl` with one workgroup and register tile: the kernels of one [`Direct`] algorithm.
pub(crate) struct DirectShader(DirectTile);

static WIDE_SHADER: DirectShader = DirectShader(DirectTile::Wide);
static HALF_SHADER: DirectShader = DirectShader(DirectTile::Half);
static QUARTER_SHADER: DirectShader = DirectShader(DirectTile::Quarter);
static TALL_SHADER: DirectShader = DirectShader(DirectTile::Tall);

/// The shader of `tile`.
fn shader(tile: DirectTile) -> &'static DirectShader {
    match tile {
        DirectTile::Wide => &WIDE_SHADER,
        DirectTile::Half => &HALF_SHADER,
        DirectTile::Quarter => &QUARTER_SHADER,
        DirectTile::Tall => &TALL_SHADER,
    }
}

impl ConvShaderFamily for DirectShader {
    fn key(&self) -> &'static str {
        match self.0 {
            DirectTile::Wide => "conv 128x128",
            DirectTile::Half => "conv 128x64",
            DirectTile::Quarter => "conv 128x32",
            DirectTile::Tall => "conv 16x8",
        }
    }

    fn name(&self) -> &'static str {
        "conv"
    }

    fn all(&self) -> Vec<ConvShaderParams> {
        let mut out = vec![];
        for precision in [Precision::F32, Precision::F16] {
            for (size, stride) in ConvShaderParams::SHAPES {
                for checked in [false, true] {
                    out.push(ConvShaderParams::of(size, stride, precision).checked(checked));
                }
            }
        }
        out
    }

    fn roots(&self) -> &'static [&'static str] {
        &["conv.wgsl"]
    }

    fn shared_constants(&self, _p: &ConvShaderParams) -> Vec<(&'static str, u32)> {
        let tile = self.0;
        vec![
            ("BM", TILE_PIXELS as u32),
            ("BNB", (tile.channels() / 4) as u32),
            ("WG", tile.invocations()),
            ("TM", tile.pixels()),
        ]
    }

    fn invocations(&self, _p: &ConvShaderParams) -> u32 {
        self.0.invocations()
    }

    fn constants(&self, p: &ConvShaderParams) -> Vec<(&'static str, f64)> {
        vec![("KSIZE", f64::from(p.size)), ("STRIDE", f64::from(p.stride))]
    }

    fn identity(&self, p: &ConvShaderParams) -> String {
        let (size, stride, precision, checked, tile) = (p.size, p.stride, p.precision, p.checked, self.0);
        format!("Conv {{ size: {size}, stride: {stride}, precision: {precision:?}, checked: {checked}, tile: {tile:?} }}")
    }

    fn label(&self, p: &ConvShaderParams) -> String {
        let (size, stride, precision) = (p.size, p.stride, p.precision);
        format!(
            "conv k{size} s{stride} {precision:?}{}{}",
            checked_suffix(p),
            self.0.label()
        )
    }
}

/// A conv-interface GEMM kernel with its workgroup tile (pixels, channels), for the F(4×4)
/// Winograd's 36 products.
pub(crate) struct GemmKernel {
    pub(crate) kernel: Kernel,
    pub(crate) pixels: usize,
    pub(crate) channels: usize,
}

/// `conv.wgsl`'s 1×1 path with the 16×8 register tile on f32 (the best 1×1 tile on lavapipe): the
/// GEMMs of `winograd-f4-gemm`.
pub(crate) fn gemm_1x1(env: &ConvEnv<'_>) -> Result<GemmKernel> {
    let tile = DirectTile::Tall;
    Ok(GemmKernel {
        kernel: kernel(tile, Precision::F32, env.checked, 1, 1),
        pixels: TILE_PIXELS,
        channels: tile.channels(),
    })
}

impl ConvAlgorithm for Direct {
    fn variant(&self) -> ConvVariant {
        self.variant
    }

    fn worth_timing(&self, shape: &ConvShape) -> bool {
        self.tile != DirectTile::Quarter || shape.cout <= NARROW_COUT
    }

    fn layout(&self) -> WeightLayout {
        WeightLayout::Direct
    }

    fn pack(&self, l: &LayerWeights<'_>) -> Vec<f32> {
        pack_weights(l.weight_oihw, l.cout, l.cin, l.kernel)
    }

    fn shaders(&self) -> Vec<&'static dyn ConvShaderFamily> {
        vec![shader(self.tile)]
    }

    fn kernels(&self, env: &ConvEnv<'_>, k: usize, stride: usize) -> Result<Vec<Kernel>> {
        Ok(vec![kernel(
            self.tile,
            env.precision,
            env.checked,
            k,
            stride,
        )])
    }

    fn dispatches(&self, plan: &CallPlan<'_>) -> Result<ConvCall> {
        let env = plan.env;
        let k = plan.weights.kernel();
        let kernel = kernel(self.tile, env.precision, env.checked, k, plan.spec.stride);
        // K-steps of two input channel blocks of one tap.
        plan.implicit_gemm(kernel, (TILE_PIXELS, self.tile.channels()), 2)
    }
}
