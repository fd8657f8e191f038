//! AdamW and SGD in place on a flat f32 weight buffer (`adamw.wgsl`, `sgd.wgsl`): the step's
//! scalars are worked out here in f64 and rounded to f32, as PyTorch (and `crate::train::optim`)
//! does with Python floats; the kernels do the per-value arithmetic in the CPU twin's order.

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::{BufferCategory, Workgroups};
use crate::gpu::train::dispatches::{check_region, count_u32, row_len, Dispatches};
use crate::gpu::train::kernels::{
    TrainKernel, SGD_FLAG_FIRST, SGD_FLAG_MOMENTUM, SGD_FLAG_NESTEROV,
};
use crate::gpu::{GpuContext, Region};
use crate::train::optim::{AdamW, Sgd};

/// `Params` of `adamw.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct AdamWParams {
    n: u32,
    row_len: u32,
    decay: f32,
    w1: f32,
    w2: f32,
    beta2: f32,
    step_size: f32,
    correction2_sqrt: f32,
    eps: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

/// `Params` of `sgd.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SgdParams {
    n: u32,
    row_len: u32,
    flags: u32,
    _pad: u32,
    lr: f32,
    weight_decay: f32,
    momentum: f32,
    keep: f32,
}

crate::gpu::shader::host_struct::host_struct!(
    adamw_params_layout,
    AdamWParams {
        n,
        row_len,
        decay,
        w1,
        w2,
        beta2,
        step_size,
        correction2_sqrt,
        eps,
        _pad0,
        _pad1,
        _pad2
    }
);
crate::gpu::shader::host_struct::host_struct!(
    sgd_params_layout,
    SgdParams {
        n,
        row_len,
        flags,
        _pad,
        lr,
        weight_decay,
        momentum,
        keep
    }
);

/// One parameter tensor's buffers for AdamW: the weights, their gradient and the two moments.
#[derive(Clone, Copy)]
pub struct AdamBuffers<'a> {
    /// The weights, updated in place.
    pub param: Region<'a>,
    /// Their gradient.
    pub grad: Region<'a>,
    /// The first moment, updated in place.
    pub exp_avg: Region<'a>,
    /// The second moment, updated in place.
    pub exp_avg_sq: Region<'a>,
}

/// AdamW's step number `step` (1 for the first) of `n` weights.
pub fn adamw(
    ctx: &GpuContext,
    opt: &AdamW,
    step: u64,
    buffers: AdamBuffers<'_>,
    n: usize,
) -> Result<Dispatches> {
    let b = buffers;
    for (what, r) in [
        ("weights", &b.param),
        ("gradient", &b.grad),
        ("AdamW first moment", &b.exp_avg),
        ("AdamW second moment", &b.exp_avg_sq),
    ] {
        check_region(what, r, n)?;
    }
    let t = step.max(1) as f64;
    let params = AdamWParams {
        n: count_u32("weights", n)?,
        row_len: row_len(n),
        decay: (1.0 - opt.lr * opt.weight_decay) as f32,
        w1: (1.0 - opt.beta1) as f32,
        w2: (1.0 - opt.beta2) as f32,
        beta2: opt.beta2 as f32,
        step_size: (opt.lr / (1.0 - opt.beta1.powf(t))) as f32,
        correction2_sqrt: (1.0 - opt.beta2.powf(t)).sqrt() as f32,
        eps: opt.eps as f32,
        _pad0: 0,
        _pad1: 0,
        _pad2: 0,
    };
    let storage = [
        ("grad", b.grad),
        ("param", b.param),
        ("exp_avg", b.exp_avg),
        ("exp_avg_sq", b.exp_avg_sq),
    ];
    let mut out = Dispatches::default();
    let grid = Workgroups::invocations(n);
    out.add(ctx, TrainKernel::AdamW, &params, &storage, grid)?;
    Ok(out)
}

/// One SGD step of `n` weights; `momentum_buffer` is required when `opt` has momentum, and
/// `first` says it starts as this step's gradient (PyTorch's empty buffer).
pub fn sgd(
    ctx: &GpuContext,
    opt: &Sgd,
    param: Region<'_>,
    grad: Region<'_>,
    momentum_buffer: Option<(Region<'_>, bool)>,
    n: usize,
) -> Result<Dispatches> {
    check_region("weights", &param, n)?;
    check_region("gradient", &grad, n)?;
    let mut out = Dispatches::default();
    let flags = sgd_flags(opt, momentum_buffer.map(|m| m.1))?;
    let placeholder;
    let buffer = match momentum_buffer {
        Some((region, _)) => {
            check_region("SGD momentum buffer", &region, n)?;
            region
        }
        None => {
            placeholder = ctx.storage("fidnet sgd no momentum", 4, BufferCategory::Scratch);
            Region::whole(&placeholder)
        }
    };
    let params = SgdParams {
        n: count_u32("weights", n)?,
        row_len: row_len(n),
        flags,
        _pad: 0,
        lr: opt.lr as f32,
        weight_decay: opt.weight_decay as f32,
        momentum: opt.momentum as f32,
        keep: (1.0 - opt.dampening) as f32,
    };
    let storage = [("grad", grad), ("param", param), ("momentum_buffer", buffer)];
    let grid = Workgroups::invocations(n);
    out.add(ctx, TrainKernel::Sgd, &params, &storage, grid)?;
    if momentum_buffer.is_none() {
        out.hold(buffer.buffer.clone());
    }
    Ok(out)
}

/// The kernel's flags for `opt`, refusing what `torch.optim.SGD` refuses; `first` is whether the
/// momentum buffer starts now (`None`: no buffer given).
fn sgd_flags(opt: &Sgd, first: Option<bool>) -> Result<u32> {
    opt.check()?;
    if opt.momentum == 0.0 {
        return Ok(0);
    }
    let Some(first) = first else {
        return Err(Error::InvalidSetting(
            "SGD with momentum needs a momentum buffer on the GPU".into(),
        ));
    };
    let mut flags = SGD_FLAG_MOMENTUM;
    if first {
        flags |= SGD_FLAG_FIRST;
    }
    if opt.nesterov {
        flags |= SGD_FLAG_NESTEROV;
    }
    Ok(flags)
}
