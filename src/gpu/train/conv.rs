//! The train-mode convolution on the GPU, direct tiled kernels for 1×1 and 3×3 at strides 1 and 2
//! (any square kernel with the model's padding): the forward with its bias, unfolded
//! (`conv_forward.wgsl`), the data gradient, a transposed convolution
//! (`conv_data_grad.wgsl`), and the weight gradient, a reduction over every output pixel of the
//! batch split into chunks that run side by side and are then added in order
//! (`conv_weight_grad.wgsl`, `conv_weight_grad_sum.wgsl`: no float atomics), and the bias gradient
//! (`channel_sum.wgsl`). CPU twin:
//! `crate::train::conv::conv2d_forward` and `conv2d_backward`.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::device::dispatch::{BufferCategory, Workgroups};
use crate::gpu::train::dispatches::{check_region, count_u32, fixed_grid, row_len, Dispatches};
use crate::gpu::train::kernels::{TrainKernel, GRAD_STEP, GRAD_TILE};
use crate::gpu::{GpuContext, Region};
use crate::model::shape::ConvShape;
use crate::train::dims::Dims;

/// Output pixels one chunk of the weight gradient reduces, where the scratch allows.
pub const WEIGHT_GRAD_CHUNK: usize = 1024;
/// Most bytes of the weight gradient's per-chunk scratch (fewer, longer chunks beyond).
pub const WEIGHT_GRAD_SCRATCH_MAX: u64 = 64 << 20;

/// `Params` of the `conv_forward.wgsl` and `conv_*grad*.wgsl` kernels (`conv_grad.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ConvParams {
    batch: u32,
    cin: u32,
    cout: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    kernel: u32,
    stride: u32,
    pad: u32,
    chunk: u32,
    chunks: u32,
    accumulate: u32,
    row_len: u32,
    has_bias: u32,
    _pad1: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    conv_params_layout,
    ConvParams {
        batch,
        cin,
        cout,
        in_h,
        in_w,
        out_h,
        out_w,
        kernel,
        stride,
        pad,
        chunk,
        chunks,
        accumulate,
        row_len,
        has_bias,
        _pad1
    }
);

/// How the weight gradient splits its reduction: `(pixels per chunk, chunks)`.
pub fn weight_grad_chunks(shape: &ConvShape, batch: usize) -> (usize, usize) {
    let pixels = (batch * shape.out_h() * shape.out_w()).max(1);
    let by_scratch = (WEIGHT_GRAD_SCRATCH_MAX / (shape.weight_len() as u64 * 4)).max(1) as usize;
    let chunks = pixels.div_ceil(WEIGHT_GRAD_CHUNK).min(by_scratch).max(1);
    let chunk = pixels.div_ceil(chunks).next_multiple_of(GRAD_STEP as usize);
    (chunk, pixels.div_ceil(chunk))
}

/// Bytes of the weight gradient's scratch: one weight-sized share per chunk.
pub fn weight_grad_scratch_bytes(shape: &ConvShape, batch: usize) -> u64 {
    (weight_grad_chunks(shape, batch).1 * shape.weight_len() * 4) as u64
}

fn params(shape: &ConvShape, batch: usize, accumulate: bool) -> Result<ConvParams> {
    let (chunk, chunks) = weight_grad_chunks(shape, batch);
    let u = |what: &str, n: usize| count_u32(what, n);
    Ok(ConvParams {
        batch: u("conv batch", batch)?,
        cin: u("conv input channels", shape.cin)?,
        cout: u("conv output channels", shape.cout)?,
        in_h: u("conv rows", shape.in_h)?,
        in_w: u("conv columns", shape.in_w)?,
        out_h: u("conv output rows", shape.out_h())?,
        out_w: u("conv output columns", shape.out_w())?,
        kernel: u("conv kernel", shape.kernel)?,
        stride: u("conv stride", shape.stride)?,
        pad: u("conv padding", shape.pad())?,
        chunk: u("conv pixels per chunk", chunk)?,
        chunks: u("conv chunks", chunks)?,
        accumulate: accumulate.into(),
        row_len: row_len(shape.weight_len()),
        has_bias: 0,
        _pad1: 0,
    })
}

/// Workgroups of `GRAD_TILE` along `n`.
fn tiles(n: usize) -> usize {
    n.div_ceil(GRAD_TILE as usize)
}

/// `y = conv(x, weight) + bias` (`y` `[batch][cout][out_h][out_w]` from `x`
/// `[batch][cin][in_h][in_w]` and the OIHW `weight`), written.
pub fn forward(
    ctx: &GpuContext,
    shape: &ConvShape,
    batch: usize,
    b: ForwardBuffers<'_>,
) -> Result<Dispatches> {
    check_region("conv input", &b.x, batch * shape.input_len())?;
    check_region("conv weight", &b.weight, shape.weight_len())?;
    check_region("conv output", &b.y, batch * shape.output_len())?;
    let mut p = params(shape, batch, false)?;
    let mut out = Dispatches::default();
    let stand_in;
    let bias = match b.bias {
        Some(bias) => {
            check_region("conv bias", &bias, shape.cout)?;
            p.has_bias = 1;
            bias
        }
        None => {
            // WGSL has no optional binding: an unread one-value stand-in, held with the dispatch.
            stand_in = ctx.storage("fidnet conv no bias", 4, BufferCategory::Scratch);
            Region::whole(&stand_in)
        }
    };
    let pixels = batch * shape.out_h() * shape.out_w();
    let grid = fixed_grid("conv forward tiles", [tiles(shape.cout), tiles(pixels), 1])?;
    let storage = [("x", b.x), ("weight", b.weight), ("bias", bias), ("y", b.y)];
    out.add(ctx, TrainKernel::ConvForward, &p, &storage, grid)?;
    if b.bias.is_none() {
        out.hold(bias.buffer.clone());
    }
    Ok(out)
}

/// The buffers of the forward.
#[derive(Clone, Copy)]
pub struct ForwardBuffers<'a> {
    /// The input.
    pub x: Region<'a>,
    /// The OIHW weight.
    pub weight: Region<'a>,
    /// The bias, where the convolution has one.
    pub bias: Option<Region<'a>>,
    /// The output (written).
    pub y: Region<'a>,
}

/// The input gradient `dx` (`[batch][cin][in_h][in_w]`) from `dy` and the OIHW `weight`; added to
/// `dx` with `accumulate`.
#[allow(clippy::too_many_arguments)]
pub fn data_grad(
    ctx: &GpuContext,
    shape: &ConvShape,
    batch: usize,
    dy: Region<'_>,
    weight: Region<'_>,
    dx: Region<'_>,
    accumulate: bool,
) -> Result<Dispatches> {
    check_region("conv output gradient", &dy, batch * shape.output_len())?;
    check_region("conv weight", &weight, shape.weight_len())?;
    check_region("conv input gradient", &dx, batch * shape.input_len())?;
    let p = params(shape, batch, accumulate)?;
    let pixels = batch * shape.in_h * shape.in_w;
    let grid = fixed_grid("conv data gradient tiles", [tiles(shape.cin), tiles(pixels), 1])?;
    let storage = [("dy", dy), ("weight", weight), ("dx", dx)];
    let mut out = Dispatches::default();
    out.add(ctx, TrainKernel::ConvDataGrad, &p, &storage, grid)?;
    Ok(out)
}

/// The bias gradient `db` (Σ dy per output channel over the batch).
pub fn bias_grad(
    ctx: &GpuContext,
    shape: &ConvShape,
    batch: usize,
    dy: Region<'_>,
    db: Region<'_>,
) -> Result<Dispatches> {
    let dims = Dims::new(batch, shape.cout, shape.out_h(), shape.out_w());
    crate::gpu::train::batchnorm::channel_sums(ctx, dy, db, dims)
}

/// The buffers of the weight gradient.
#[derive(Clone, Copy)]
pub struct WeightGradBuffers<'a> {
    /// The forward's input.
    pub x: Region<'a>,
    /// The output's gradient.
    pub dy: Region<'a>,
    /// Scratch of [`weight_grad_scratch_bytes`].
    pub scratch: Region<'a>,
    /// The OIHW weight gradient (written, or added to with `accumulate`).
    pub dw: Region<'a>,
}

/// The OIHW weight gradient: every chunk's share, then their sum in chunk order.
pub fn weight_grad(
    ctx: &GpuContext,
    shape: &ConvShape,
    batch: usize,
    b: WeightGradBuffers<'_>,
    accumulate: bool,
) -> Result<Dispatches> {
    check_region("conv input", &b.x, batch * shape.input_len())?;
    check_region("conv output gradient", &b.dy, batch * shape.output_len())?;
    let scratch_values = weight_grad_scratch_bytes(shape, batch) as usize / 4;
    check_region("conv weight gradient scratch", &b.scratch, scratch_values)?;
    check_region("conv weight gradient", &b.dw, shape.weight_len())?;
    let p = params(shape, batch, accumulate)?;
    let columns = shape.cin * shape.taps();
    let tiles = [tiles(columns), tiles(shape.cout), p.chunks as usize];
    let grid = fixed_grid("conv weight gradient tiles", tiles)?;
    let mut out = Dispatches::default();
    let shares = [("x", b.x), ("dy", b.dy), ("partial", b.scratch)];
    out.add(ctx, TrainKernel::ConvWeightGrad, &p, &shares, grid)?;
    let sum = [("partial", b.scratch), ("dw", b.dw)];
    let grid = Workgroups::invocations(shape.weight_len());
    out.add(ctx, TrainKernel::ConvWeightGradSum, &p, &sum, grid)?;
    Ok(out)
}
