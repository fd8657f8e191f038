//! The FID decoder's backward steps: the bilinear upsample's (`align_corners=True`) as a gather,
//! each input pixel summing the output gradients that read it (`upsample_backward.wgsl`, no float
//! atomics), and the concatenation's, each input's channel slice of the output gradient
//! (`channel_slice.wgsl`). CPU twins in `crate::train::fid`.

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::Workgroups;
use crate::gpu::train::dispatches::{check_region, count_u32, row_len, Dispatches};
use crate::gpu::train::kernels::TrainKernel;
use crate::gpu::{GpuContext, Region};
use crate::train::dims::Dims;
use crate::train::fid::align_corners_scale;

/// `Params` of `upsample_backward.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct UpsampleParams {
    planes: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    row_len: u32,
    scale_y: f32,
    scale_x: f32,
}

/// `Params` of `channel_slice.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SliceParams {
    batch: u32,
    channels: u32,
    src_channels: u32,
    first: u32,
    plane: u32,
    row_len: u32,
    accumulate: u32,
    _pad: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    upsample_params_layout,
    UpsampleParams {
        planes,
        in_h,
        in_w,
        out_h,
        out_w,
        row_len,
        scale_y,
        scale_x
    }
);
crate::gpu::shader::host_struct::host_struct!(
    slice_params_layout,
    SliceParams {
        batch,
        channels,
        src_channels,
        first,
        plane,
        row_len,
        accumulate,
        _pad
    }
);

/// The gradient `dx` of the upsample's input (`dims`) from its output's gradient `dy`
/// (`out_h × out_w`).
pub fn upsample_backward(
    ctx: &GpuContext,
    dy: Region<'_>,
    dx: Region<'_>,
    dims: Dims,
    out_h: usize,
    out_w: usize,
) -> Result<Dispatches> {
    let planes = dims.batch * dims.channels;
    check_region("upsample output gradient", &dy, planes * out_h * out_w)?;
    check_region("upsample input gradient", &dx, dims.len())?;
    let params = UpsampleParams {
        planes: count_u32("upsample planes", planes)?,
        in_h: count_u32("upsample rows", dims.height)?,
        in_w: count_u32("upsample columns", dims.width)?,
        out_h: count_u32("upsample output rows", out_h)?,
        out_w: count_u32("upsample output columns", out_w)?,
        row_len: row_len(dims.len()),
        scale_y: align_corners_scale(dims.height, out_h),
        scale_x: align_corners_scale(dims.width, out_w),
    };
    let mut out = Dispatches::default();
    let storage = [("dy", dy), ("dx", dx)];
    let grid = Workgroups::invocations(dims.len());
    out.add(ctx, TrainKernel::UpsampleBackward, &params, &storage, grid)?;
    Ok(out)
}

/// Where one input of a concatenation lies in its output: channels `first .. first + channels` of
/// `total`, for a batch of planes of `plane` pixels.
#[derive(Clone, Copy, Debug)]
pub struct ChannelSlice {
    /// Images.
    pub batch: usize,
    /// The input's channels.
    pub channels: usize,
    /// The concatenation's channels.
    pub total: usize,
    /// The input's first channel in the concatenation.
    pub first: usize,
    /// Pixels per plane.
    pub plane: usize,
}

/// The input's gradient `grad` (`[batch][channels][plane]`): its slice of the concatenation's
/// gradient `dy`, written, or added to `grad` with `accumulate`.
pub fn concat_backward(
    ctx: &GpuContext,
    dy: Region<'_>,
    grad: Region<'_>,
    slice: ChannelSlice,
    accumulate: bool,
) -> Result<Dispatches> {
    let s = slice;
    if s.first + s.channels > s.total {
        return Err(Error::ShapeMismatch {
            what: "concat input's channels".into(),
            expected: format!("within the concatenation's {} channels", s.total),
            found: format!("channels {}..{}", s.first, s.first + s.channels),
        });
    }
    let n = s.batch * s.channels * s.plane;
    check_region("concat output gradient", &dy, s.batch * s.total * s.plane)?;
    check_region("concat input gradient", &grad, n)?;
    let params = SliceParams {
        batch: count_u32("concat batch", s.batch)?,
        channels: count_u32("concat channels", s.channels)?,
        src_channels: count_u32("concat channels", s.total)?,
        first: count_u32("concat first channel", s.first)?,
        plane: count_u32("concat plane", s.plane)?,
        row_len: row_len(n),
        accumulate: accumulate.into(),
        _pad: 0,
    };
    let mut out = Dispatches::default();
    let storage = [("src", dy), ("dst", grad)];
    let grid = Workgroups::invocations(n);
    out.add(ctx, TrainKernel::ChannelSlice, &params, &storage, grid)?;
    Ok(out)
}
