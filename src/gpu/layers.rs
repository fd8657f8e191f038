//! The network's small kernels around the convolutions: packing the planar input into C4HW4, the FID
//! head's upsample-and-add epilogue, and the argmax. Pipelines are made once; each call's bind group
//! and uniform are made at plan time, so a frame only records dispatches.

use wgpu::util::DeviceExt;

use super::conv::Precision;
use super::GpuContext;
use crate::error::Result;

const PACK_SRC: &str = include_str!("../../shaders/pack_input.wgsl");
const FID_SRC: &str = include_str!("../../shaders/fid_upsample_add.wgsl");
const ARGMAX_SRC: &str = include_str!("../../shaders/argmax.wgsl");
const COPY_ROWS_SRC: &str = include_str!("../../shaders/copy_rows.wgsl");
const ALIAS_F32: &str = "alias ActVec = vec4<f32>;";

/// (name, WGSL) of the four kernels for `precision`, for offline validation.
pub fn shader_sources(precision: Precision) -> Vec<(&'static str, String)> {
    vec![
        ("pack_input", with_precision(PACK_SRC, precision)),
        ("fid_upsample_add", with_precision(FID_SRC, precision)),
        ("argmax", with_precision(ARGMAX_SRC, precision)),
        ("copy_rows", with_precision(COPY_ROWS_SRC, precision)),
    ]
}

/// `src` with its activation type set for `precision` (the f16 variant enables `f16`).
pub fn with_precision(src: &str, precision: Precision) -> String {
    match precision {
        Precision::F32 => src.to_string(),
        Precision::F16 => format!(
            "enable f16;\n{}",
            src.replace(ALIAS_F32, "alias ActVec = vec4<f16>;")
        ),
    }
}

/// Workgroups of 256 for `n` invocations as a 2-D grid within 65535 per dimension; returns the grid
/// and the row length (invocations per grid row) the shaders use to linearise.
pub fn grid_for(n: usize) -> ([u32; 3], u32) {
    let groups = n.div_ceil(256).max(1);
    let gx = groups.min(32768);
    let gy = groups.div_ceil(gx);
    ([gx as u32, gy as u32, 1], (gx * 256) as u32)
}

/// One prepared dispatch of one of these kernels.
#[derive(Debug)]
pub struct LayerCall {
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    workgroups: [u32; 3],
}

impl LayerCall {
    /// Records the dispatch.
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.dispatch_workgroups(self.workgroups[0], self.workgroups[1], self.workgroups[2]);
    }
}

/// The four pipelines for one precision.
#[derive(Debug)]
pub struct LayerPipelines {
    pack: wgpu::ComputePipeline,
    fid: wgpu::ComputePipeline,
    argmax: wgpu::ComputePipeline,
    copy_rows: wgpu::ComputePipeline,
}

/// One side of [`LayerPipelines::copy_rows`]: a C4HW4 buffer, the channel block where the copied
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

/// CPU twin of `copy_rows.wgsl` on planar `[C][H][W]` tensors: rows `src_row0..+rows` of channels
/// `c0..c0+n` of `src` (`src_h` rows) into rows `dst_row0..` of channels `d0..` of `dst` (`dst_h` rows).
#[allow(clippy::too_many_arguments)]
pub fn copy_rows_cpu(
    src: &[f32],
    src_h: usize,
    src_row0: usize,
    c0: usize,
    dst: &mut [f32],
    dst_h: usize,
    dst_row0: usize,
    d0: usize,
    n: usize,
    rows: usize,
    w: usize,
) {
    for c in 0..n {
        for y in 0..rows {
            let s = ((c0 + c) * src_h + src_row0 + y) * w;
            let d = ((d0 + c) * dst_h + dst_row0 + y) * w;
            dst[d..d + w].copy_from_slice(&src[s..s + w]);
        }
    }
}

/// A coarse source of [`LayerPipelines::fid_upsample_add`]: its buffer (same channel blocks as the
/// accumulator chunk) and size.
pub struct FidSource<'a> {
    /// C4HW4 partial sum at the coarse resolution.
    pub buffer: &'a wgpu::Buffer,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
}

fn uniform(ctx: &GpuContext, words: &[u32]) -> wgpu::Buffer {
    ctx.device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("fidnet layer params"),
            contents: bytemuck::cast_slice(words),
            usage: wgpu::BufferUsages::UNIFORM,
        })
}

impl LayerPipelines {
    /// Compiles the four kernels for `precision`.
    pub fn new(ctx: &GpuContext, precision: Precision) -> Result<LayerPipelines> {
        let make = |name: &str, src: &str| {
            let m = ctx.shader(name, &with_precision(src, precision));
            ctx.pipeline(name, &m, "main", &[])
        };
        Ok(LayerPipelines {
            pack: make("pack_input", PACK_SRC),
            fid: make("fid_upsample_add", FID_SRC),
            argmax: make("argmax", ARGMAX_SRC),
            copy_rows: make("copy_rows", COPY_ROWS_SRC),
        })
    }

    /// Planar `[channels][h·w]` f32 → C4HW4 blocks `[0, ⌈channels/4⌉)` of `blocked`.
    pub fn pack_input(
        &self,
        ctx: &GpuContext,
        planar: &wgpu::Buffer,
        blocked: &wgpu::Buffer,
        channels: usize,
        hw: usize,
    ) -> LayerCall {
        let blocks = channels.div_ceil(4);
        let (workgroups, row_len) = grid_for(hw * blocks);
        let u = uniform(ctx, &[hw as u32, channels as u32, blocks as u32, row_len]);
        LayerCall {
            bind_group: ctx.bind_buffers("fidnet pack", &self.pack, &[&u, planar, blocked]),
            pipeline: self.pack.clone(),
            workgroups,
        }
    }

    /// `acc ← act(acc + bias + Σ up(src))` over one chunk of `blocks` channel blocks starting at global
    /// block `block0`; the accumulator holds rows `row0 .. row0 + out_h` of a `full_h × out_w` image.
    /// At most three sources.
    #[allow(clippy::too_many_arguments)]
    pub fn fid_upsample_add(
        &self,
        ctx: &GpuContext,
        acc: &wgpu::Buffer,
        bias: &wgpu::Buffer,
        sources: &[FidSource<'_>],
        out_h: usize,
        out_w: usize,
        blocks: usize,
        block0: usize,
        add_bias: bool,
        leaky: bool,
        full_h: usize,
        row0: usize,
    ) -> LayerCall {
        assert!(sources.len() <= 3, "at most three coarse sources");
        let hw = out_h * out_w;
        let (workgroups, row_len) = grid_for(hw * blocks);
        let flags = add_bias as u32 | (leaky as u32) << 1;
        let mut words = vec![
            out_h as u32,
            out_w as u32,
            blocks as u32,
            block0 as u32,
            sources.len() as u32,
            flags,
            row_len,
            row0 as u32,
        ];
        let scale = |i: usize, o: usize| {
            if o > 1 && i > 1 {
                (i - 1) as f32 / (o - 1) as f32
            } else {
                0.0
            }
        };
        for k in 0..3 {
            match sources.get(k) {
                Some(s) => words.extend_from_slice(&[
                    s.h as u32,
                    s.w as u32,
                    scale(s.h, full_h).to_bits(),
                    scale(s.w, out_w).to_bits(),
                ]),
                None => words.extend_from_slice(&[1, 1, 0, 0]),
            }
        }
        let u = uniform(ctx, &words);
        // Unused source slots are bound to the accumulator's bias buffer (never read: n_sources).
        let s = |k: usize| sources.get(k).map(|s| s.buffer).unwrap_or(bias);
        LayerCall {
            bind_group: ctx.bind_buffers(
                "fidnet fid",
                &self.fid,
                &[&u, acc, bias, s(0), s(1), s(2)],
            ),
            pipeline: self.fid.clone(),
            workgroups,
        }
    }

    /// Copies `rows` rows × `blocks` channel blocks of width `w` from `src` to `dst`.
    pub fn copy_rows(
        &self,
        ctx: &GpuContext,
        src: RowWindow<'_>,
        dst: RowWindow<'_>,
        blocks: usize,
        rows: usize,
        w: usize,
    ) -> LayerCall {
        let (workgroups, row_len) = grid_for(rows * w * blocks);
        let u = uniform(
            ctx,
            &[
                w as u32,
                rows as u32,
                blocks as u32,
                row_len,
                src.block0 as u32,
                src.height as u32,
                src.row0 as u32,
                dst.block0 as u32,
                dst.height as u32,
                dst.row0 as u32,
                0,
                0,
            ],
        );
        LayerCall {
            bind_group: ctx.bind_buffers(
                "fidnet copy_rows",
                &self.copy_rows,
                &[&u, src.buffer, dst.buffer],
            ),
            pipeline: self.copy_rows.clone(),
            workgroups,
        }
    }

    /// Per-pixel argmax of a C4HW4 logits buffer into u32 labels.
    pub fn argmax(
        &self,
        ctx: &GpuContext,
        logits: &wgpu::Buffer,
        labels: &wgpu::Buffer,
        classes: usize,
        hw: usize,
    ) -> LayerCall {
        let (workgroups, row_len) = grid_for(hw);
        let u = uniform(ctx, &[hw as u32, classes as u32, row_len, 0]);
        LayerCall {
            bind_group: ctx.bind_buffers("fidnet argmax", &self.argmax, &[&u, logits, labels]),
            pipeline: self.argmax.clone(),
            workgroups,
        }
    }
}
