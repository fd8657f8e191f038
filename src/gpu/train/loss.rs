//! Softmax and the authors' weighted, masked cross-entropy per pixel with the logits' gradient
//! (`softmax_cross_entropy.wgsl`, the gradient of a mean over `k` pixels), then the mean of the
//! hardest `k` (`hardest_*.wgsl`: a radix select of the k-th largest loss over the f32 bits as
//! ordered u32 keys, 8 bits a pass, the ties at it taken in pixel order through a prefix sum, the
//! chosen losses summed in a fixed order, the other pixels' gradient zeroed). CPU twins:
//! `crate::train::cross_entropy::{pixel_losses, hardest, weighted_cross_entropy}`.

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::{BufferCategory, Workgroups};
use crate::gpu::train::dispatches::{check_region, count_u32, fixed_grid, row_len, Dispatches};
use crate::gpu::train::kernels::TrainKernel;
use crate::gpu::{GpuContext, Region};
use crate::train::dims::Dims;

/// `Params` of `softmax_cross_entropy.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CrossEntropyParams {
    batch: u32,
    classes: u32,
    plane: u32,
    row_len: u32,
    k: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

/// `Params` of the `hardest_*.wgsl` kernels (`hardest_common.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct HardestParams {
    n: u32,
    row_len: u32,
    shift: u32,
    k: u32,
    blocks: u32,
    classes: u32,
    plane: u32,
    _pad: u32,
}

/// `SelectState` of the radix select (scratch between its passes).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SelectState {
    prefix: u32,
    remaining: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    hardest_params_layout,
    HardestParams {
        n,
        row_len,
        shift,
        k,
        blocks,
        classes,
        plane,
        _pad
    }
);
crate::gpu::shader::host_struct::host_struct!(
    select_state_layout,
    SelectState { prefix, remaining }
);
crate::gpu::shader::host_struct::host_struct!(
    cross_entropy_params_layout,
    CrossEntropyParams {
        batch,
        classes,
        plane,
        row_len,
        k,
        _pad0,
        _pad1,
        _pad2
    }
);

/// What the loss reads and writes.
#[derive(Clone, Copy)]
pub struct CrossEntropyBuffers<'a> {
    /// Logits `[B][classes][H][W]`.
    pub logits: Region<'a>,
    /// Learning class per pixel (u32, `[B][H][W]`), checked below the class count by the host.
    pub labels: Region<'a>,
    /// The mask per pixel.
    pub mask: Region<'a>,
    /// The class weights.
    pub weights: Region<'a>,
    /// Each pixel's loss (written).
    pub losses: Region<'a>,
    /// The logits' gradient (written).
    pub grad: Region<'a>,
}

/// Every pixel's loss, and the gradient of their mean over `k` pixels (`dims` are the logits').
pub fn softmax_cross_entropy(
    ctx: &GpuContext,
    b: CrossEntropyBuffers<'_>,
    dims: Dims,
    k: usize,
) -> Result<Dispatches> {
    for (what, r, n) in [
        ("cross_entropy logits", &b.logits, dims.len()),
        ("cross_entropy labels", &b.labels, dims.pixels()),
        ("cross_entropy mask", &b.mask, dims.pixels()),
        ("cross_entropy class weights", &b.weights, dims.channels),
        ("cross_entropy pixel losses", &b.losses, dims.pixels()),
        ("cross_entropy gradient", &b.grad, dims.len()),
    ] {
        check_region(what, r, n)?;
    }
    check_k(k, dims.pixels())?;
    let params = CrossEntropyParams {
        batch: count_u32("cross_entropy batch", dims.batch)?,
        classes: count_u32("cross_entropy classes", dims.channels)?,
        plane: count_u32("cross_entropy plane", dims.plane())?,
        row_len: row_len(dims.pixels()),
        k: k as f32,
        _pad0: 0,
        _pad1: 0,
        _pad2: 0,
    };
    let storage = [
        ("logits", b.logits),
        ("labels", b.labels),
        ("mask", b.mask),
        ("weights", b.weights),
        ("losses", b.losses),
        ("grad", b.grad),
    ];
    let mut out = Dispatches::default();
    let grid = Workgroups::invocations(dims.pixels());
    out.add(ctx, TrainKernel::SoftmaxCrossEntropy, &params, &storage, grid)?;
    Ok(out)
}

/// What the hardest-pixel mean reads and writes.
#[derive(Clone, Copy)]
pub struct HardestBuffers<'a> {
    /// Each pixel's loss (`[B·H·W]`).
    pub losses: Region<'a>,
    /// The logits' gradient of the mean over `k` pixels (`[B][classes][H][W]`), zeroed here at the
    /// pixels not chosen.
    pub grad: Region<'a>,
    /// The loss (one value, written).
    pub loss: Region<'a>,
}

/// The mean of the `k` largest pixel losses (the earlier pixel first among equal ones), and the
/// gradient kept at those pixels only; `dims` are the logits'. The selection's scratch is made here
/// and held with the dispatches.
pub fn hardest_mean(
    ctx: &GpuContext,
    b: HardestBuffers<'_>,
    dims: Dims,
    k: usize,
) -> Result<Dispatches> {
    let n = dims.pixels();
    check_region("pixel losses", &b.losses, n)?;
    check_region("cross_entropy gradient", &b.grad, dims.len())?;
    check_region("loss", &b.loss, 1)?;
    check_k(k, n)?;
    let blocks = n.div_ceil(256);
    let base = HardestParams {
        n: count_u32("pixels", n)?,
        row_len: row_len(n),
        shift: 0,
        k: k as u32,
        blocks: count_u32("pixel blocks", blocks)?,
        classes: count_u32("classes", dims.channels)?,
        plane: count_u32("plane", dims.plane())?,
        _pad: 0,
    };
    let scratch = |label: &str, bytes: usize| ctx.storage(label, bytes as u64, BufferCategory::Scratch);
    let state = scratch("fidnet hardest state", 8);
    let histogram = scratch("fidnet hardest histogram", 256 * 4);
    let tie_counts = scratch("fidnet hardest tie counts", blocks * 4);
    let tie_offsets = scratch("fidnet hardest tie offsets", blocks * 4);
    let chosen = scratch("fidnet hardest chosen", n * 4);
    let loss_sums = scratch("fidnet hardest loss sums", blocks * 4);
    let (s, h) = (Region::whole(&state), Region::whole(&histogram));
    let (tc, to) = (Region::whole(&tie_counts), Region::whole(&tie_offsets));
    let (ch, ls) = (Region::whole(&chosen), Region::whole(&loss_sums));
    let per_pixel = Workgroups::invocations(n);
    let one = fixed_grid("hardest selection", [1, 1, 1])?;
    let mut out = Dispatches::default();
    for shift in [24, 16, 8, 0] {
        let p = HardestParams { shift, ..base };
        let hist = [("losses", b.losses), ("state", s), ("histogram", h)];
        out.add(ctx, TrainKernel::HardestHistogram, &p, &hist, per_pixel)?;
        let digit = [("histogram", h), ("state", s)];
        out.add(ctx, TrainKernel::HardestDigit, &p, &digit, one)?;
    }
    let ties = [("losses", b.losses), ("state", s), ("tie_counts", tc)];
    out.add(ctx, TrainKernel::HardestTies, &base, &ties, per_pixel)?;
    let offsets = [("tie_counts", tc), ("tie_offsets", to)];
    out.add(ctx, TrainKernel::HardestOffsets, &base, &offsets, one)?;
    let choose = [
        ("losses", b.losses),
        ("state", s),
        ("tie_offsets", to),
        ("chosen", ch),
        ("loss_sums", ls),
    ];
    out.add(ctx, TrainKernel::HardestChoose, &base, &choose, per_pixel)?;
    let mean = [("loss_sums", ls), ("loss", b.loss)];
    out.add(ctx, TrainKernel::HardestLoss, &base, &mean, one)?;
    let apply = [("chosen", ch), ("grad", b.grad)];
    let grid = Workgroups::invocations(dims.len());
    let p = HardestParams {
        row_len: row_len(dims.len()),
        ..base
    };
    out.add(ctx, TrainKernel::HardestApply, &p, &apply, grid)?;
    for buffer in [state, histogram, tie_counts, tie_offsets, chosen, loss_sums] {
        out.hold(buffer);
    }
    Ok(out)
}

/// Refuses a mean over no pixel or over more than there are.
fn check_k(k: usize, pixels: usize) -> Result<()> {
    if k == 0 || k > pixels {
        return Err(Error::Training {
            op: "cross_entropy".into(),
            msg: format!("the mean over {k} of {pixels} pixels"),
        });
    }
    Ok(())
}
