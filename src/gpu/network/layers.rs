//! The network's small kernels around the convolutions: packing the planar input into C4HW4, the FID
//! head's upsample-and-add epilogue, and the argmax. Each call is a [`Prepared`] dispatch made at
//! plan time (bind group and uniform), so a frame only records dispatches.

use bytemuck::{Pod, Zeroable};

use crate::gpu::conv::Precision;
use crate::gpu::device::dispatch::{Prepared, Workgroups};
use crate::gpu::shader::kernels::{Kernel, FID_FLAG_BIAS, FID_FLAG_LEAKY};
use crate::gpu::network::plan::FID_SOURCES;
use crate::gpu::{GpuContext, Region};
use crate::error::{Error, Result};

/// (name, WGSL) of the four kernels for `precision`, for offline validation.
pub fn shader_sources(precision: Precision) -> Vec<(&'static str, String)> {
    [
        Kernel::PackInput(precision),
        Kernel::FidUpsampleAdd(precision),
        Kernel::Argmax(precision),
        Kernel::CopyRows(precision),
    ]
    .into_iter()
    .map(|k| (k.name(), k.source()))
    .collect()
}

/// The kernels of one precision (pipelines come from the context's cache through
/// [`GpuContext::prepare`]).
#[derive(Clone, Copy, Debug)]
pub struct LayerKernels {
    precision: Precision,
}

/// One side of [`LayerKernels::copy_rows`]: a C4HW4 buffer, the channel block where the copied
/// blocks start in it, its row count and the first row copied.
#[derive(Clone, Copy)]
pub struct RowWindow<'a> {
    /// The buffer.
    pub buffer: &'a wgpu::Buffer,
    /// First channel block (within this buffer) copied.
    pub block0: usize,
    /// Rows of the tensor held by the buffer.
    pub height: usize,
    /// First row copied.
    pub row0: usize,
}

/// [`RowWindow`] on a [`Region`] (a tensor chunk inside a shared buffer).
#[derive(Clone, Copy)]
pub struct RegionWindow<'a> {
    /// The chunk.
    pub region: Region<'a>,
    /// First channel block (within the chunk) copied.
    pub block0: usize,
    /// Rows of the tensor held by the chunk.
    pub height: usize,
    /// First row copied.
    pub row0: usize,
}

impl<'a> From<RowWindow<'a>> for RegionWindow<'a> {
    fn from(w: RowWindow<'a>) -> Self {
        RegionWindow {
            region: Region::whole(w.buffer),
            block0: w.block0,
            height: w.height,
            row0: w.row0,
        }
    }
}

/// One side of [`copy_rows_cpu`]: a planar `[C][H][W]` tensor of `height` rows, from channel `c0`
/// and row `row0`.
pub struct PlanarRows<T> {
    /// The tensor.
    pub data: T,
    /// Its rows.
    pub height: usize,
    /// First channel copied.
    pub c0: usize,
    /// First row copied.
    pub row0: usize,
}

/// CPU twin of `copy_rows.wgsl` on planar tensors: `rows` rows of `channels` channels of width `w`.
pub fn copy_rows_cpu(
    src: PlanarRows<&[f32]>,
    dst: PlanarRows<&mut [f32]>,
    channels: usize,
    rows: usize,
    w: usize,
) {
    for c in 0..channels {
        for y in 0..rows {
            let s = ((src.c0 + c) * src.height + src.row0 + y) * w;
            let d = ((dst.c0 + c) * dst.height + dst.row0 + y) * w;
            dst.data[d..d + w].copy_from_slice(&src.data[s..s + w]);
        }
    }
}

/// A coarse source of [`LayerKernels::fid_upsample_add`]: its chunk (same channel blocks as the
/// accumulator chunk) and size.
pub struct FidSource<'a> {
    /// C4HW4 partial sum at the coarse resolution.
    pub region: Region<'a>,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
}

/// [`LayerKernels::fid_upsample_add`]: `acc ← act(acc + bias + Σ up(src))` over one chunk of
/// `blocks` channel blocks starting at global block `block0`; the accumulator holds rows
/// `row0 .. row0 + out_h` of a `full_h × out_w` image.
pub struct FidAdd<'a> {
    /// The accumulator chunk.
    pub acc: Region<'a>,
    /// The layer's bias (`⌈cout/4⌉` vec4 f32).
    pub bias: &'a wgpu::Buffer,
    /// At most [`FID_SOURCES`] coarse partials.
    pub sources: &'a [FidSource<'a>],
    /// Rows of the accumulator.
    pub out_h: usize,
    /// Columns of the accumulator (and the image).
    pub out_w: usize,
    /// Channel blocks of the chunk.
    pub blocks: usize,
    /// The chunk's first channel block in the layer.
    pub block0: usize,
    /// Add the bias.
    pub add_bias: bool,
    /// LeakyReLU after adding.
    pub leaky: bool,
    /// Rows of the full image.
    pub full_h: usize,
    /// The accumulator's first image row.
    pub row0: usize,
}

/// `Params` of `pack_input.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PackParams {
    hw: u32,
    channels: u32,
    blocks: u32,
    row_len: u32,
}

/// `Source` of `fid_upsample_add.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FidSourceParams {
    h: u32,
    w: u32,
    scale_y: f32,
    scale_x: f32,
}

/// `Params` of `fid_upsample_add.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FidParams {
    out_h: u32,
    out_w: u32,
    blocks: u32,
    block0: u32,
    n_sources: u32,
    flags: u32,
    row_len: u32,
    row0: u32,
    src: [FidSourceParams; FID_SOURCES],
}

/// `Params` of `copy_rows.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CopyRowsParams {
    w: u32,
    rows: u32,
    blocks: u32,
    row_len: u32,
    src_block0: u32,
    src_h: u32,
    src_row0: u32,
    dst_block0: u32,
    dst_h: u32,
    dst_row0: u32,
    _pad0: u32,
    _pad1: u32,
}

/// `Params` of `argmax.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ArgmaxParams {
    hw: u32,
    classes: u32,
    row_len: u32,
    _pad: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    pack_params_layout,
    PackParams {
        hw,
        channels,
        blocks,
        row_len
    }
);
crate::gpu::shader::host_struct::host_struct!(
    fid_source_layout,
    FidSourceParams {
        h,
        w,
        scale_y,
        scale_x
    }
);
crate::gpu::shader::host_struct::host_struct!(
    fid_params_layout,
    FidParams {
        out_h,
        out_w,
        blocks,
        block0,
        n_sources,
        flags,
        row_len,
        row0,
        src
    }
);
crate::gpu::shader::host_struct::host_struct!(
    copy_rows_layout,
    CopyRowsParams {
        w,
        rows,
        blocks,
        row_len,
        src_block0,
        src_h,
        src_row0,
        dst_block0,
        dst_h,
        dst_row0,
        _pad0,
        _pad1
    }
);
crate::gpu::shader::host_struct::host_struct!(
    argmax_layout,
    ArgmaxParams {
        hw,
        classes,
        row_len,
        _pad
    }
);

/// Bilinear source step of an align-corners upsample from `i` to `o` samples.
fn align_corners_scale(i: usize, o: usize) -> f32 {
    if o > 1 && i > 1 {
        (i - 1) as f32 / (o - 1) as f32
    } else {
        0.0
    }
}

impl LayerKernels {
    /// The four kernels for `precision`, compiled now (errors surface here, not per call).
    pub fn new(ctx: &GpuContext, precision: Precision) -> Result<LayerKernels> {
        for k in [
            Kernel::PackInput,
            Kernel::FidUpsampleAdd,
            Kernel::Argmax,
            Kernel::CopyRows,
        ] {
            ctx.kernel(k(precision))?;
        }
        Ok(LayerKernels { precision })
    }

    /// A dispatch of `kernel` (of this precision) with its uniform `P` holding `params` and the
    /// named storage regions.
    fn call<T: Pod>(
        &self,
        ctx: &GpuContext,
        kernel: fn(Precision) -> Kernel,
        params: &T,
        storage: &[(&'static str, Region<'_>)],
        workgroups: Workgroups,
    ) -> Result<Prepared> {
        let (call, _) =
            ctx.prepare_with_uniform(kernel(self.precision), "P", params, storage, workgroups)?;
        Ok(call)
    }

    /// Planar `[channels][h·w]` f32 → C4HW4 blocks `[0, ⌈channels/4⌉)` of `blocked`.
    pub fn pack_input<'a>(
        &self,
        ctx: &GpuContext,
        planar: impl Into<Region<'a>>,
        blocked: impl Into<Region<'a>>,
        channels: usize,
        hw: usize,
    ) -> Result<Prepared> {
        let blocks = channels.div_ceil(4);
        let workgroups = Workgroups::invocations(hw * blocks);
        let params = PackParams {
            hw: hw as u32,
            channels: channels as u32,
            blocks: blocks as u32,
            row_len: workgroups.row_len(0),
        };
        let storage = [("planar", planar.into()), ("blocked", blocked.into())];
        self.call(ctx, Kernel::PackInput, &params, &storage, workgroups)
    }

    /// See [`FidAdd`].
    pub fn fid_upsample_add(&self, ctx: &GpuContext, a: &FidAdd<'_>) -> Result<Prepared> {
        if a.sources.len() > FID_SOURCES {
            return Err(Error::Internal(format!(
                "fid_upsample_add takes at most {FID_SOURCES} coarse sources"
            )));
        }
        let workgroups = Workgroups::invocations(a.out_h * a.out_w * a.blocks);
        let row_len = workgroups.row_len(0);
        let unused = FidSourceParams {
            h: 1,
            w: 1,
            scale_y: 0.0,
            scale_x: 0.0,
        };
        let mut src = [unused; FID_SOURCES];
        for (p, s) in src.iter_mut().zip(a.sources) {
            *p = FidSourceParams {
                h: s.h as u32,
                w: s.w as u32,
                scale_y: align_corners_scale(s.h, a.full_h),
                scale_x: align_corners_scale(s.w, a.out_w),
            };
        }
        let flags =
            if a.add_bias { FID_FLAG_BIAS } else { 0 } | if a.leaky { FID_FLAG_LEAKY } else { 0 };
        let params = FidParams {
            out_h: a.out_h as u32,
            out_w: a.out_w as u32,
            blocks: a.blocks as u32,
            block0: a.block0 as u32,
            n_sources: a.sources.len() as u32,
            flags,
            row_len,
            row0: a.row0 as u32,
            src,
        };
        // Unused source slots are bound to the bias buffer (never read: n_sources).
        let s = |k: usize| a.sources.get(k).map_or(Region::whole(a.bias), |s| s.region);
        let storage = [
            ("acc", a.acc),
            ("bias", Region::whole(a.bias)),
            ("src0", s(0)),
            ("src1", s(1)),
            ("src2", s(2)),
        ];
        self.call(ctx, Kernel::FidUpsampleAdd, &params, &storage, workgroups)
    }

    /// Copies `rows` rows × `blocks` channel blocks of width `w` from `src` to `dst`.
    pub fn copy_rows<'a>(
        &self,
        ctx: &GpuContext,
        src: impl Into<RegionWindow<'a>>,
        dst: impl Into<RegionWindow<'a>>,
        blocks: usize,
        rows: usize,
        w: usize,
    ) -> Result<Prepared> {
        let (src, dst) = (src.into(), dst.into());
        let workgroups = Workgroups::invocations(rows * w * blocks);
        let row_len = workgroups.row_len(0);
        let params = CopyRowsParams {
            w: w as u32,
            rows: rows as u32,
            blocks: blocks as u32,
            row_len,
            src_block0: src.block0 as u32,
            src_h: src.height as u32,
            src_row0: src.row0 as u32,
            dst_block0: dst.block0 as u32,
            dst_h: dst.height as u32,
            dst_row0: dst.row0 as u32,
            _pad0: 0,
            _pad1: 0,
        };
        let storage = [("src", src.region), ("dst", dst.region)];
        self.call(ctx, Kernel::CopyRows, &params, &storage, workgroups)
    }

    /// Per-pixel argmax of a C4HW4 logits buffer into u32 labels.
    pub fn argmax<'a>(
        &self,
        ctx: &GpuContext,
        logits: impl Into<Region<'a>>,
        labels: impl Into<Region<'a>>,
        classes: usize,
        hw: usize,
    ) -> Result<Prepared> {
        let workgroups = Workgroups::invocations(hw);
        let row_len = workgroups.row_len(0);
        let params = ArgmaxParams {
            hw: hw as u32,
            classes: classes as u32,
            row_len,
            _pad: 0,
        };
        let storage = [("logits", logits.into()), ("labels", labels.into())];
        self.call(ctx, Kernel::Argmax, &params, &storage, workgroups)
    }
}
