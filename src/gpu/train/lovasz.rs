//! Lovász-Softmax on the GPU (`lovasz_*.wgsl`), the authors' `Lovasz_softmax(ignore=0)` over the
//! whole batch: each class's errors |fg − p_c| sorted in decreasing order by a stable LSD radix sort
//! on their bits (4 bits a pass, 8 passes, every class at once), the foreground counted along each
//! order, the Lovász gradient, the loss over the present classes, and the gradient with respect to
//! the probabilities. CPU twin: `crate::train::lovasz::lovasz_softmax`.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::device::dispatch::{BufferCategory, Workgroups};
use crate::gpu::train::dispatches::{check_region, count_u32, fixed_grid, Dispatches};
use crate::gpu::train::kernels::{TrainKernel, LOVASZ_DIGITS};
use crate::gpu::{GpuContext, Region};
use crate::train::dims::Dims;

/// Entries of a row one workgroup of the per-block kernels covers.
const BLOCK: usize = 256;
/// Bits of the sort's keys each radix pass takes.
const DIGIT_BITS: u32 = LOVASZ_DIGITS.trailing_zeros();

/// `Params` of the `lovasz_*.wgsl` kernels (`lovasz_common.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LovaszParams {
    n: u32,
    blocks: u32,
    classes: u32,
    plane: u32,
    shift: u32,
    scan_len: u32,
    _pad0: u32,
    _pad1: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    lovasz_params_layout,
    LovaszParams {
        n,
        blocks,
        classes,
        plane,
        shift,
        scan_len,
        _pad0,
        _pad1
    }
);

/// What the Lovász term reads and writes.
#[derive(Clone, Copy)]
pub struct LovaszBuffers<'a> {
    /// Class probabilities `[B][classes][H][W]` (a softmax output).
    pub probs: Region<'a>,
    /// Label per pixel (u32, `[B][H][W]`), checked below the class count by the host.
    pub labels: Region<'a>,
    /// The probabilities' gradient (written, `[B][classes][H][W]`).
    pub grad: Region<'a>,
    /// The loss (one value, written).
    pub loss: Region<'a>,
}

/// The sort's and the scans' scratch: keys and pixel indices twice (each pass reads one pair and
/// writes the other), the digit counts, the foreground counts, each class's pixel count, the loss
/// per block.
struct Scratch {
    keys: [wgpu::Buffer; 2],
    pixels: [wgpu::Buffer; 2],
    digit_counts: wgpu::Buffer,
    fg_counts: wgpu::Buffer,
    // Row totals of the scans: the digit passes' (unused) and, last, each class's pixel count.
    class_pixels: wgpu::Buffer,
    loss_sums: wgpu::Buffer,
}

/// The scratch buffers' labels and sizes in 4-byte values, in [`Scratch`]'s field order.
fn scratch_layout(dims: Dims) -> [(&'static str, u64); 8] {
    let (rows, n) = (dims.channels as u64, dims.pixels() as u64);
    let blocks = dims.pixels().div_ceil(BLOCK) as u64;
    [
        ("fidnet lovasz keys", rows * n),
        ("fidnet lovasz keys", rows * n),
        ("fidnet lovasz pixels", rows * n),
        ("fidnet lovasz pixels", rows * n),
        ("fidnet lovasz digit counts", rows * LOVASZ_DIGITS as u64 * blocks),
        ("fidnet lovasz foreground counts", rows * blocks),
        ("fidnet lovasz class pixels", rows),
        ("fidnet lovasz loss sums", rows * blocks),
    ]
}

/// Bytes of the scratch [`lovasz_softmax`] makes at `dims` (the probabilities').
pub fn scratch_bytes(dims: Dims) -> u64 {
    scratch_layout(dims).iter().map(|(_, v)| v.max(&1) * 4).sum()
}

impl Scratch {
    fn new(ctx: &GpuContext, dims: Dims) -> Scratch {
        let [k0, k1, p0, p1, digits, fg, classes, sums] = scratch_layout(dims)
            .map(|(label, values)| ctx.storage(label, values.max(1) * 4, BufferCategory::Scratch));
        Scratch {
            keys: [k0, k1],
            pixels: [p0, p1],
            digit_counts: digits,
            fg_counts: fg,
            class_pixels: classes,
            loss_sums: sums,
        }
    }

    /// The eight stable passes, from the lowest digit; an even count leaves the order in
    /// `keys[0]`, `pixels[0]`.
    fn sort(&self, ctx: &GpuContext, out: &mut Dispatches, base: LovaszParams, grid: Workgroups) -> Result<()> {
        let counts = Region::whole(&self.digit_counts);
        for (pass, shift) in (0..u32::BITS).step_by(DIGIT_BITS as usize).enumerate() {
            let (from, to) = (pass % 2, 1 - pass % 2);
            let p = LovaszParams { shift, ..base };
            let keys_in = Region::whole(&self.keys[from]);
            out.add(ctx, TrainKernel::LovaszDigitCounts, &p, &[("keys", keys_in), ("counts", counts)], grid)?;
            self.scan(ctx, out, base, counts, base.blocks * LOVASZ_DIGITS)?;
            let scatter = [
                ("keys_in", keys_in),
                ("pixels_in", Region::whole(&self.pixels[from])),
                ("offsets", counts),
                ("keys_out", Region::whole(&self.keys[to])),
                ("pixels_out", Region::whole(&self.pixels[to])),
            ];
            out.add(ctx, TrainKernel::LovaszScatter, &p, &scatter, grid)?;
        }
        Ok(())
    }

    /// Each class row of `values` (`scan_len` apiece) scanned in place, totals into `class_pixels`.
    fn scan(&self, ctx: &GpuContext, out: &mut Dispatches, base: LovaszParams, values: Region<'_>, scan_len: u32) -> Result<()> {
        let p = LovaszParams { scan_len, ..base };
        let storage = [("values", values), ("totals", Region::whole(&self.class_pixels))];
        let rows = fixed_grid("lovasz scan rows", [base.classes as usize, 1, 1])?;
        out.add(ctx, TrainKernel::LovaszScan, &p, &storage, rows)
    }

    /// Along the sorted rows: the foreground counted, the gradient, the loss.
    fn reduce(&self, ctx: &GpuContext, out: &mut Dispatches, base: LovaszParams, grid: Workgroups, b: &LovaszBuffers<'_>) -> Result<()> {
        let pixels = Region::whole(&self.pixels[0]);
        let fg = Region::whole(&self.fg_counts);
        let count = [("labels", b.labels), ("pixels", pixels), ("fg_counts", fg)];
        out.add(ctx, TrainKernel::LovaszFgCounts, &base, &count, grid)?;
        self.scan(ctx, out, base, fg, base.blocks)?;
        let (class_pixels, loss_sums) = (Region::whole(&self.class_pixels), Region::whole(&self.loss_sums));
        let grad = [
            ("probs", b.probs),
            ("labels", b.labels),
            ("pixels", pixels),
            ("fg_offsets", fg),
            ("class_pixels", class_pixels),
            ("grad", b.grad),
            ("loss_sums", loss_sums),
        ];
        out.add(ctx, TrainKernel::LovaszGrad, &base, &grad, grid)?;
        let loss = [("class_pixels", class_pixels), ("loss_sums", loss_sums), ("loss", b.loss)];
        out.add(ctx, TrainKernel::LovaszLoss, &base, &loss, Workgroups::Fixed([1, 1, 1]))
    }

    fn hold(self, out: &mut Dispatches) {
        let [k0, k1] = self.keys;
        let [p0, p1] = self.pixels;
        for buffer in [k0, k1, p0, p1, self.digit_counts, self.fg_counts, self.class_pixels, self.loss_sums] {
            out.hold(buffer);
        }
    }
}

/// The Lovász-Softmax loss of `b.probs` against `b.labels` (`dims` are the probabilities') into
/// `b.loss`, its gradient with respect to the probabilities into `b.grad`. The scratch is made here
/// and held with the dispatches.
pub fn lovasz_softmax(ctx: &GpuContext, b: LovaszBuffers<'_>, dims: Dims) -> Result<Dispatches> {
    check_region("lovasz probabilities", &b.probs, dims.len())?;
    check_region("lovasz labels", &b.labels, dims.pixels())?;
    check_region("lovasz probability gradient", &b.grad, dims.len())?;
    check_region("lovasz loss", &b.loss, 1)?;
    // Every class's row of the sort is indexed as one u32.
    count_u32("lovasz sort entries", dims.len())?;
    let blocks = dims.pixels().div_ceil(BLOCK);
    let base = LovaszParams {
        n: count_u32("lovasz pixels", dims.pixels())?,
        blocks: count_u32("lovasz blocks", blocks)?,
        classes: count_u32("lovasz classes", dims.channels)?,
        plane: count_u32("lovasz plane", dims.plane())?,
        shift: 0,
        scan_len: 0,
        _pad0: 0,
        _pad1: 0,
    };
    let grid = fixed_grid("lovasz blocks", [blocks, dims.channels, 1])?;
    let scratch = Scratch::new(ctx, dims);
    let mut out = Dispatches::default();
    let errors = [
        ("probs", b.probs),
        ("labels", b.labels),
        ("keys", Region::whole(&scratch.keys[0])),
        ("pixels", Region::whole(&scratch.pixels[0])),
    ];
    out.add(ctx, TrainKernel::LovaszErrors, &base, &errors, grid)?;
    scratch.sort(ctx, &mut out, base, grid)?;
    scratch.reduce(ctx, &mut out, base, grid, &b)?;
    scratch.hold(&mut out);
    Ok(out)
}
