//! LeakyReLU's backward and the gradient handed on unchanged (the residual add's backward, and the
//! sum of a tensor's readers' gradients): `leaky_relu_backward.wgsl`, `add_into.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::error::Result;
use crate::gpu::device::dispatch::Workgroups;
use crate::gpu::train::dispatches::{check_region, count_u32, row_len, Dispatches};
use crate::gpu::train::kernels::TrainKernel;
use crate::gpu::{GpuContext, Region};
use crate::train::pointwise::LEAKY_SLOPE;

/// `Params` of `leaky_relu_backward.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LeakyParams {
    n: u32,
    row_len: u32,
    slope: f32,
    _pad: u32,
}

/// `Params` of `add_into.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct AddParams {
    n: u32,
    row_len: u32,
    accumulate: u32,
    _pad: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    leaky_params_layout,
    LeakyParams {
        n,
        row_len,
        slope,
        _pad
    }
);
crate::gpu::shader::host_struct::host_struct!(
    add_params_layout,
    AddParams {
        n,
        row_len,
        accumulate,
        _pad
    }
);

/// `dx = dy` where the saved output `y` is positive, `slope · dy` elsewhere, over `n` values.
pub fn leaky_relu_backward(
    ctx: &GpuContext,
    y: Region<'_>,
    dy: Region<'_>,
    dx: Region<'_>,
    n: usize,
) -> Result<Dispatches> {
    for (what, r) in [("leaky_relu output", &y), ("its gradient", &dy), ("dx", &dx)] {
        check_region(what, r, n)?;
    }
    let params = LeakyParams {
        n: count_u32("leaky_relu values", n)?,
        row_len: row_len(n),
        slope: LEAKY_SLOPE as f32,
        _pad: 0,
    };
    let mut out = Dispatches::default();
    let storage = [("y", y), ("dy", dy), ("dx", dx)];
    out.add(
        ctx,
        TrainKernel::LeakyReluBackward,
        &params,
        &storage,
        Workgroups::invocations(n),
    )?;
    Ok(out)
}

/// `dst = src` (or `dst += src` with `accumulate`) over `n` values: the residual add's backward
/// hands `dy` to each summand's gradient this way.
pub fn add_into(
    ctx: &GpuContext,
    src: Region<'_>,
    dst: Region<'_>,
    n: usize,
    accumulate: bool,
) -> Result<Dispatches> {
    check_region("gradient source", &src, n)?;
    check_region("gradient destination", &dst, n)?;
    let params = AddParams {
        n: count_u32("gradient values", n)?,
        row_len: row_len(n),
        accumulate: accumulate.into(),
        _pad: 0,
    };
    let mut out = Dispatches::default();
    let storage = [("src", src), ("dst", dst)];
    out.add(
        ctx,
        TrainKernel::AddInto,
        &params,
        &storage,
        Workgroups::invocations(n),
    )?;
    Ok(out)
}
