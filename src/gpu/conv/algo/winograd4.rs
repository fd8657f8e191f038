//! Winograd F(4×4, 3×3) as input transform → batched GEMM → output transform (the non-fused scheme
//! of cuDNN and NNPACK), as variants that differ only in the GEMM kernel (`winograd-f4-gemm` here,
//! `winograd-f4-subgroup` on `conv_subgroup.wgsl`):
//!
//! 1. `winograd_f4_input.wgsl`: `V[ξ] = Bᵀ d B` for every 6×6 input tile `d` (tiles overlap by 2,
//!    zero padding at the edges), written as 36 C4HW4 planes of `1 × n` "pixels" (the tiles of a slab).
//! 2. `conv.wgsl`'s 1×1 path with the 16×8 register tile (or `conv_subgroup.wgsl`'s 1×1 path for
//!    `winograd-f4-subgroup`), once per position ξ: `M[ξ] = V[ξ] · U[ξ]`,
//!    the weights `U = G g Gᵀ` transformed once at load ([`pack_weights`]). The ξ-th GEMM reads its
//!    weight rows through `in_block0` (row block `ξ·⌈cin/4⌉ + chunk start`), its V and M planes
//!    through binding offsets, so the tuned direct kernel runs unchanged.
//! 3. `winograd_f4_output.wgsl`: `Y = Aᵀ M A` per tile, then the shared epilogue (accumulate, bias,
//!    residual, LeakyReLU) into the C4HW4 output, cut at edges that are not multiples of 4.
//!
//! F(4×4) does 36 products per 16 outputs (4× fewer than direct, 1.78× fewer than F(2×2)), and the
//! GEMM keeps the direct kernel's large register tile, which the fused F(2×2) kernel cannot. The
//! scratch V and M is sized to [`SCRATCH_BYTES`] each (within one storage binding): frames
//! whose tiles need more are processed in slabs of consecutive tiles. Input channel chunks work as for
//! the other kernels: each chunk's call transforms its channels, and its output transform
//! accumulates (the transforms are linear). V and M are f32 whatever the activations are: with f16
//! activations the input transform reads f16 and writes f32 (`OutVec`), the GEMMs run the f32
//! kernel, and the output transform reads f32 (`InVec`) and writes f16.
//!
//! CPU twin: [`crate::cpu::winograd::conv3x3_winograd_f4`] (same transforms, same order of
//! operations).

use crate::gpu::conv::algorithm::{CallPlan, ConvAlgorithm, ConvEnv, Scratch, WeightLayout};
use crate::gpu::conv::call::{invalid, prepare, Bound, ConvCall, ConvDims, ConvRegions, ConvSpec};
use crate::gpu::conv::algo::direct::{self, GemmKernel};
use crate::gpu::conv::interface::{Params, F4_OUT_TILE, TILE_PIXELS};
use crate::gpu::conv::family::{ConvShader, ConvShaderFamily, ConvShaderParams, ACTIVATIONS, F32_SCRATCH};
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::{ConvWeights, LayerWeights};
use crate::cpu::winograd::{transform_kernel, F4};
use crate::error::Result;
use crate::gpu::shader::kernels::{Kernel, WORKGROUP};
use crate::gpu::device::precision::Precision;
use crate::gpu::{GpuContext, Region};

pub use crate::gpu::conv::algorithm::SCRATCH_BYTES;

/// Output tile side (the transforms' `WM`; their input tile is `WM + 2`).
pub const OUT_TILE: usize = F4_OUT_TILE;
/// Input tile side: the output tile and the 3×3 window's two extra rows / columns.
pub const IN_TILE: usize = OUT_TILE + 2;
/// Transform positions ξ (GEMMs per slab).
pub const POSITIONS: usize = IN_TILE * IN_TILE;
/// Slab widths are multiples of this many tiles: a plane of any block count then starts at a
/// multiple of 256 bytes, WebGPU's largest storage-offset alignment.
const SLAB_ALIGN: usize = 16;
/// Bytes of one vec4 of f32.
const VEC4: u64 = 16;
/// Stride of the per-dispatch uniform blocks in the call's one uniform buffer (WebGPU's largest
/// uniform-offset alignment).
const UNIFORM_STRIDE: u64 = 256;

#[allow(non_upper_case_globals)]
impl ConvVariant {
    /// Winograd F(4×4, 3×3) in three steps: input transform, 36 GEMMs on `conv.wgsl`'s 1×1 path
    /// with the 16×8 register tile, output transform with the epilogue (3×3 stride 1; V and M are
    /// f32 scratch with either activation precision).
    pub const WinogradF4Gemm: ConvVariant = ConvVariant::named("winograd-f4-gemm");
}

/// The F(4×4) Winograd on one GEMM kernel.
pub(crate) struct WinogradF4 {
    pub(crate) variant: ConvVariant,
    /// The GEMM kernel and its tile.
    pub(crate) gemm: fn(&ConvEnv<'_>) -> Result<GemmKernel>,
    /// Whether the device runs the GEMM kernel.
    pub(crate) runs_on: fn(&GpuContext) -> bool,
    /// The shader families it owns (the transforms, listed by one of the variants).
    pub(crate) owns: &'static [&'static dyn ConvShaderFamily],
}

/// `winograd-f4-gemm`: the GEMMs on `conv.wgsl`.
pub(crate) static GEMM: WinogradF4 = WinogradF4 {
    variant: ConvVariant::WinogradF4Gemm,
    gemm: direct::gemm_1x1,
    runs_on: |_| true,
    owns: &[&INPUT, &OUTPUT],
};

/// The F(4×4) input transform (`winograd_f4_input.wgsl`: activations to f32 V) for `precision`.
pub fn input_kernel(precision: Precision) -> Kernel {
    Kernel::Conv(ConvShader::new(&INPUT, ConvShaderParams::of(3, 1, precision)))
}

/// The F(4×4) output transform and epilogue (`winograd_f4_output.wgsl`: f32 M to activations).
pub fn output_kernel(precision: Precision) -> Kernel {
    Kernel::Conv(ConvShader::new(&OUTPUT, ConvShaderParams::of(3, 1, precision)))
}

/// One of the two F(4×4) transforms.
pub(crate) struct Transform {
    output: bool,
}

static INPUT: Transform = Transform { output: false };
static OUTPUT: Transform = Transform { output: true };

impl ConvShaderFamily for Transform {
    fn key(&self) -> &'static str {
        self.name()
    }

    fn name(&self) -> &'static str {
        if self.output {
            "winograd_f4_output"
        } else {
            "winograd_f4_input"
        }
    }

    fn all(&self) -> Vec<ConvShaderParams> {
        [Precision::F32, Precision::F16]
            .map(|p| ConvShaderParams::of(3, 1, p))
            .to_vec()
    }

    fn roots(&self) -> &'static [&'static str] {
        if self.output {
            &["winograd_f4_output.wgsl"]
        } else {
            &["winograd_f4_input.wgsl"]
        }
    }

    fn shared_constants(&self, _p: &ConvShaderParams) -> Vec<(&'static str, u32)> {
        vec![("WM", F4_OUT_TILE as u32)]
    }

    fn invocations(&self, _p: &ConvShaderParams) -> u32 {
        WORKGROUP
    }

    fn runtime_checks(&self, _p: &ConvShaderParams) -> wgpu::ShaderRuntimeChecks {
        wgpu::ShaderRuntimeChecks::checked()
    }

    fn identity(&self, p: &ConvShaderParams) -> String {
        let variant = if self.output { "WinogradF4Output" } else { "WinogradF4Input" };
        format!("{variant}({:?})", p.precision)
    }

    fn label(&self, p: &ConvShaderParams) -> String {
        format!("{} {:?}", self.name(), p.precision)
    }

    /// V and M are f32 whatever the activations are.
    fn io(&self) -> (&'static str, &'static str) {
        if self.output {
            (F32_SCRATCH, ACTIVATIONS)
        } else {
            (ACTIVATIONS, F32_SCRATCH)
        }
    }
}

impl ConvAlgorithm for WinogradF4 {
    fn variant(&self) -> ConvVariant {
        self.variant
    }

    fn supports(&self, kernel: usize, stride: usize) -> bool {
        kernel == 3 && stride == 1
    }

    fn runs_on(&self, ctx: &GpuContext) -> bool {
        (self.runs_on)(ctx)
    }

    fn layout(&self) -> WeightLayout {
        WeightLayout::WinogradF4
    }

    fn pack(&self, l: &LayerWeights<'_>) -> Vec<f32> {
        pack_weights(l.weight_oihw, l.cout, l.cin)
    }

    fn shaders(&self) -> Vec<&'static dyn ConvShaderFamily> {
        self.owns.to_vec()
    }

    fn kernels(&self, env: &ConvEnv<'_>, _k: usize, _stride: usize) -> Result<Vec<Kernel>> {
        Ok(vec![
            input_kernel(env.precision),
            (self.gemm)(env)?.kernel,
            output_kernel(env.precision),
        ])
    }

    fn dispatches(&self, plan: &CallPlan<'_>) -> Result<ConvCall> {
        let env = plan.env;
        let call = Call {
            env,
            scratch: env.scratch.get_or_init(|| Scratch::new(env.ctx)),
            gemm: (self.gemm)(env)?,
            weights: plan.weights,
            spec: plan.spec,
            dims: plan.dims,
        };
        call.prepare(plan.at)
    }
}

/// OIHW 3×3 → `U = G g Gᵀ` (in f64, rounded once) as a 1×1 weight of `36·⌈cin/4⌉·4` input rows:
/// row `(ξ·⌈cin/4⌉ + ci/4)·4 + ci%4` for position ξ = 6·i + j of `U[i][j]`, column `co/4`, lane
/// `co%4`; zero for padding channels.
pub fn pack_weights(weight_oihw: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    let (cbw, cols) = (cin.div_ceil(4), cout.div_ceil(4) * 4);
    let mut packed = vec![0.0f32; POSITIONS * cbw * 4 * cols];
    for co in 0..cout {
        for ci in 0..cin {
            let u = transform_kernel::<F4>(&weight_oihw[(co * cin + ci) * 9..][..9]);
            for (xi, &v) in u[..POSITIONS].iter().enumerate() {
                let row = (xi * cbw + ci / 4) * 4 + ci % 4;
                packed[row * cols + co] = v as f32;
            }
        }
    }
    packed
}

/// The tiles of one call and how they are cut into slabs.
#[derive(Clone, Copy, Debug)]
struct Tiling {
    /// Tiles per row.
    across: usize,
    /// Tiles of the output.
    total: usize,
    /// Tiles per slab (a multiple of [`SLAB_ALIGN`]).
    capacity: usize,
}

impl Tiling {
    /// The tiling of `dims` with V and M planes of at most `scratch` bytes.
    fn of(dims: &ConvDims, scratch: u64) -> Result<Tiling> {
        let across = dims.ow.div_ceil(OUT_TILE);
        let total = across * dims.oh.div_ceil(OUT_TILE);
        let blocks = dims.in_blocks.max(dims.out_blocks) as u64;
        let fit = (scratch / (POSITIONS as u64 * blocks * VEC4)) as usize;
        // Whole GEMM workgroups where the scratch allows (no half-empty M tiles but the last).
        let unit = if fit >= TILE_PIXELS {
            TILE_PIXELS
        } else {
            SLAB_ALIGN
        };
        let capacity = (fit / unit * unit).min(total.next_multiple_of(SLAB_ALIGN));
        if capacity == 0 {
            return Err(invalid(format!(
                "winograd-f4-gemm: {blocks} channel blocks do not fit its {scratch}-byte scratch"
            )));
        }
        Ok(Tiling {
            across,
            total,
            capacity,
        })
    }

    /// `(first tile, width)` of every slab; the width is rounded up to [`SLAB_ALIGN`] (the tiles past
    /// the output are transformed and multiplied, never stored).
    fn slabs(&self) -> Vec<(usize, usize)> {
        (0..self.total)
            .step_by(self.capacity)
            .map(|t0| {
                let n = (self.total - t0).next_multiple_of(SLAB_ALIGN);
                (t0, n.min(self.capacity))
            })
            .collect()
    }
}

/// One F(4×4) call being prepared.
struct Call<'a> {
    env: &'a ConvEnv<'a>,
    scratch: &'a Scratch,
    gemm: GemmKernel,
    weights: &'a ConvWeights,
    spec: &'a ConvSpec,
    dims: &'a ConvDims,
}

/// One dispatch before its bind group exists: kernel, uniform block, storage regions and grid.
struct Planned<'r> {
    kernel: Kernel,
    params: Params,
    bound: Bound<'r>,
    groups: [u32; 3],
}

impl<'a> Call<'a> {
    /// The dispatches of the call (validated by the caller: `dims` and `at` are checked).
    fn prepare(&self, at: &ConvRegions<'a>) -> Result<ConvCall> {
        let tiling = Tiling::of(self.dims, self.scratch.bytes())?;
        let mut planned = vec![];
        for (t0, n) in tiling.slabs() {
            planned.push(self.input_transform(at, &tiling, (t0, n))?);
            for xi in 0..POSITIONS {
                planned.push(self.gemm(n, xi)?);
            }
            planned.push(self.output_transform(at, &tiling, (t0, n))?);
        }
        let uniform = self.uniforms(&planned);
        let dispatches = planned
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let params = Region {
                    buffer: &uniform,
                    offset: i as u64 * UNIFORM_STRIDE,
                    size: std::mem::size_of::<Params>() as u64,
                };
                prepare(self.env.ctx, p.kernel, params, &p.bound, p.groups)
            })
            .collect::<Result<Vec<_>>>()?;
        let flops = self.dims.flops(self.spec, 3);
        let buffers = vec![uniform, self.scratch.v.clone(), self.scratch.m.clone()];
        Ok(ConvCall::of_dispatches(
            dispatches,
            buffers,
            flops,
            (self.dims.oh, self.dims.ow),
        ))
    }

    /// Bytes of the 36 planes of one slab of `n` tiles × `blocks` channel blocks, and of one plane.
    fn planes(n: usize, blocks: usize) -> (u64, u64) {
        let plane = (n * blocks) as u64 * VEC4;
        (POSITIONS as u64 * plane, plane)
    }

    /// Workgroups of a transform over `items` (tile, block) pairs, one per invocation.
    fn transform_groups(&self, items: usize) -> Result<[u32; 3]> {
        let groups = items.div_ceil(WORKGROUP as usize);
        if groups > self.env.max_dim() {
            return Err(invalid(
                "winograd-f4-gemm: slab too large for the dispatch grid",
            ));
        }
        Ok([groups as u32, 1, 1])
    }

    /// A transform's uniform block: the call's, with the slab fields `m_tiles` tiles per row,
    /// `k_steps` the slab's first tile, `pairs` its width (see the transforms' headers).
    fn slab_params(&self, tiling: &Tiling, (t0, n): (usize, usize)) -> Params {
        Params {
            m_tiles: tiling.across as u32,
            grid_y: 1,
            k_steps: t0 as u32,
            pairs: n as u32,
            ..self.dims.params(self.spec, self.weights, (0, 1), (0, 0))
        }
    }

    fn input_transform<'r>(
        &'r self,
        at: &ConvRegions<'r>,
        tiling: &Tiling,
        slab: (usize, usize),
    ) -> Result<Planned<'r>> {
        let (v_bytes, _) = Self::planes(slab.1, self.dims.in_blocks);
        let input = Region {
            size: self.dims.in_bytes,
            ..at.input
        };
        Ok(Planned {
            kernel: input_kernel(self.env.precision),
            params: self.slab_params(tiling, slab),
            bound: Bound {
                inp: input,
                wts: self.weights.weights_region(),
                bias: self.weights.bias_region(),
                res: input,
                outp: scratch_region(&self.scratch.v, 0, v_bytes),
            },
            groups: self.transform_groups(slab.1 * self.dims.in_blocks)?,
        })
    }

    /// The GEMM of position `xi` on a slab of `n` tiles: a 1×1 conv of the `1 × n` image V[ξ] into
    /// M[ξ], without epilogue.
    fn gemm(&self, n: usize, xi: usize) -> Result<Planned<'a>> {
        let dims = self.dims;
        let (_, v_plane) = Self::planes(n, dims.in_blocks);
        let (_, m_plane) = Self::planes(n, dims.out_blocks);
        let gemm_dims = ConvDims {
            oh: 1,
            ow: n,
            in_blocks: dims.in_blocks,
            out_blocks: dims.out_blocks,
            in_bytes: v_plane,
            out_bytes: m_plane,
        };
        let grid = gemm_dims.grid(self.env.max_dim(), n, self.gemm.pixels, self.gemm.channels)?;
        let pairs = dims.in_blocks.div_ceil(2);
        let raw = ConvSpec {
            in_h: 1,
            in_w: n,
            residual: false,
            stride: 1,
            leaky: false,
            accumulate: false,
            epilogue: false,
            ..*self.spec
        };
        let cbw = self.weights.cin().div_ceil(4);
        let params = Params {
            in_block0: (xi * cbw + self.spec.in_channels.0 / 4) as u32,
            w_blocks: (POSITIONS * cbw) as u32,
            ..gemm_dims.params(&raw, self.weights, (grid.m_tiles, grid.y), (pairs, pairs))
        };
        let v = scratch_region(&self.scratch.v, xi as u64 * v_plane, v_plane);
        Ok(Planned {
            kernel: self.gemm.kernel,
            params,
            bound: Bound {
                inp: v,
                wts: self.weights.weights_region(),
                bias: self.weights.bias_region(),
                res: v,
                outp: scratch_region(&self.scratch.m, xi as u64 * m_plane, m_plane),
            },
            groups: grid.groups(),
        })
    }

    fn output_transform<'r>(
        &'r self,
        at: &ConvRegions<'r>,
        tiling: &Tiling,
        slab: (usize, usize),
    ) -> Result<Planned<'r>> {
        let (m_bytes, _) = Self::planes(slab.1, self.dims.out_blocks);
        let m = scratch_region(&self.scratch.m, 0, m_bytes);
        let out_bytes = self.dims.out_bytes;
        Ok(Planned {
            kernel: output_kernel(self.env.precision),
            params: self.slab_params(tiling, slab),
            bound: Bound {
                inp: m,
                wts: self.weights.weights_region(),
                bias: self.weights.bias_region(),
                // Without a residual the slot still needs a buffer: M (read-only here too) stands in.
                res: at.residual.map_or(m, |r| Region {
                    size: out_bytes,
                    ..r
                }),
                outp: Region {
                    size: out_bytes,
                    ..at.output
                },
            },
            groups: self.transform_groups(slab.1 * self.dims.out_blocks)?,
        })
    }

    /// One uniform buffer holding every dispatch's block at [`UNIFORM_STRIDE`].
    fn uniforms(&self, planned: &[Planned<'_>]) -> wgpu::Buffer {
        let mut bytes = vec![0u8; planned.len() * UNIFORM_STRIDE as usize];
        for (i, p) in planned.iter().enumerate() {
            let at = i * UNIFORM_STRIDE as usize;
            let block = bytemuck::bytes_of(&p.params);
            bytes[at..at + block.len()].copy_from_slice(block);
        }
        self.env
            .ctx
            .buffer_init("winograd f4 params", &bytes, wgpu::BufferUsages::UNIFORM)
    }
}

/// `size` bytes of a scratch buffer from `offset` (plane offsets are multiples of 256: slab widths
/// are multiples of [`SLAB_ALIGN`]).
fn scratch_region(buffer: &wgpu::Buffer, offset: u64, size: u64) -> Region<'_> {
    Region {
        buffer,
        offset,
        size,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dims(oh: usize, ow: usize, in_blocks: usize, out_blocks: usize) -> ConvDims {
        ConvDims {
            oh,
            ow,
            in_blocks,
            out_blocks,
            in_bytes: 0,
            out_bytes: 0,
        }
    }

    #[test]
    fn slabs_cover_every_tile_within_the_scratch() {
        // 64×2048, 128 channels: 8192 tiles of 36 × 32 blocks × 16 B = 18 KiB, 3641 in 64 MiB; slabs
        // of whole 128-tile GEMM workgroups.
        let t = Tiling::of(&dims(64, 2048, 32, 32), SCRATCH_BYTES).unwrap();
        assert_eq!((t.across, t.total, t.capacity), (512, 8192, 3584));
        assert_eq!(t.slabs(), vec![(0, 3584), (3584, 3584), (7168, 1024)]);
        // One slab, rounded up to 16 tiles: 3×10 tiles of a 12×40 image.
        let t = Tiling::of(&dims(12, 40, 5, 6), SCRATCH_BYTES).unwrap();
        assert_eq!(t.slabs(), vec![(0, 32)]);
        // The same in 16-tile slabs (the `winograd4_slabs` test's 60000-byte binding).
        let t = Tiling::of(&dims(12, 40, 5, 6), 59904).unwrap();
        assert_eq!(t.slabs(), vec![(0, 16), (16, 16)]);
        assert!(Tiling::of(&dims(12, 40, 5, 6), 1000).is_err());
    }
}
