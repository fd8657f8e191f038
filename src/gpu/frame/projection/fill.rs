//! The hole filling (OpenCV-exact nearest fill: seeds, rows, table, lookup), the 7×7 blur and the
//! normals: their buffers and prepared dispatches.

use crate::error::Result;

use super::buffers::Buffers;
use crate::gpu::device::dispatch::{BufferCategory, Prepared, Workgroups};
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::{GpuContext, Region};

/// Buffers, pipelines and bind groups of the hole filling, blur and normals (absent without normals).
pub(super) struct NormalStage {
    pub(super) f: FillBuffers,
    pub(super) passes: Vec<Prepared>,
    pub(super) normals: Prepared,
}

/// The hole filling's and the blur's buffers.
pub(super) struct FillBuffers {
    pub(super) dist: wgpu::Buffer,
    pub(super) labels: wgpu::Buffer,
    pub(super) vrank: wgpu::Buffer,
    pub(super) row_totals: wgpu::Buffer,
    pub(super) row_offsets: wgpu::Buffer,
    pub(super) dtable: wgpu::Buffer,
    pub(super) nearest: wgpu::Buffer,
    pub(super) blur_tmp: wgpu::Buffer,
    pub(super) blurred: wgpu::Buffer,
}

impl FillBuffers {
    pub(super) fn new(ctx: &GpuContext, h: u32, hw: u64) -> FillBuffers {
        let storage =
            |label: &str, bytes: u64| ctx.storage(label, bytes, BufferCategory::Projector);
        FillBuffers {
            dist: storage("fill dist", hw * 4),
            labels: storage("fill labels", hw * 4),
            vrank: storage("fill valid rank", hw * 4),
            row_totals: storage("fill row totals", h as u64 * 8),
            row_offsets: storage("fill row offsets", (h as u64 + 1) * 8),
            dtable: storage("fill depth table", hw * 4),
            nearest: storage("fill nearest", hw * 4),
            blur_tmp: storage("blur rows", hw * 4),
            blurred: storage("blur", hw * 4),
        }
    }
}

/// `kernel` with each buffer bound whole at the binding of that name.
pub(super) fn prepare(
    ctx: &GpuContext,
    kernel: Kernel,
    buffers: &[(&'static str, &wgpu::Buffer)],
    workgroups: Workgroups,
) -> Result<Prepared> {
    let named: Vec<(&'static str, Region<'_>)> = buffers
        .iter()
        .map(|&(n, b)| (n, Region::whole(b)))
        .collect();
    ctx.prepare(kernel, &named, workgroups)
}

impl NormalStage {
    /// The hole filling (seeds, rows, table, lookup), the 7×7 blur and the normals on `b`.
    pub(super) fn new(ctx: &GpuContext, b: &Buffers, h: u32, hw: u64) -> Result<NormalStage> {
        let f = FillBuffers::new(ctx, h, hw);
        let px = Workgroups::invocations(hw as usize);
        let passes = Self::fill_passes(ctx, b, &f, h, px)?;
        let normals = prepare(
            ctx,
            Kernel::Normals,
            &[
                ("params", &b.params),
                ("range_img", &b.range),
                ("idx_img", &b.idx),
                ("blurred", &f.blurred),
                ("tables", &b.tables),
                ("input", &b.input),
            ],
            px,
        )?;
        Ok(NormalStage { f, passes, normals })
    }

    /// Seeds, rows, table and lookup of the hole filling, then the two blur passes.
    pub(super) fn fill_passes(
        ctx: &GpuContext,
        b: &Buffers,
        f: &FillBuffers,
        h: u32,
        px: Workgroups,
    ) -> Result<Vec<Prepared>> {
        let d = |k: Kernel, bufs: &[(&'static str, &wgpu::Buffer)], g: Workgroups| {
            prepare(ctx, k, bufs, g)
        };
        let p = ("params", &b.params);
        Ok(vec![
            d(
                Kernel::FillSeeds,
                &[
                    p,
                    ("range_img", &b.range),
                    ("dist", &f.dist),
                    ("labels", &f.labels),
                    ("vrank", &f.vrank),
                    ("row_totals", &f.row_totals),
                ],
                Workgroups::Fixed([h, 1, 1]),
            )?,
            d(
                Kernel::FillRows,
                &[
                    p,
                    ("row_totals", &f.row_totals),
                    ("row_offsets", &f.row_offsets),
                    ("dist", &f.dist),
                    ("labels", &f.labels),
                ],
                Workgroups::Fixed([1, 1, 1]),
            )?,
            d(
                Kernel::FillTable,
                &[
                    p,
                    ("range_img", &b.range),
                    ("vrank", &f.vrank),
                    ("row_offsets", &f.row_offsets),
                    ("dtable", &f.dtable),
                ],
                px,
            )?,
            d(
                Kernel::FillLookup,
                &[
                    p,
                    ("labels", &f.labels),
                    ("row_offsets", &f.row_offsets),
                    ("dtable", &f.dtable),
                    ("nearest", &f.nearest),
                ],
                px,
            )?,
            d(
                Kernel::Blur7Rows,
                &[p, ("src", &f.nearest), ("dst", &f.blur_tmp)],
                px,
            )?,
            d(
                Kernel::Blur7Cols,
                &[p, ("src", &f.blur_tmp), ("dst", &f.blurred)],
                px,
            )?,
        ])
    }
}
