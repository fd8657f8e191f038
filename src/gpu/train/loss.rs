//! Softmax and the authors' weighted, masked cross-entropy per pixel with the logits' gradient
//! (`softmax_cross_entropy.wgsl`). The hardest-15 % selection is not here yet: the kernel's
//! gradient is that of the mean over `k` pixels, all of them chosen. CPU twins:
//! `crate::train::cross_entropy::{pixel_losses, weighted_cross_entropy}`.

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::Workgroups;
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
    if k == 0 || k > dims.pixels() {
        return Err(Error::Training {
            op: "cross_entropy".into(),
            msg: format!("the mean over {k} of {} pixels", dims.pixels()),
        });
    }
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
