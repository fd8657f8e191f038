//! GPU convolution (`shaders/conv.wgsl`): 1×1 (pad 0) and 3×3 (pad 1) kernels, stride 1 or 2, as an
//! implicit GEMM with a fused epilogue (bias, residual, LeakyReLU, accumulate), on channel-blocked
//! C4HW4 tensors. CPU twin: [`crate::cpu::conv::conv2d`] plus `add_inplace` / `leaky_relu_inplace`.
//!
//! Everything that can be made ahead of time is: [`ConvPipelines`] once per device and precision,
//! [`ConvWeights`] once per layer, [`ConvCall`] (bind groups, uniforms, grids) once per layer and
//! buffer assignment, so that a frame only records `set_pipeline` / `set_bind_group` / `dispatch`.
//!
//! Tensors larger than one storage binding are held as several buffers ("chunks"), each a contiguous
//! range of channel blocks. A conv over a chunked input is one call per input chunk, all but the first
//! with `accumulate`, and only the last with `epilogue` (bias, residual, activation); a chunked output
//! is one call per output chunk (`out_channels`).
//!
//! Kernel design (details in the shader's header): workgroup tile 128 output pixels × 128 output
//! channels, 256 invocations with an 8-pixel × 8-channel register tile each (64 accumulators: 16
//! workgroup-memory vec4 reads feed 256 FMAs), K-steps of 8 (two input channel blocks of one tap),
//! A and B step tiles double-buffered in exactly the 16 KiB WebGPU default (one barrier per step).
//! 128 output channels is FIDNet's backbone width, so the dominant 3×3 layers read each input patch
//! once; the 64×2048 image gives 1024 workgroups per layer, several waves on any current GPU. The
//! 128×64 and 128×32 tiles ([`DirectTile`]) keep the 8×4 register tile for layers a 128-channel tile
//! would mostly pad (the 20-class classifier computes 20 of 128 channels in the wide tile); the
//! 16×8 register tile with 128 invocations halves the workgroup-memory reads per FMA of the 128×128
//! tile at twice the accumulators (a win where reads, not registers, bound the kernel: the tuner says).

use bytemuck::{Pod, Zeroable};

use crate::cpu::conv::conv_out_size;
use crate::error::{Error, Result};
use crate::gpu::kernels::Kernel;
use crate::gpu::{GpuContext, Region};

/// Output pixels per workgroup tile (generated into the shader as `BM`).
pub const TILE_PIXELS: usize = 128;
/// Output channels per workgroup tile (generated into the shader as `BNB`, in channel blocks).
pub const TILE_CHANNELS: usize = 128;
/// The workgroup tile of a `conv.wgsl` specialisation: [`TILE_PIXELS`] pixels × this many output
/// channels (generated into the shader as `BNB` and `WG`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DirectTile {
    /// 128 channels, 256 invocations with an 8×8 register tile ([`ConvVariant::Direct`]).
    Wide,
    /// 64 channels, 256 invocations with an 8×4 register tile ([`ConvVariant::Direct64`]).
    Half,
    /// 32 channels, 128 invocations with an 8×4 register tile ([`ConvVariant::Direct32`]): for
    /// layers of few output channels (the classifier), which a wider tile mostly pads.
    Quarter,
    /// 128 channels, 128 invocations with a 16×8 register tile ([`ConvVariant::Direct16x8`]): half
    /// the workgroup-memory reads per FMA of [`DirectTile::Wide`], for twice the accumulators.
    Tall,
}

impl DirectTile {
    /// Every tile.
    pub const ALL: [DirectTile; 4] = [
        DirectTile::Wide,
        DirectTile::Half,
        DirectTile::Quarter,
        DirectTile::Tall,
    ];

    /// Output channels per workgroup.
    pub fn channels(self) -> usize {
        match self {
            DirectTile::Wide | DirectTile::Tall => TILE_CHANNELS,
            DirectTile::Half => TILE_CHANNELS / 2,
            DirectTile::Quarter => TILE_CHANNELS / 4,
        }
    }

    /// Invocations per workgroup: pixel lanes ([`TILE_PIXELS`] / [`DirectTile::pixels`]) × one
    /// per channel block, except the 128-channel tiles, whose invocations own two blocks each.
    pub fn invocations(self) -> u32 {
        match self {
            DirectTile::Wide | DirectTile::Half => 256,
            DirectTile::Quarter | DirectTile::Tall => 128,
        }
    }

    /// Pixels per invocation (the register tile's rows).
    pub fn pixels(self) -> u32 {
        match self {
            DirectTile::Wide | DirectTile::Half | DirectTile::Quarter => 8,
            DirectTile::Tall => 16,
        }
    }

    /// The pipeline label's suffix.
    pub(crate) fn label(self) -> &'static str {
        match self {
            DirectTile::Wide => "",
            DirectTile::Half => " 128x64",
            DirectTile::Quarter => " 128x32",
            DirectTile::Tall => " 16x8",
        }
    }
}

/// Pixels per lane of `conv_subgroup.wgsl` (generated into it as `SP`; its body is written for 4).
pub const SUBGROUP_LANE_PIXELS: usize = 4;
/// Output channel blocks per workgroup of `conv_subgroup.wgsl` (generated as `SNB`; written for 8).
pub const SUBGROUP_BLOCKS: usize = 8;
// `conv_subgroup.wgsl` writes its calls out for these two values.
const _: () = assert!(SUBGROUP_LANE_PIXELS == 4 && SUBGROUP_BLOCKS == 8);

/// The fixed subgroup sizes `conv_subgroup.wgsl` is built for.
pub const SUBGROUP_SIZES: [u32; 4] = [8, 16, 32, 64];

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

/// 2×2 output tiles per workgroup of the Winograd kernel (generated into it as `WT`).
pub const WINOGRAD_TILES: usize = 32;
/// Output channels per workgroup of the Winograd kernel (generated into it as `WNB`, in blocks).
pub const WINOGRAD_CHANNELS: usize = 32;
/// 2×2 output tiles per workgroup (one per invocation) of the register-resident Winograd kernel
/// (generated into it as `WRT`).
pub const WINOGRAD_REG_TILES: usize = 256;
/// Output channels per invocation of the register-resident Winograd kernel (generated as `WRB`, in
/// blocks).
pub const WINOGRAD_REG_CHANNELS: usize = 8;

/// The widest layer (output channels) the tuner times [`ConvVariant::Direct32`] on.
pub const NARROW_COUT: usize = 64;

/// How a layer's convolution is computed: the kernel variants the tuner chooses between
/// ([`crate::gpu::tune`]). Every variant computes the same function; they differ in speed and rounding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ConvVariant {
    /// `conv.wgsl`: implicit GEMM, 128 pixels × 128 channels per workgroup, 8×8 register tile.
    Direct,
    /// `conv.wgsl` specialised to 128 pixels × 64 channels per workgroup, 8×4 register tile.
    Direct64,
    /// `conv.wgsl` specialised to 128 pixels × 32 channels per workgroup, 8×4 register tile, 128
    /// invocations (tuned only for layers of at most [`NARROW_COUT`] output channels).
    Direct32,
    /// `conv.wgsl` with 128 pixels × 128 channels per workgroup as [`ConvVariant::Direct`], but
    /// 128 invocations with a 16×8 register tile.
    Direct16x8,
    /// `conv_winograd.wgsl`: Winograd F(2×2, 3×3), 32 tiles × 32 channels × 16 positions per
    /// workgroup (3×3 stride 1 only).
    Winograd2,
    /// `conv_winograd_reg.wgsl`: Winograd F(2×2, 3×3) without workgroup memory, one tile × 8 channels
    /// per invocation, weights read uniformly (3×3 stride 1 only).
    Winograd2Reg,
    /// `conv_winograd_f16.wgsl`: `Winograd2` with f16 workgroup tiles and f16 products summed into f32
    /// accumulators, double-buffered (3×3 stride 1, f16 activations only).
    Winograd2F16,
    /// `conv_coop.wgsl` on cooperative matrices (tensor cores; f16 A/B, f32 sums), with the direct
    /// weight layout. Only where [`crate::gpu::coop::usable`] says so.
    Coop,
    /// Winograd F(4×4, 3×3) in three steps ([`crate::gpu::winograd4`]): input transform, 36 GEMMs on
    /// `conv.wgsl`'s 1×1 path with the [`DirectTile::Tall`] tile, output transform with the epilogue
    /// (3×3 stride 1; V and M are f32 scratch with either activation precision).
    WinogradF4Gemm,
    /// `conv_subgroup.wgsl`: implicit GEMM with the direct weight layout, one subgroup per workgroup
    /// ([`SUBGROUP_LANE_PIXELS`] pixels per lane × 32 channels), weights shared by subgroup shuffles
    /// instead of workgroup memory. Only where [`fixed_subgroup_size`] is some.
    Subgroup,
    /// [`ConvVariant::WinogradF4Gemm`] with its 36 GEMMs on `conv_subgroup.wgsl` (3×3 stride 1,
    /// where [`fixed_subgroup_size`] is some).
    WinogradF4Subgroup,
}

impl ConvVariant {
    /// Every variant.
    pub const ALL: [ConvVariant; 11] = [
        ConvVariant::Direct,
        ConvVariant::Direct64,
        ConvVariant::Direct32,
        ConvVariant::Direct16x8,
        ConvVariant::Winograd2,
        ConvVariant::Winograd2Reg,
        ConvVariant::Winograd2F16,
        ConvVariant::Coop,
        ConvVariant::WinogradF4Gemm,
        ConvVariant::Subgroup,
        ConvVariant::WinogradF4Subgroup,
    ];

    /// The variant's name (tune cache, `bench --json`).
    pub fn name(self) -> &'static str {
        match self {
            ConvVariant::Direct => "direct-128x128",
            ConvVariant::Direct64 => "direct-128x64",
            ConvVariant::Direct32 => "direct-128x32",
            ConvVariant::Direct16x8 => "direct-128x128-16x8",
            ConvVariant::Winograd2 => "winograd-f2",
            ConvVariant::Winograd2Reg => "winograd-f2-reg",
            ConvVariant::Winograd2F16 => "winograd-f2-f16",
            ConvVariant::Coop => "coop-64x64",
            ConvVariant::WinogradF4Gemm => "winograd-f4-gemm",
            ConvVariant::Subgroup => "subgroup-4x32",
            ConvVariant::WinogradF4Subgroup => "winograd-f4-subgroup",
        }
    }

    /// The variant called `name`.
    pub fn from_name(name: &str) -> Option<ConvVariant> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }

    /// The workgroup tile of a `conv.wgsl` variant (`None` for the others).
    pub fn direct_tile(self) -> Option<DirectTile> {
        match self {
            ConvVariant::Direct => Some(DirectTile::Wide),
            ConvVariant::Direct64 => Some(DirectTile::Half),
            ConvVariant::Direct32 => Some(DirectTile::Quarter),
            ConvVariant::Direct16x8 => Some(DirectTile::Tall),
            ConvVariant::Winograd2
            | ConvVariant::Winograd2Reg
            | ConvVariant::Winograd2F16
            | ConvVariant::Coop
            | ConvVariant::WinogradF4Gemm
            | ConvVariant::Subgroup
            | ConvVariant::WinogradF4Subgroup => None,
        }
    }

    /// Output channels per workgroup of a `conv.wgsl` variant (`None` for the others).
    pub fn tile_channels(self) -> Option<usize> {
        self.direct_tile().map(DirectTile::channels)
    }

    /// Whether the tuner times the variant on a layer of `cout` output channels: the 32-channel
    /// tile only on narrow layers, since on wide ones it reads every input patch once per 32
    /// channels instead of once per 128.
    pub fn worth_timing(self, cout: usize) -> bool {
        self != ConvVariant::Direct32 || cout <= NARROW_COUT
    }

    /// Whether the variant runs with `precision` activations: the f16-arithmetic ones (f16 Winograd,
    /// cooperative matrices with f16 A/B) only with f16, whose tolerance their rounding is within.
    /// The F(4×4) Winograd runs with both: its transforms scale by up to 8 and 25, so its V and M
    /// scratch stays f32 with f16 activations (only its input and output are f16).
    pub fn supports_precision(self, precision: Precision) -> bool {
        match self {
            ConvVariant::Winograd2F16 | ConvVariant::Coop => precision == Precision::F16,
            _ => true,
        }
    }

    /// Whether the variant computes a `kernel`×`kernel` stride-`stride` convolution.
    pub fn supports(self, kernel: usize, stride: usize) -> bool {
        match self {
            ConvVariant::Direct
            | ConvVariant::Direct64
            | ConvVariant::Direct32
            | ConvVariant::Direct16x8
            | ConvVariant::Coop
            | ConvVariant::Subgroup => true,
            ConvVariant::Winograd2
            | ConvVariant::Winograd2Reg
            | ConvVariant::Winograd2F16
            | ConvVariant::WinogradF4Gemm
            | ConvVariant::WinogradF4Subgroup => kernel == 3 && stride == 1,
        }
    }

    /// Whether the variant runs on `ctx` with `precision` activations: every one does where the
    /// precision does, except that [`ConvVariant::Coop`] needs cooperative matrices and a passed
    /// self-check, and the two subgroup variants a fixed subgroup size.
    pub fn available_on(self, ctx: &GpuContext, precision: Precision) -> bool {
        self.supports_precision(precision)
            && match self {
                ConvVariant::Coop => crate::gpu::coop::usable(ctx, precision),
                ConvVariant::Subgroup | ConvVariant::WinogradF4Subgroup => {
                    fixed_subgroup_size(ctx).is_some()
                }
                _ => true,
            }
    }

    /// Whether the variant is the F(4×4) Winograd ([`crate::gpu::winograd4`]), on either GEMM kernel.
    pub fn is_winograd4(self) -> bool {
        matches!(
            self,
            ConvVariant::WinogradF4Gemm | ConvVariant::WinogradF4Subgroup
        )
    }

    /// Whether the variant reads the direct weight layout of [`pack_weights`].
    pub fn direct_layout(self) -> bool {
        self.direct_tile().is_some() || matches!(self, ConvVariant::Coop | ConvVariant::Subgroup)
    }
}

/// How activations are stored on the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Precision {
    /// `vec4<f32>` activations.
    F32,
    /// `vec4<f16>` activations (needs `Features::SHADER_F16`); products and sums are still f32, and
    /// weights and bias stay f32 (they are small and read from cache, so f16 would only cost
    /// accuracy). Partial sums between accumulate calls are rounded to f16.
    F16,
}

impl Precision {
    /// Bytes of one stored element (a vec4 of 4 channels of one pixel).
    pub fn element_bytes(self) -> u64 {
        match self {
            Precision::F32 => 16,
            Precision::F16 => 8,
        }
    }
}

/// The WGSL source of the conv kernel for `precision` (the f16 variant enables `f16` and stores
/// activations as `vec4<f16>`).
pub fn shader_source(precision: Precision) -> String {
    tile_shader_source(precision, DirectTile::Wide)
}

/// [`shader_source`] for the `tile` specialisation (its generated `BNB` and `WG` differ).
pub fn tile_shader_source(precision: Precision, tile: DirectTile) -> String {
    Kernel::Conv {
        size: 1,
        stride: 1,
        precision,
        checked: false,
        tile,
    }
    .source()
}

/// The override constants of the specialisation for `kernel` × `stride`.
pub fn specialisation(kernel: usize, stride: usize) -> [(&'static str, f64); 2] {
    [("KSIZE", kernel as f64), ("STRIDE", stride as f64)]
}

fn conv_kernel(size: usize, stride: usize, precision: Precision, checked: bool) -> Kernel {
    Kernel::Conv {
        size: size as u8,
        stride: stride as u8,
        precision,
        checked,
        tile: DirectTile::Wide,
    }
}

/// Planar `[C][H][W]` → C4HW4 (`[⌈C/4⌉][H][W][4]`, zero channels appended up to a multiple of 4).
pub fn to_blocked(chw: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    assert_eq!(chw.len(), c * h * w, "to_blocked: size");
    let hw = h * w;
    let mut out = vec![0.0f32; c.div_ceil(4) * hw * 4];
    for ch in 0..c {
        let (b, j) = (ch / 4, ch % 4);
        let plane = &chw[ch * hw..(ch + 1) * hw];
        for (p, &v) in plane.iter().enumerate() {
            out[(b * hw + p) * 4 + j] = v;
        }
    }
    out
}

/// C4HW4 → planar `[C][H][W]` (padding channels dropped).
pub fn from_blocked(blocked: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let hw = h * w;
    assert!(
        blocked.len() >= c.div_ceil(4) * hw * 4,
        "from_blocked: size"
    );
    let mut out = vec![0.0f32; c * hw];
    for ch in 0..c {
        let (b, j) = (ch / 4, ch % 4);
        for p in 0..hw {
            out[ch * hw + p] = blocked[(b * hw + p) * 4 + j];
        }
    }
    out
}

/// Bytes of a C4HW4 tensor of `c` channels (padded to a multiple of 4) and `h`×`w` pixels.
pub fn activation_bytes(precision: Precision, c: usize, h: usize, w: usize) -> u64 {
    (c.div_ceil(4) * h * w) as u64 * precision.element_bytes()
}

/// A storage buffer holding the C4HW4 data `blocked` (f32 values, converted for `precision`).
pub fn upload_blocked(
    ctx: &GpuContext,
    label: &str,
    precision: Precision,
    blocked: &[f32],
) -> wgpu::Buffer {
    let usage =
        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
    let bytes: Vec<u8> = match precision {
        Precision::F32 => bytemuck::cast_slice(blocked).to_vec(),
        Precision::F16 => {
            let h: Vec<half::f16> = blocked.iter().map(|&v| half::f16::from_f32(v)).collect();
            bytemuck::cast_slice(&h).to_vec()
        }
    };
    ctx.buffer_init(label, &bytes, usage)
}

/// Reads the first `floats` values (f32 or f16, returned as f32) of a C4HW4 buffer back.
pub fn read_blocked(
    ctx: &GpuContext,
    precision: Precision,
    buffer: &wgpu::Buffer,
    floats: usize,
) -> Result<Vec<f32>> {
    read_blocked_at(ctx, precision, buffer, 0, floats)
}

/// [`read_blocked`] from byte `offset` of `buffer`.
pub fn read_blocked_at(
    ctx: &GpuContext,
    precision: Precision,
    buffer: &wgpu::Buffer,
    offset: u64,
    floats: usize,
) -> Result<Vec<f32>> {
    match precision {
        Precision::F32 => ctx.read_buffer::<f32>(buffer, offset, floats as u64 * 4),
        Precision::F16 => {
            let h: Vec<half::f16> =
                ctx.read_buffer(buffer, offset, (floats as u64 * 2).next_multiple_of(4))?;
            Ok(h[..floats].iter().map(|v| v.to_f32()).collect())
        }
    }
}

/// The conv kernel's four specialisations (1×1 / 3×3 × stride 1 / 2) for one precision, with their
/// shared bind-group layout. Create once per device and precision.
#[derive(Debug)]
pub struct ConvPipelines {
    precision: Precision,
    layout: wgpu::BindGroupLayout,
    max_binding: u64,
    /// Indexed by [`pipeline_index`].
    /// Compiled at construction (so errors surface there); dispatches take them from the cache.
    _pipelines: Vec<wgpu::ComputePipeline>,
    /// Whether the modules keep wgpu's runtime checks (the other variants' pipelines are compiled on
    /// first use, through the context's pipeline cache).
    checked: bool,
    /// The cooperative-matrix kernel, selected (self-checked) on first use of [`ConvVariant::Coop`]:
    /// the kernel, or why it is not used.
    coop: std::sync::OnceLock<std::result::Result<crate::gpu::coop::ConvCoop, String>>,
    /// The F(4×4) Winograd's V and M buffers, created on its first call and shared by all of them
    /// (the dispatches of one device queue run in order).
    winograd4: std::sync::OnceLock<crate::gpu::winograd4::Scratch>,
}

/// The uniform block of one dispatch of any conv kernel (mirrors `Params` in `conv_io.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(crate) struct Params {
    pub(crate) in_h: u32,
    pub(crate) in_w: u32,
    pub(crate) out_h: u32,
    pub(crate) out_w: u32,
    pub(crate) in_blocks: u32,
    pub(crate) in_block0: u32,
    pub(crate) w_blocks: u32,
    pub(crate) w_cols: u32,
    pub(crate) out_block0: u32,
    pub(crate) out_blocks: u32,
    pub(crate) m_tiles: u32,
    pub(crate) grid_y: u32,
    pub(crate) flags: u32,
    pub(crate) k_steps: u32,
    pub(crate) pairs: u32,
    pub(crate) _pad: u32,
}

const FLAG_ACCUMULATE: u32 = 1;
const FLAG_EPILOGUE: u32 = 2;
const FLAG_RESIDUAL: u32 = 4;
const FLAG_LEAKY: u32 = 8;

fn pipeline_index(kernel: usize, stride: usize) -> usize {
    usize::from(kernel == 3) * 2 + usize::from(stride == 2)
}

pub(crate) fn invalid(msg: impl Into<String>) -> Error {
    Error::InvalidSetting(format!("conv: {}", msg.into()))
}

/// Layer weights packed for the kernel, and the bias.
///
/// Packing: a row-major matrix of `k²·⌈cin/4⌉·4` rows × `⌈cout/4⌉` vec4 columns, row
/// `(tap·⌈cin/4⌉ + ci/4)·4 + ci%4` (tap = ky·k + kx), column `co/4`, lane `co%4`; zero for padding
/// channels. The bias is `⌈cout/4⌉` vec4 (zeros when the layer has none). Both are f32.
#[derive(Debug)]
pub struct ConvWeights {
    precision: Precision,
    variant: ConvVariant,
    cin: usize,
    cout: usize,
    kernel: usize,
    weights: wgpu::Buffer,
    bias: wgpu::Buffer,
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

    /// [`ConvWeights::upload`] for `variant` (the Winograd variants transform the weights here, once).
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
        if !variant.supports(kernel, 1) || !variant.supports_precision(precision) {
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
        if let Some(b) = bias {
            if b.len() != cout {
                return Err(invalid(format!(
                    "bias has {} values, expected {cout}",
                    b.len()
                )));
            }
        }
        let packed = if variant.direct_layout() {
            pack_weights(weight_oihw, cout, cin, kernel)
        } else if variant.is_winograd4() {
            crate::gpu::winograd4::pack_weights(weight_oihw, cout, cin)
        } else {
            pack_winograd_weights(weight_oihw, cout, cin)
        };
        let mut b = vec![0.0f32; cout.div_ceil(4) * 4];
        if let Some(src) = bias {
            b[..cout].copy_from_slice(src);
        }
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let weights = ctx.buffer_init("conv weights", bytemuck::cast_slice(&packed), usage);
        let bias = ctx.buffer_init("conv bias", bytemuck::cast_slice(&b), usage);
        Ok(ConvWeights {
            precision,
            variant,
            cin,
            cout,
            kernel,
            weights,
            bias,
        })
    }

    /// Input channels of the layer.
    pub fn cin(&self) -> usize {
        self.cin
    }

    /// Output channels of the layer.
    pub fn cout(&self) -> usize {
        self.cout
    }

    /// Kernel size (1 or 3).
    pub fn kernel(&self) -> usize {
        self.kernel
    }

    /// The activation precision these weights were uploaded for.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The kernel variant the weights are packed for.
    pub fn variant(&self) -> ConvVariant {
        self.variant
    }

    /// The packed weights, as a binding.
    pub(crate) fn weights_region(&self) -> Region<'_> {
        Region::whole(&self.weights)
    }

    /// The bias, as a binding.
    pub(crate) fn bias_region(&self) -> Region<'_> {
        Region::whole(&self.bias)
    }
}

/// One layer's weights as the network holds them (OIHW f32), for [`ConvWeights::upload_for`].
#[derive(Clone, Copy, Debug)]
pub struct LayerWeights<'a> {
    /// `[cout][cin][k][k]`.
    pub weight_oihw: &'a [f32],
    /// `[cout]`, or none.
    pub bias: Option<&'a [f32]>,
    /// Output channels.
    pub cout: usize,
    /// Input channels.
    pub cin: usize,
    /// Kernel size (1 or 3).
    pub kernel: usize,
}

/// OIHW 3×3 → the Winograd F(2×2, 3×3) layout of `conv_winograd.wgsl`: `U = G g Gᵀ` (in f64, rounded
/// once), row `(f·⌈cin/4⌉ + ci/4)·4 + ci%4` for transform position f < 16, column `co/4`, lane
/// `co%4`; zero for padding channels.
pub fn pack_winograd_weights(weight_oihw: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    use crate::cpu::fast::winograd::{transform_kernel, F2};
    let (cbw, cols) = (cin.div_ceil(4), cout.div_ceil(4) * 4);
    let mut packed = vec![0.0f32; 16 * cbw * 4 * cols];
    for co in 0..cout {
        for ci in 0..cin {
            let g = &weight_oihw[(co * cin + ci) * 9..][..9];
            let u = transform_kernel::<F2>(g);
            for (f, &v) in u[..16].iter().enumerate() {
                let row = (f * cbw + ci / 4) * 4 + ci % 4;
                packed[row * cols + co] = v as f32;
            }
        }
    }
    packed
}

/// OIHW → the packed layout described at [`ConvWeights`] (as f32 values).
pub fn pack_weights(weight_oihw: &[f32], cout: usize, cin: usize, kernel: usize) -> Vec<f32> {
    let (cbw, cols) = (cin.div_ceil(4), cout.div_ceil(4) * 4);
    let taps = kernel * kernel;
    let mut packed = vec![0.0f32; taps * cbw * 4 * cols];
    for co in 0..cout {
        for ci in 0..cin {
            for tap in 0..taps {
                let row = (tap * cbw + ci / 4) * 4 + ci % 4;
                packed[row * cols + co] = weight_oihw[(co * cin + ci) * taps + tap];
            }
        }
    }
    packed
}

/// One conv dispatch over one input chunk into one output chunk.
#[derive(Clone, Copy, Debug)]
pub struct ConvArgs<'a> {
    /// C4HW4 input chunk: channels `in_channels.0 ..` of the layer input, `⌈count/4⌉` blocks.
    pub input: &'a wgpu::Buffer,
    /// `(first, count)` input channels held by `input`; `first` is a multiple of 4 and `count` is
    /// too unless the chunk ends at the layer's last input channel.
    pub in_channels: (usize, usize),
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// C4HW4 output chunk starting at output channel `out_channels.0`.
    pub output: &'a wgpu::Buffer,
    /// `(first, count)` output channels this call computes; `first` is a multiple of 4.
    pub out_channels: (usize, usize),
    /// Added (with the epilogue) to the result: a C4HW4 tensor laid out like `output`. Must not be
    /// `output` itself (use `accumulate` for that).
    pub residual: Option<&'a wgpu::Buffer>,
    /// 1 or 2.
    pub stride: usize,
    /// LeakyReLU(0.01) as the last step of the epilogue.
    pub leaky: bool,
    /// `output += result` instead of `output = result`.
    pub accumulate: bool,
    /// Apply bias, then `residual` and `leaky` (set on the last call of a chunked input only).
    pub epilogue: bool,
}

/// One prepared dispatch of a [`ConvCall`].
#[derive(Debug)]
pub(crate) struct Dispatch {
    pub(crate) pipeline: wgpu::ComputePipeline,
    pub(crate) bind_group: wgpu::BindGroup,
    pub(crate) groups: [u32; 3],
}

impl Dispatch {
    fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.dispatch_workgroups(self.groups[0], self.groups[1], self.groups[2]);
    }
}

/// A prepared convolution: its dispatches (one for every kernel but the F(4×4) Winograd, whose
/// transforms and GEMMs are several per slab of tiles), with the buffers their bind groups use.
/// Encoding it records three commands per dispatch.
#[derive(Debug)]
pub struct ConvCall {
    dispatches: Vec<Dispatch>,
    /// The dispatches made through [`GpuContext::prepare`] (the direct, subgroup and F(2×2) paths;
    /// issue 24's recording hook until every path is converted): listed in the frame listing.
    prepared: Vec<crate::gpu::dispatch::Prepared>,
    /// Kept alive for the bind groups (uniforms; scratch).
    _buffers: Vec<wgpu::Buffer>,
    flops: u64,
    out_h: usize,
    out_w: usize,
}

impl ConvCall {
    /// Records the dispatches into `pass`.
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        for d in &self.dispatches {
            d.encode(pass);
        }
        for p in &self.prepared {
            p.encode(pass, 0);
        }
    }

    /// Dispatches this call records.
    pub fn dispatch_count(&self) -> usize {
        self.dispatches.len() + self.prepared.len()
    }

    /// The call's dispatches as [`crate::gpu::dispatch::Prepared`] values, when all of them are.
    pub fn prepared(&self) -> Option<&[crate::gpu::dispatch::Prepared]> {
        self.dispatches.is_empty().then_some(&self.prepared[..])
    }

    /// Useful floating-point operations of this dispatch (2·M·N·K of its chunk).
    pub fn flops(&self) -> u64 {
        self.flops
    }

    /// Output size `(height, width)`.
    pub fn out_size(&self) -> (usize, usize) {
        (self.out_h, self.out_w)
    }

    /// Workgroup grid `[x (channel tiles), y, z (pixel tiles)]` of the first dispatch.
    pub fn workgroups(&self) -> [u32; 3] {
        match self.dispatches.first() {
            Some(d) => d.groups,
            None => self.prepared[0].workgroups.counts(0),
        }
    }

    /// A call of another conv kernel on the same bind-group layout (`super::coop`).
    pub(crate) fn from_parts(
        pipeline: wgpu::ComputePipeline,
        bind_group: wgpu::BindGroup,
        uniform: wgpu::Buffer,
        groups: [u32; 3],
        flops: u64,
        out_size: (usize, usize),
    ) -> ConvCall {
        ConvCall::of_dispatches(
            vec![Dispatch {
                pipeline,
                bind_group,
                groups,
            }],
            vec![uniform],
            flops,
            out_size,
        )
    }

    /// A call of several dispatches in order (`super::winograd4`).
    pub(crate) fn of_dispatches(
        dispatches: Vec<Dispatch>,
        buffers: Vec<wgpu::Buffer>,
        flops: u64,
        out_size: (usize, usize),
    ) -> ConvCall {
        ConvCall {
            dispatches,
            prepared: vec![],
            _buffers: buffers,
            flops,
            out_h: out_size.0,
            out_w: out_size.1,
        }
    }
}

impl ConvPipelines {
    /// Compiles the four specialisations for `precision` (F16 needs `Features::SHADER_F16`).
    ///
    /// The module is created without wgpu's runtime checks (no index clamping, no loop-bounding
    /// counters, which otherwise sit in the inner loop): every storage index in `conv.wgsl` is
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
        let pipelines = [(1, 1), (1, 2), (3, 1), (3, 2)]
            .into_iter()
            .map(|(k, s)| {
                debug_assert_eq!(pipeline_index(k, s), usize::from(k == 3) * 2 + (s - 1));
                ctx.kernel(conv_kernel(k, s, precision, checked))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ConvPipelines {
            precision,
            layout: pipelines[0].get_bind_group_layout(0),
            max_binding: lim.max_storage_buffer_binding_size,
            _pipelines: pipelines,
            checked,
            coop: std::sync::OnceLock::new(),
            winograd4: std::sync::OnceLock::new(),
        })
    }

    /// The precision these pipelines were built for.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Bytes of the F(4×4) Winograd's scratch (zero until a call of it is prepared).
    pub fn scratch_bytes(&self) -> u64 {
        self.winograd4.get().map_or(0, |s| s.total_bytes())
    }

    /// 2·M·N·K for a conv producing `out_h`×`out_w` pixels of `cout` channels from `cin` channels
    /// with a `kernel`×`kernel` window.
    pub fn flops(out_h: usize, out_w: usize, cout: usize, cin: usize, kernel: usize) -> u64 {
        2 * (out_h * out_w) as u64 * cout as u64 * (cin * kernel * kernel) as u64
    }

    /// Validates `args` against `weights` and the buffers and creates the dispatch (uniform buffer,
    /// bind group, grid). Do this once per layer and buffer assignment, not per frame.
    pub fn prepare(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        args: &ConvArgs,
    ) -> Result<ConvCall> {
        let at = ConvRegions {
            input: Region::whole(args.input),
            output: Region::whole(args.output),
            residual: args.residual.map(Region::whole),
        };
        self.prepare_in(ctx, weights, &ConvSpec::of(args), at)
    }

    /// [`ConvPipelines::prepare`] on buffer regions (tensor chunks inside shared buffers).
    pub fn prepare_in(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        spec: &ConvSpec,
        at: ConvRegions<'_>,
    ) -> Result<ConvCall> {
        if weights.variant == ConvVariant::Coop {
            return self.coop(ctx)?.prepare_in(ctx, weights, spec, at);
        }
        let dims = ConvDims::check(self.precision, weights, spec)?;
        dims.check_regions(self.precision, self.max_binding, &at)?;
        if weights.variant.is_winograd4() {
            return self.winograd4(ctx, weights, spec, &dims, &at);
        }
        let max_dim = ctx.limits.max_compute_workgroups_per_dimension as usize;
        let (k, st) = (weights.kernel, spec.stride);
        let (grid, kernel) = match weights.variant {
            ConvVariant::Direct => (
                dims.grid(max_dim, dims.oh * dims.ow, TILE_PIXELS, TILE_CHANNELS)?,
                conv_kernel(k, st, self.precision, self.checked),
            ),
            ConvVariant::Subgroup => {
                let sub = subgroup_kernel(ctx, k, st, self.precision)?;
                (
                    dims.grid(max_dim, dims.oh * dims.ow, sub.pixels, sub.channels)?,
                    sub.kernel,
                )
            }
            variant => (
                dims.variant_grid(max_dim, variant)?,
                self.variant_kernel(variant, k, st)?,
            ),
        };
        let (pairs, k_steps) = if weights.variant.direct_layout() {
            let pairs = dims.in_blocks.div_ceil(2);
            (pairs, weights.kernel * weights.kernel * pairs)
        } else {
            (1, dims.in_blocks)
        };
        let params = dims.params(spec, weights, (grid.m_tiles, grid.y), (k_steps, pairs));
        let uniform = ctx.uniform("conv params", &params);
        let groups = [grid.n_tiles as u32, grid.y as u32, grid.z as u32];
        let named = named_regions(&uniform, weights, &dims, &at);
        let prepared = ctx.prepare(
            kernel,
            &named,
            crate::gpu::dispatch::Workgroups::Fixed(groups),
        )?;
        let flops = Self::flops(
            dims.oh,
            dims.ow,
            spec.out_channels.1,
            spec.in_channels.1,
            weights.kernel,
        );
        let mut call = ConvCall::of_dispatches(vec![], vec![uniform], flops, (dims.oh, dims.ow));
        call.prepared.push(prepared);
        Ok(call)
    }

    /// The cooperative-matrix kernel for these pipelines' precision (selected once).
    fn coop(&self, ctx: &GpuContext) -> Result<&crate::gpu::coop::ConvCoop> {
        use crate::gpu::coop::{select, Selected};
        let chosen = self.coop.get_or_init(|| match select(ctx, self.precision) {
            Ok(Selected::Coop(c)) => Ok(c),
            Ok(Selected::Plain(why)) => Err(why),
            Err(e) => Err(e.to_string()),
        });
        chosen
            .as_ref()
            .map_err(|why| invalid(format!("the coop-64x64 variant is not usable here: {why}")))
    }

    /// The F(4×4) Winograd's dispatches (scratch created on first use).
    fn winograd4(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        spec: &ConvSpec,
        dims: &ConvDims,
        at: &ConvRegions<'_>,
    ) -> Result<ConvCall> {
        use crate::gpu::winograd4::{Scratch, Winograd4};
        let scratch = self.winograd4.get_or_init(|| Scratch::new(ctx));
        let gemm = self.winograd4_gemm(ctx, weights.variant)?;
        let w4 = Winograd4 {
            ctx,
            layout: &self.layout,
            scratch,
            gemm: ctx.kernel(gemm.kernel)?,
            gemm_tile: (gemm.pixels, gemm.channels),
            input: ctx.kernel(Kernel::WinogradF4Input(self.precision))?,
            output: ctx.kernel(Kernel::WinogradF4Output(self.precision))?,
        };
        w4.prepare(weights, spec, dims, at)
    }

    /// The GEMM kernel of an F(4×4) variant, with its workgroup tile.
    fn winograd4_gemm(&self, ctx: &GpuContext, variant: ConvVariant) -> Result<GemmKernel> {
        // V and M are f32 whatever the activations are.
        let tile = crate::gpu::winograd4::GEMM_TILE;
        if variant != ConvVariant::WinogradF4Subgroup {
            let kernel = Kernel::Conv {
                size: 1,
                stride: 1,
                precision: Precision::F32,
                checked: self.checked,
                tile,
            };
            return Ok(GemmKernel {
                kernel,
                pixels: TILE_PIXELS,
                channels: tile.channels(),
            });
        }
        subgroup_kernel(ctx, 1, 1, Precision::F32)
    }

    /// The kernel of a variant other than [`ConvVariant::Direct`] for `kernel` × `stride`.
    fn variant_kernel(&self, variant: ConvVariant, kernel: usize, stride: usize) -> Result<Kernel> {
        let (precision, checked) = (self.precision, self.checked);
        Ok(match variant {
            ConvVariant::Direct
            | ConvVariant::Direct64
            | ConvVariant::Direct32
            | ConvVariant::Direct16x8 => Kernel::Conv {
                size: kernel as u8,
                stride: stride as u8,
                precision,
                checked,
                tile: variant.direct_tile().unwrap_or(DirectTile::Wide),
            },
            ConvVariant::Winograd2 => Kernel::ConvWinograd { precision, checked },
            ConvVariant::Winograd2Reg => Kernel::ConvWinogradReg { precision, checked },
            ConvVariant::Winograd2F16 => Kernel::ConvWinogradF16 { checked },
            ConvVariant::Coop => return Err(invalid("coop weights go to ConvCoop")),
            ConvVariant::WinogradF4Gemm => {
                return Err(invalid("winograd-f4-gemm is three kernels"))
            }
            ConvVariant::Subgroup => return Err(invalid("subgroup-4x32 needs the subgroup size")),
            ConvVariant::WinogradF4Subgroup => {
                return Err(invalid("winograd-f4-subgroup is three kernels"))
            }
        })
    }
}

/// A conv-interface kernel with its workgroup tile (pixels, channels).
struct GemmKernel {
    kernel: Kernel,
    pixels: usize,
    channels: usize,
}

/// `conv_subgroup.wgsl` for `kernel` × `stride` and `precision` on `ctx`'s subgroup size, with its
/// tile (one subgroup × [`SUBGROUP_LANE_PIXELS`] pixels, [`SUBGROUP_BLOCKS`] channel blocks).
fn subgroup_kernel(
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

/// The bind group of one conv dispatch on `layout` (every conv kernel's).
pub(crate) fn bind_group(
    ctx: &GpuContext,
    layout: &wgpu::BindGroupLayout,
    uniform: &wgpu::Buffer,
    weights: &ConvWeights,
    dims: &ConvDims,
    at: &ConvRegions<'_>,
) -> Result<wgpu::BindGroup> {
    // Without a residual the slot still needs a buffer: the input (read-only too) stands in.
    let residual = match &at.residual {
        Some(r) => sized(r, dims.out_bytes),
        None => sized(&at.input, dims.in_bytes),
    };
    let entry = |binding: u32, resource| wgpu::BindGroupEntry { binding, resource };
    entries_bind_group(
        ctx,
        layout,
        &[
            entry(binding::PARAMS, uniform.as_entire_binding()),
            entry(binding::INPUT, sized(&at.input, dims.in_bytes)),
            entry(binding::WEIGHTS, weights.weights.as_entire_binding()),
            entry(binding::BIAS, weights.bias.as_entire_binding()),
            entry(binding::RESIDUAL, residual),
            entry(binding::OUTPUT, sized(&at.output, dims.out_bytes)),
        ],
    )
}

/// The regions of one conv dispatch by binding name, as [`bind_group`] binds them.
fn named_regions<'a>(
    uniform: &'a wgpu::Buffer,
    weights: &'a ConvWeights,
    dims: &ConvDims,
    at: &ConvRegions<'a>,
) -> [(&'static str, Region<'a>); 6] {
    let sized = |r: &Region<'a>, size: u64| Region { size, ..*r };
    let residual = match &at.residual {
        Some(r) => sized(r, dims.out_bytes),
        None => sized(&at.input, dims.in_bytes),
    };
    let n = &binding::NAMES;
    [
        (n[0], Region::whole(uniform)),
        (n[1], sized(&at.input, dims.in_bytes)),
        (n[2], Region::whole(&weights.weights)),
        (n[3], Region::whole(&weights.bias)),
        (n[4], residual),
        (n[5], sized(&at.output, dims.out_bytes)),
    ]
}

/// A bind group on the conv `layout` with `regions[i]` at binding `i` (in [`binding::NAMES`] order).
pub(crate) fn bind_regions(
    ctx: &GpuContext,
    layout: &wgpu::BindGroupLayout,
    regions: &[Region<'_>],
) -> Result<wgpu::BindGroup> {
    let entries: Vec<wgpu::BindGroupEntry<'_>> = (0u32..)
        .zip(regions)
        .map(|(binding, r)| wgpu::BindGroupEntry {
            binding,
            resource: r.resource(),
        })
        .collect();
    entries_bind_group(ctx, layout, &entries)
}

fn entries_bind_group(
    ctx: &GpuContext,
    layout: &wgpu::BindGroupLayout,
    entries: &[wgpu::BindGroupEntry<'_>],
) -> Result<wgpu::BindGroup> {
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let bind_group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("conv"),
        layout,
        entries,
    });
    if let Some(e) = pollster::block_on(scope.pop()) {
        return Err(Error::wgpu("creating a conv bind group", e));
    }
    Ok(bind_group)
}

/// `r` cut to `size` bytes, as a binding.
fn sized<'a>(r: &Region<'a>, size: u64) -> wgpu::BindingResource<'a> {
    Region { size, ..*r }.resource()
}

/// The named bindings of `conv.wgsl` (`P`, `inp`, `wts`, `bias`, `res`, `outp`).
pub mod binding {
    /// `P`: the uniform [`super::ConvPipelines`] parameters.
    pub const PARAMS: u32 = 0;
    /// `inp`: the input chunk.
    pub const INPUT: u32 = 1;
    /// `wts`: the packed weights.
    pub const WEIGHTS: u32 = 2;
    /// `bias`: the bias.
    pub const BIAS: u32 = 3;
    /// `res`: the residual (the input when there is none).
    pub const RESIDUAL: u32 = 4;
    /// `outp`: the output chunk.
    pub const OUTPUT: u32 = 5;
    /// Names in binding order, as declared in the shader.
    pub const NAMES: [&str; 6] = ["P", "inp", "wts", "bias", "res", "outp"];
}

/// The conv kernels' pipeline layout (uniform parameters, four read-only and one read-write storage
/// binding); one for all specialisations so that a bind group fits each.
pub(crate) fn pipeline_layout(device: &wgpu::Device) -> wgpu::PipelineLayout {
    let storage = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    };
    let params = wgpu::BindGroupLayoutEntry {
        binding: binding::PARAMS,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64),
        },
        count: None,
    };
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("conv"),
        entries: &[
            params,
            storage(binding::INPUT, true),
            storage(binding::WEIGHTS, true),
            storage(binding::BIAS, true),
            storage(binding::RESIDUAL, true),
            storage(binding::OUTPUT, false),
        ],
    });
    device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("conv"),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    })
}

/// What one conv dispatch computes, apart from where its tensors lie (see [`ConvArgs`]).
#[derive(Clone, Copy, Debug)]
pub struct ConvSpec {
    /// `(first, count)` input channels of the chunk.
    pub in_channels: (usize, usize),
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// `(first, count)` output channels of the chunk.
    pub out_channels: (usize, usize),
    /// A residual is added in the epilogue.
    pub residual: bool,
    /// 1 or 2.
    pub stride: usize,
    /// LeakyReLU(0.01) as the last step of the epilogue.
    pub leaky: bool,
    /// `output += result`.
    pub accumulate: bool,
    /// Bias, then residual and leaky.
    pub epilogue: bool,
}

impl ConvSpec {
    fn of(a: &ConvArgs<'_>) -> ConvSpec {
        ConvSpec {
            in_channels: a.in_channels,
            in_h: a.in_h,
            in_w: a.in_w,
            out_channels: a.out_channels,
            residual: a.residual.is_some(),
            stride: a.stride,
            leaky: a.leaky,
            accumulate: a.accumulate,
            epilogue: a.epilogue,
        }
    }
}

/// Where one conv dispatch's tensors lie; the residual must be present exactly when
/// [`ConvSpec::residual`] is set.
#[derive(Clone, Copy, Debug)]
pub struct ConvRegions<'a> {
    /// The input chunk.
    pub input: Region<'a>,
    /// The output chunk.
    pub output: Region<'a>,
    /// The residual chunk, laid out like the output.
    pub residual: Option<Region<'a>>,
}

/// Sizes of one validated dispatch.
/// Sizes of one validated dispatch (any conv kernel).
pub(crate) struct ConvDims {
    pub(crate) oh: usize,
    pub(crate) ow: usize,
    pub(crate) in_blocks: usize,
    pub(crate) out_blocks: usize,
    pub(crate) in_bytes: u64,
    pub(crate) out_bytes: u64,
}

/// The workgroup grid: channel tiles × (pixel tiles folded into y and z).
pub(crate) struct Grid {
    pub(crate) m_tiles: usize,
    pub(crate) n_tiles: usize,
    pub(crate) y: usize,
    pub(crate) z: usize,
}

impl ConvDims {
    /// Checks `spec` against `weights` for `precision` activations and works out the sizes (the
    /// rules of every conv kernel).
    pub(crate) fn check(
        precision: Precision,
        weights: &ConvWeights,
        spec: &ConvSpec,
    ) -> Result<ConvDims> {
        if weights.precision != precision {
            return Err(invalid("weights were uploaded for another precision"));
        }
        let (k, s) = (weights.kernel, spec.stride);
        if s != 1 && s != 2 {
            return Err(invalid(format!("stride {s} (only 1 and 2)")));
        }
        if !weights.variant.supports(k, s) {
            return Err(invalid(format!(
                "{} does not compute {k}×{k} stride {s}",
                weights.variant.name()
            )));
        }
        let (ci0, cin_n) = spec.in_channels;
        let (co0, cout_n) = spec.out_channels;
        if cin_n == 0
            || ci0 % 4 != 0
            || ci0 + cin_n > weights.cin
            || (cin_n % 4 != 0 && ci0 + cin_n != weights.cin)
        {
            return Err(invalid(format!(
                "input channels {ci0}+{cin_n} of {} (start and, unless last, count must be multiples of 4)",
                weights.cin
            )));
        }
        if cout_n == 0 || co0 % 4 != 0 || co0 + cout_n > weights.cout {
            return Err(invalid(format!(
                "output channels {co0}+{cout_n} of {} (start must be a multiple of 4)",
                weights.cout
            )));
        }
        if spec.in_h == 0 || spec.in_w == 0 {
            return Err(invalid("empty input"));
        }
        if !spec.epilogue && (spec.residual || spec.leaky) {
            return Err(invalid(
                "residual and leaky are part of the epilogue; set epilogue",
            ));
        }
        let (oh, ow) = (
            conv_out_size(spec.in_h, k, s),
            conv_out_size(spec.in_w, k, s),
        );
        let (in_blocks, out_blocks) = (cin_n.div_ceil(4), cout_n.div_ceil(4));
        let elem = precision.element_bytes();
        Ok(ConvDims {
            oh,
            ow,
            in_blocks,
            out_blocks,
            in_bytes: (in_blocks * spec.in_h * spec.in_w) as u64 * elem,
            out_bytes: (out_blocks * oh * ow) as u64 * elem,
        })
    }

    /// Checks that the regions hold what the dispatch binds and fit one binding each (of at most
    /// `max_binding` bytes).
    pub(crate) fn check_regions(
        &self,
        precision: Precision,
        max_binding: u64,
        at: &ConvRegions<'_>,
    ) -> Result<()> {
        if at.input.buffer == at.output.buffer
            || at.residual.map(|r| r.buffer) == Some(at.output.buffer)
        {
            return Err(invalid(
                "the output buffer cannot also be the input or residual (use accumulate for out += conv)",
            ));
        }
        let elem = precision.element_bytes();
        let check = |what: &str, r: &Region<'_>, need: u64| -> Result<()> {
            if r.size < need || r.offset + need > r.buffer.size() {
                return Err(Error::shape(
                    format!("conv {what} buffer region"),
                    format!("{need} bytes"),
                    format!(
                        "{} bytes",
                        r.size.min(r.buffer.size().saturating_sub(r.offset))
                    ),
                ));
            }
            if need > max_binding || need / elem > u64::from(u32::MAX) {
                return Err(invalid(format!(
                    "{what} needs a {need}-byte binding, over the device's {max_binding}: split it into channel chunks"
                )));
            }
            Ok(())
        };
        check("input", &at.input, self.in_bytes)?;
        check("output", &at.output, self.out_bytes)?;
        if let Some(r) = &at.residual {
            check("residual", r, self.out_bytes)?;
        }
        Ok(())
    }

    /// `m_items` (pixels or Winograd tiles) in workgroups of `per_m`, output channels in workgroups of
    /// `channels`.
    pub(crate) fn grid(
        &self,
        max_dim: usize,
        m_items: usize,
        per_m: usize,
        channels: usize,
    ) -> Result<Grid> {
        let m_tiles = m_items.div_ceil(per_m);
        let n_tiles = self.out_blocks.div_ceil(channels / 4);
        let y = m_tiles.min(max_dim);
        let z = m_tiles.div_ceil(y);
        if n_tiles > max_dim || z > max_dim {
            return Err(invalid("output too large for the dispatch grid"));
        }
        Ok(Grid {
            m_tiles,
            n_tiles,
            y,
            z,
        })
    }

    /// The grid of a variant other than [`ConvVariant::Direct`].
    fn variant_grid(&self, max_dim: usize, variant: ConvVariant) -> Result<Grid> {
        let tiles = self.oh.div_ceil(2) * self.ow.div_ceil(2);
        match variant {
            ConvVariant::Direct
            | ConvVariant::Direct64
            | ConvVariant::Direct32
            | ConvVariant::Direct16x8 => {
                let channels = variant.tile_channels().unwrap_or(TILE_CHANNELS);
                self.grid(max_dim, self.oh * self.ow, TILE_PIXELS, channels)
            }
            ConvVariant::Winograd2 | ConvVariant::Winograd2F16 => {
                self.grid(max_dim, tiles, WINOGRAD_TILES, WINOGRAD_CHANNELS)
            }
            ConvVariant::Winograd2Reg => {
                self.grid(max_dim, tiles, WINOGRAD_REG_TILES, WINOGRAD_REG_CHANNELS)
            }
            ConvVariant::Coop => Err(invalid("coop weights go to ConvCoop")),
            ConvVariant::WinogradF4Gemm => Err(invalid("winograd-f4-gemm is three kernels")),
            ConvVariant::Subgroup => Err(invalid("subgroup-4x32 needs the subgroup size")),
            ConvVariant::WinogradF4Subgroup => {
                Err(invalid("winograd-f4-subgroup is three kernels"))
            }
        }
    }

    /// The uniform block: pixel tiles folded as `(m_tiles, grid_y)`, the K loop as the kernel runs
    /// it, `(k_steps, pairs)`.
    pub(crate) fn params(
        &self,
        spec: &ConvSpec,
        weights: &ConvWeights,
        (m_tiles, grid_y): (usize, usize),
        (k_steps, pairs): (usize, usize),
    ) -> Params {
        let mut flags = 0;
        if spec.accumulate {
            flags |= FLAG_ACCUMULATE;
        }
        if spec.epilogue {
            flags |= FLAG_EPILOGUE;
            if spec.residual {
                flags |= FLAG_RESIDUAL;
            }
            if spec.leaky {
                flags |= FLAG_LEAKY;
            }
        }
        Params {
            in_h: spec.in_h as u32,
            in_w: spec.in_w as u32,
            out_h: self.oh as u32,
            out_w: self.ow as u32,
            in_blocks: self.in_blocks as u32,
            in_block0: (spec.in_channels.0 / 4) as u32,
            w_blocks: weights.cin.div_ceil(4) as u32,
            w_cols: weights.cout.div_ceil(4) as u32,
            out_block0: (spec.out_channels.0 / 4) as u32,
            out_blocks: self.out_blocks as u32,
            m_tiles: m_tiles as u32,
            grid_y: grid_y as u32,
            flags,
            k_steps: k_steps as u32,
            pairs: pairs as u32,
            _pad: 0,
        }
    }
}
