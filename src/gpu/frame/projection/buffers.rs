//! The projector's buffers and the binding limits they must fit.

use crate::error::{Error, Result};

use super::Params;
use crate::gpu::device::dispatch::BufferCategory;
use crate::gpu::GpuContext;

/// Sizes of the stage's buffers.
#[derive(Clone, Copy)]
pub(super) struct Sizes {
    /// Points per frame.
    pub(super) cap: u64,
    /// Pixels.
    pub(super) hw: u64,
    /// Input channels (8 or 5).
    pub(super) channels: u64,
}

/// The stage's buffers (the hole filling's are in [`NormalStage`]).
pub(super) struct Buffers {
    pub(super) params: wgpu::Buffer,
    pub(super) tables: wgpu::Buffer,
    pub(super) points: wgpu::Buffer,
    pub(super) rings: wgpu::Buffer,
    pub(super) pixel: wgpu::Buffer,
    pub(super) unproj: wgpu::Buffer,
    pub(super) zdepth: wgpu::Buffer,
    pub(super) zidx: wgpu::Buffer,
    pub(super) range: wgpu::Buffer,
    pub(super) idx: wgpu::Buffer,
    pub(super) input: wgpu::Buffer,
    pub(super) staging: wgpu::Buffer,
}

impl Buffers {
    pub(super) fn new(ctx: &GpuContext, tables: &[u32], base: &Params, n: Sizes) -> Buffers {
        let storage =
            |label: &str, bytes: u64| ctx.storage(label, bytes, BufferCategory::Projector);
        let copy_dst = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let params = ctx.create_buffer_init(
            "projection params",
            bytemuck::bytes_of(base),
            copy_dst,
            BufferCategory::Projector,
        );
        let tables_buf = ctx.create_buffer_init(
            "projection tables",
            bytemuck::cast_slice(tables),
            copy_dst | wgpu::BufferUsages::COPY_SRC,
            BufferCategory::Projector,
        );
        let staging = ctx.create_buffer(
            "projection readback",
            n.cap * 8 + n.hw * 8 + n.channels * n.hw * 4,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            BufferCategory::Staging,
        );
        Buffers {
            params,
            tables: tables_buf,
            points: storage("projection points", n.cap * 16),
            rings: storage("projection rings", n.cap * 4),
            pixel: storage("projection pixel", n.cap * 4),
            unproj: storage("projection unproj_range", n.cap * 4),
            zdepth: storage("projection zbuffer depth", n.hw * 4),
            zidx: storage("projection zbuffer index", n.hw * 4),
            range: storage("projection range", n.hw * 4),
            idx: storage("projection idx", n.hw * 4),
            input: storage("projection input", n.channels * n.hw * 4),
            staging,
        }
    }
}

/// Fails when a buffer of the stage would exceed one storage binding.
pub(super) fn check_bindings(ctx: &GpuContext, n: Sizes) -> Result<()> {
    let max_binding = ctx.limits.max_storage_buffer_binding_size;
    for (what, bytes) in [
        ("input tensor", n.channels * n.hw * 4),
        ("point buffer", n.cap * 16),
    ] {
        if bytes > max_binding {
            return Err(Error::Limit {
                what: format!("GPU projection: the {what}"),
                limit: format!("{max_binding} bytes (the device's storage binding limit)"),
                found: format!("{bytes} bytes"),
            });
        }
    }
    Ok(())
}
