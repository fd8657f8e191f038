//! Softmax and the authors' weighted, masked cross-entropy per pixel with the logits' gradient
//! (`softmax_cross_entropy.wgsl`, the gradient of a mean over `k` pixels), then the mean of the
//! hardest `k` (`hardest_*.wgsl`: a radix select of the k-th largest loss over the f32 bits as
//! ordered u32 keys, 8 bits a pass, the ties at it taken in pixel order through a prefix sum, the
//! chosen losses summed in a fixed order, the other pixels' gradient zeroed); and the softmax's
//! backward (`softmax_backward.wgsl`), by which the Lovász term's gradient joins the logits'. CPU
//! twins: `crate::train::cross_entropy::{pixel_losses, hardest, weighted_cross_entropy}`,
//! `crate::train::softmax::{softmax_forward, softmax_backward}`.

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::{BufferCategory, Workgroups};
use crate::gpu::train::dispatches::{check_region, count_u32, row_len, Dispatches};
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
    /// The softmax of the logits (written, `[B][classes][H][W]`), for the Lovász term.
    pub probs: Region<'a>,
}

/// Every pixel's loss, the gradient of their mean over `k` pixels, and the softmax (`dims` are the
/// logits').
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
        ("cross_entropy probabilities", &b.probs, dims.len()),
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
        ("probs", b.probs),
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

/// The selection's scratch between its passes.
struct Selection {
    state: wgpu::Buffer,
    histogram: wgpu::Buffer,
    tie_counts: wgpu::Buffer,
    tie_offsets: wgpu::Buffer,
    chosen: wgpu::Buffer,
    loss_sums: wgpu::Buffer,
}

/// The selection's scratch buffers' labels and bytes, in [`Selection`]'s field order.
fn selection_layout(pixels: usize) -> [(&'static str, u64); 6] {
    let blocks = pixels.div_ceil(256) as u64;
    [
        ("fidnet hardest state", 8),
        ("fidnet hardest histogram", 256 * 4),
        ("fidnet hardest tie counts", blocks * 4),
        ("fidnet hardest tie offsets", blocks * 4),
        ("fidnet hardest chosen", pixels as u64 * 4),
        ("fidnet hardest loss sums", blocks * 4),
    ]
}

/// Bytes of the scratch [`hardest_mean`] makes over `pixels` pixel losses.
pub fn hardest_scratch_bytes(pixels: usize) -> u64 {
    selection_layout(pixels).iter().map(|(_, b)| b).sum()
}

impl Selection {
    fn new(ctx: &GpuContext, pixels: usize) -> Selection {
        let [state, histogram, tie_counts, tie_offsets, chosen, loss_sums] = selection_layout(pixels)
            .map(|(label, bytes)| ctx.storage(label, bytes, BufferCategory::Scratch));
        Selection {
            state,
            histogram,
            tie_counts,
            tie_offsets,
            chosen,
            loss_sums,
        }
    }

    /// The four radix passes: the k-th largest key and the ties still to take, into `state`.
    fn radix_select(&self, ctx: &GpuContext, out: &mut Dispatches, base: HardestParams, losses: Region<'_>) -> Result<()> {
        let (state, histogram) = (Region::whole(&self.state), Region::whole(&self.histogram));
        let one = Workgroups::Fixed([1, 1, 1]);
        for shift in [24, 16, 8, 0] {
            let p = HardestParams { shift, ..base };
            let hist = [("losses", losses), ("state", state), ("histogram", histogram)];
            out.add(ctx, TrainKernel::HardestHistogram, &p, &hist, Workgroups::invocations(base.n as usize))?;
            let digit = [("histogram", histogram), ("state", state)];
            out.add(ctx, TrainKernel::HardestDigit, &p, &digit, one)?;
        }
        Ok(())
    }

    /// The chosen pixels (ties in pixel order) and each block's sum of their losses.
    fn choose(&self, ctx: &GpuContext, out: &mut Dispatches, base: HardestParams, losses: Region<'_>) -> Result<()> {
        let state = Region::whole(&self.state);
        let (counts, offsets) = (Region::whole(&self.tie_counts), Region::whole(&self.tie_offsets));
        let per_pixel = Workgroups::invocations(base.n as usize);
        let ties = [("losses", losses), ("state", state), ("tie_counts", counts)];
        out.add(ctx, TrainKernel::HardestTies, &base, &ties, per_pixel)?;
        let scan = [("tie_counts", counts), ("tie_offsets", offsets)];
        out.add(ctx, TrainKernel::HardestOffsets, &base, &scan, Workgroups::Fixed([1, 1, 1]))?;
        let choose = [
            ("losses", losses),
            ("state", state),
            ("tie_offsets", offsets),
            ("chosen", Region::whole(&self.chosen)),
            ("loss_sums", Region::whole(&self.loss_sums)),
        ];
        out.add(ctx, TrainKernel::HardestChoose, &base, &choose, per_pixel)
    }

    /// The mean of the chosen losses into `loss`, and the gradient zeroed at the other pixels.
    fn reduce(&self, ctx: &GpuContext, out: &mut Dispatches, base: HardestParams, b: &HardestBuffers<'_>, dims: Dims) -> Result<()> {
        let mean = [("loss_sums", Region::whole(&self.loss_sums)), ("loss", b.loss)];
        out.add(ctx, TrainKernel::HardestLoss, &base, &mean, Workgroups::Fixed([1, 1, 1]))?;
        let apply = [("chosen", Region::whole(&self.chosen)), ("grad", b.grad)];
        let p = HardestParams {
            row_len: row_len(dims.len()),
            ..base
        };
        out.add(ctx, TrainKernel::HardestApply, &p, &apply, Workgroups::invocations(dims.len()))
    }

    fn hold(self, out: &mut Dispatches) {
        for buffer in [self.state, self.histogram, self.tie_counts, self.tie_offsets, self.chosen, self.loss_sums] {
            out.hold(buffer);
        }
    }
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
    let base = HardestParams {
        n: count_u32("pixels", n)?,
        row_len: row_len(n),
        shift: 0,
        k: k as u32,
        blocks: count_u32("pixel blocks", n.div_ceil(256))?,
        classes: count_u32("classes", dims.channels)?,
        plane: count_u32("plane", dims.plane())?,
        _pad: 0,
    };
    let selection = Selection::new(ctx, n);
    let mut out = Dispatches::default();
    selection.radix_select(ctx, &mut out, base, b.losses)?;
    selection.choose(ctx, &mut out, base, b.losses)?;
    selection.reduce(ctx, &mut out, base, &b, dims)?;
    selection.hold(&mut out);
    Ok(out)
}

/// `Params` of `softmax_backward.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SoftmaxBackwardParams {
    batch: u32,
    classes: u32,
    plane: u32,
    row_len: u32,
    weight: f32,
    accumulate: u32,
    _pad0: u32,
    _pad1: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    softmax_backward_params_layout,
    SoftmaxBackwardParams {
        batch,
        classes,
        plane,
        row_len,
        weight,
        accumulate,
        _pad0,
        _pad1
    }
);

/// What the softmax's backward reads and writes.
#[derive(Clone, Copy)]
pub struct SoftmaxBackwardBuffers<'a> {
    /// The softmax output `[B][classes][H][W]`.
    pub probs: Region<'a>,
    /// Its gradient.
    pub dprobs: Region<'a>,
    /// The logits' gradient (written, or added into).
    pub grad: Region<'a>,
}

/// `grad (+)= weight · p · (dp − Σ p · dp)` per pixel (`dims` are the logits'); `accumulate` adds
/// into `grad` (the cross-entropy's gradient already there) instead of overwriting it.
pub fn softmax_backward(
    ctx: &GpuContext,
    b: SoftmaxBackwardBuffers<'_>,
    dims: Dims,
    weight: f32,
    accumulate: bool,
) -> Result<Dispatches> {
    for (what, r) in [
        ("softmax output", &b.probs),
        ("softmax output gradient", &b.dprobs),
        ("logits gradient", &b.grad),
    ] {
        check_region(what, r, dims.len())?;
    }
    let params = SoftmaxBackwardParams {
        batch: count_u32("softmax batch", dims.batch)?,
        classes: count_u32("softmax classes", dims.channels)?,
        plane: count_u32("softmax plane", dims.plane())?,
        row_len: row_len(dims.pixels()),
        weight,
        accumulate: u32::from(accumulate),
        _pad0: 0,
        _pad1: 0,
    };
    let storage = [("probs", b.probs), ("dprobs", b.dprobs), ("grad", b.grad)];
    let mut out = Dispatches::default();
    let grid = Workgroups::invocations(dims.pixels());
    out.add(ctx, TrainKernel::SoftmaxBackward, &params, &storage, grid)?;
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
