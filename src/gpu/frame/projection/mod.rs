//! GPU twin of the projection stage: [`crate::stages::projection::project`] and [`crate::stages::projection::build_input`]
//! as WGSL compute passes (`shaders/project_points.wgsl` … `shaders/normals.wgsl`).
//!
//! Parity with the CPU reference is exact except for the normal channels: pixels, depths, the z-buffer,
//! channels 0–4, the hole-filling labels and distances, the nearest fill and the blur are bit-identical; the
//! normals are computed in f32 (WGSL has no f64) and agree with the f64 reference to a few 1e-7. This rests
//! on three things:
//!
//! * every rounded f32 operation goes through an opaque identity (`shaders/exact_f32.wgsl`) so that no
//!   driver can fuse or reassociate it (lavapipe does, without it); division and sqrt are corrected to the
//!   correctly rounded result, and the blur's fused multiply-adds are emulated exactly;
//! * the pixel of a point is read from step tables that this module builds on the CPU by bisection over the
//!   reference's own f32 formulas (column from the yaw, row from z / depth, including its `asinf`), so the
//!   GPU never evaluates `asin` or a `floor` near a pixel border itself;
//! * the yaw is computed with glibc's variant of the fdlibm `atan2f` (the 11-term `atanf` polynomial),
//!   which Rust's `f32::atan2` calls on Linux; it was checked bit for bit against glibc 2.36 on 20 M random
//!   arguments and on every point of the bundled scans. Under a libm with another `atan2f` (musl and the
//!   BSDs use a 5-term polynomial, newer glibc releases correctly rounded code) the CPU yaw can differ by
//!   an ulp (16 % of the sample frame's yaws differ between glibc 2.36 and a correctly rounded atan2f),
//!   which can move a rare point to the neighbouring column (none of the sample frame's points, in that
//!   comparison). WGSL's own `atan2` on lavapipe moves 48 of its 124,668 points.
//!
//! Not covered: subnormal coordinates that reach the arithmetic (a driver may flush them to zero).
//!
//! Usage: create one [`GpuProjector`] per sensor (all buffers and pipelines are made there), then either
//! [`GpuProjector::encode`] the passes into an application's command encoder and use the buffers it
//! exposes, or call [`GpuProjector::run`] for a scan in CPU memory.

use std::sync::Mutex;

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::sensor::{ProjectionChoice, RowMode, Sensor};

use crate::gpu::device::dispatch::{FrameListing, FrameStep, FrameValue, Prepared, Workgroups};
use crate::gpu::device::player::{FrameInputs, FrameSources, FrameStage, PassTimestamps};
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::GpuContext;

mod buffers;
mod fill;
mod readback;
mod tables;

use buffers::{check_bindings, Buffers, Sizes};
use fill::{prepare, NormalStage};
pub use readback::{GpuFillDebug, GpuProjectionOutput};
pub use tables::column_of_yaw;
use tables::{StepTable, Tables};

/// One kernel of this stage, ready to compile.
#[derive(Clone, Debug)]
pub struct KernelSource {
    /// Kernel name (also the pipeline label).
    pub name: &'static str,
    /// Complete WGSL: the kernel file prefixed with `shaders/projection_params.wgsl` and, where it needs
    /// exact arithmetic, `shaders/exact_f32.wgsl`. The entry point is `main`.
    pub wgsl: String,
    /// Override constants the pipeline is created with.
    pub constants: Vec<(&'static str, f64)>,
}

/// The kernels of this stage, in dispatch order. Exposed so that tests can validate every specialisation
/// offline with naga.
pub fn shader_sources() -> Vec<KernelSource> {
    Kernel::projection()
        .into_iter()
        .map(|k| KernelSource {
            name: k.name(),
            wgsl: k.source(),
            constants: k.constants(),
        })
        .collect()
}

/// The parameter block of `shaders/projection_params.wgsl` (same field order and size).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Params {
    height: u32,
    width: u32,
    n_points: u32,
    row_mode: u32,
    ring0_top: u32,
    remission_scale: f32,
    zero: u32,
    n_pixels: u32,
    col_off: u32,
    col_count: u32,
    col_base: u32,
    theta_off: u32,
    row_off: u32,
    row_count: u32,
    row_base: u32,
    phi_off: u32,
    k_phi: f32,
    k_theta: f32,
    pad0: u32,
    pad1: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    params_layout,
    Params {
        height,
        width,
        n_points,
        row_mode,
        ring0_top,
        remission_scale,
        zero,
        n_pixels,
        col_off,
        col_count,
        col_base,
        theta_off,
        row_off,
        row_count,
        row_base,
        phi_off,
        k_phi,
        k_theta,
        pad0,
        pad1
    }
);

/// How the rows of one frame are chosen on the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum GpuRows {
    Spherical,
    BeamTable,
    Ring,
}

/// Bind groups that reference the caller's point (and ring) buffers, kept until those change.
struct FrameBindings {
    points: wgpu::Buffer,
    rings: Option<wgpu::Buffer>,
    project: Prepared,
    gather: Prepared,
}

/// The projection stage on the GPU for one sensor: spherical/ring/beam-table projection with a z-buffer,
/// the input channels, OpenCV-exact hole filling, the 7×7 blur and the normals.
pub struct GpuProjector {
    ctx: GpuContext,
    sensor: Sensor,
    height: u32,
    width: u32,
    capacity: u32,
    with_normals: bool,
    base_params: Params,
    spherical_rows: StepTable,
    beam_rows: Option<StepTable>,
    b: Buffers,
    resolve: Prepared,
    stage: Option<NormalStage>,
    frame: Mutex<Option<FrameBindings>>,
    run_lock: Mutex<()>,
}

impl GpuProjector {
    /// Builds the projector for `sensor` with room for `capacity` points per frame: uploads the step and
    /// angle tables and creates every buffer, pipeline and fixed bind group. `with_normals` selects the
    /// 8-channel input (hole filling, blur and normals) or the 5-channel one.
    pub fn new(
        ctx: &GpuContext,
        sensor: &Sensor,
        capacity: u32,
        with_normals: bool,
    ) -> Result<GpuProjector> {
        sensor.validate()?;
        let ctx = &ctx.with_registry();
        let (h, w) = (sensor.height, sensor.width);
        let sizes = Sizes {
            cap: capacity.max(1) as u64,
            hw: h as u64 * w as u64,
            channels: if with_normals { 8 } else { 5 },
        };
        check_bindings(ctx, sizes)?;
        let tables = Tables::build(sensor);
        let base_params = tables.base_params(sensor);
        let b = Buffers::new(ctx, &tables.words, &base_params, sizes);
        let resolve = prepare(
            ctx,
            Kernel::ZbufferResolve,
            &[
                ("params", &b.params),
                ("pixel", &b.pixel),
                ("unproj", &b.unproj),
                ("zdepth", &b.zdepth),
                ("zidx", &b.zidx),
            ],
            Workgroups::per_point(),
        )?;
        let stage = match with_normals {
            true => Some(NormalStage::new(ctx, &b, h, sizes.hw)?),
            false => None,
        };
        Ok(GpuProjector {
            ctx: ctx.clone(),
            sensor: sensor.clone(),
            height: h,
            width: w,
            capacity: sizes.cap as u32,
            with_normals,
            base_params,
            spherical_rows: tables.spherical_rows,
            beam_rows: tables.beam_rows,
            resolve,
            b,
            stage,
            frame: Mutex::new(None),
            run_lock: Mutex::new(()),
        })
    }

    /// Image rows.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Image columns.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Points per frame the buffers hold.
    pub fn capacity(&self) -> u32 {
        self.capacity
    }
    /// Channels of the input tensor (8 with normals, 5 without).
    pub fn channels(&self) -> usize {
        if self.with_normals {
            8
        } else {
            5
        }
    }
    /// The input tensor, planar f32 `[C][H][W]` in the reference's channel order.
    pub fn input_buffer(&self) -> &wgpu::Buffer {
        &self.b.input
    }
    /// Per point (first `n_points` entries valid): `py·W + px` as u32, `u32::MAX` = not projected.
    pub fn pixel_buffer(&self) -> &wgpu::Buffer {
        &self.b.pixel
    }
    /// Per point: depth as f32, 0 for points left out.
    pub fn unproj_range_buffer(&self) -> &wgpu::Buffer {
        &self.b.unproj
    }
    /// The range image (f32, −1 where empty).
    pub fn range_buffer(&self) -> &wgpu::Buffer {
        &self.b.range
    }
    /// The index image (i32, −1 where empty).
    pub fn idx_buffer(&self) -> &wgpu::Buffer {
        &self.b.idx
    }
    /// The hole-filling labels (u32 per pixel), when built with normals.
    pub fn labels_buffer(&self) -> Option<&wgpu::Buffer> {
        self.stage.as_ref().map(|s| &s.f.labels)
    }
    /// The projector's own point buffer (`capacity` × `vec4<f32>`), which [`GpuProjector::run`] fills; an
    /// application may write its points here and pass it to [`GpuProjector::encode`].
    pub fn points_buffer(&self) -> &wgpu::Buffer {
        &self.b.points
    }
    /// The projector's own ring buffer (`capacity` × u32), the counterpart of [`GpuProjector::points_buffer`].
    pub fn rings_buffer(&self) -> &wgpu::Buffer {
        &self.b.rings
    }

    /// Row mode of a frame, following [`crate::stages::projection::RowSource::resolve`] with "rings available" = `has_rings`.
    fn rows_for(&self, has_rings: bool) -> Result<GpuRows> {
        let table = || match self.sensor.rows {
            RowMode::BeamTable(_) => GpuRows::BeamTable,
            _ => GpuRows::Spherical,
        };
        match self.sensor.projection {
            ProjectionChoice::Spherical => Ok(GpuRows::Spherical),
            ProjectionChoice::Ring if !has_rings => Err(Error::InvalidSetting(
                "--projection ring needs ring indices (pass a ring buffer)".into(),
            )),
            ProjectionChoice::Ring => Ok(GpuRows::Ring),
            ProjectionChoice::Auto if has_rings => Ok(GpuRows::Ring),
            ProjectionChoice::Auto => Ok(table()),
        }
    }

    /// Records the whole stage into `encoder`: clears the z-buffer, projects `n_points` points of
    /// `points` (`vec4<f32>` x, y, z, intensity; `rings`: one u32 per point, when the sensor takes rows from
    /// rings), and writes the buffers this projector exposes. It plays the stage's
    /// [`FrameStage::frame_steps`].
    ///
    /// The row mode follows [`crate::stages::projection::RowSource::resolve`]: ring rows when `rings` is given (unless the sensor
    /// forces spherical rows), else the sensor's beam table or the spherical formula. The point count is
    /// uploaded with `Queue::write_buffer`, which takes effect at the next submit, so encode one frame per
    /// submission. Both buffers need `STORAGE` usage and at least `n_points` entries; only the first
    /// `n_points` entries of them and of the per-point outputs are touched. The bind groups for
    /// `points`/`rings` are cached (holding a handle to them) until other buffers are passed.
    ///
    /// Fails when `n_points` exceeds the capacity, a buffer is too small, or the sensor requires ring rows
    /// (`ProjectionChoice::Ring`) and `rings` is `None`.
    pub fn encode(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        points: &wgpu::Buffer,
        rings: Option<&wgpu::Buffer>,
        n_points: u32,
    ) -> Result<()> {
        self.play(encoder, points, rings, n_points, None)
    }

    /// [`GpuProjector::encode`] with pass timestamps written into `query_set` at `base ..= base + 3`:
    /// begin/end of the projection pass, then begin/end of the fill + normals pass (benchmarks).
    pub fn encode_timed(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        points: &wgpu::Buffer,
        rings: Option<&wgpu::Buffer>,
        n_points: u32,
        query_set: &wgpu::QuerySet,
        base: u32,
    ) -> Result<()> {
        let set = PassTimestamps {
            set: query_set,
            base,
        };
        self.play(encoder, points, rings, n_points, Some(set))
    }

    fn play(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        points: &wgpu::Buffer,
        rings: Option<&wgpu::Buffer>,
        n_points: u32,
        timestamps: Option<PassTimestamps<'_>>,
    ) -> Result<()> {
        self.check_frame(points, rings, n_points)?;
        let sources = FrameSources {
            points: Some(points),
            rings,
        };
        let inputs = FrameInputs {
            n_points,
            timestamps,
            ..FrameInputs::default()
        };
        FrameListing::of_stage(&self.ctx, self, &sources)?.record(&self.ctx, encoder, &inputs)
    }

    /// The prepared dispatches that read `sources` (made when they change, then kept).
    fn frame_bindings_for(
        &self,
        sources: &FrameSources<'_>,
        rows: GpuRows,
    ) -> Result<(Prepared, Prepared)> {
        let points = sources.points.unwrap_or(&self.b.points);
        let rings = sources.rings.filter(|_| rows == GpuRows::Ring);
        let mut frame = self.frame.lock().unwrap_or_else(|p| p.into_inner());
        let stale = frame
            .as_ref()
            .is_none_or(|f| &f.points != points || f.rings.as_ref() != rings);
        if stale {
            *frame = Some(self.frame_bindings(points, rings)?);
        }
        let fb = frame
            .as_ref()
            .ok_or_else(|| Error::Internal("frame bindings just made".into()))?;
        Ok((fb.project.clone(), fb.gather.clone()))
    }

    /// Fails when `n_points` exceeds the capacity or a buffer is too small for them.
    fn check_frame(
        &self,
        points: &wgpu::Buffer,
        rings: Option<&wgpu::Buffer>,
        n_points: u32,
    ) -> Result<()> {
        if n_points > self.capacity {
            return Err(Error::Limit {
                what: "points of a frame".into(),
                limit: format!("the GPU projector's capacity of {}", self.capacity),
                found: n_points.to_string(),
            });
        }
        let n = n_points as u64;
        if points.size() < n * 16 {
            return Err(Error::shape(
                "point buffer (bytes)",
                format!("≥ {}", n * 16),
                points.size(),
            ));
        }
        if let Some(r) = rings.filter(|r| r.size() < n * 4) {
            return Err(Error::shape(
                "ring buffer (bytes)",
                format!("≥ {}", n * 4),
                r.size(),
            ));
        }
        Ok(())
    }

    /// The parameters of a frame of `n_points` with row mode `rows`.
    fn frame_params(&self, rows: GpuRows, n_points: u32) -> Params {
        let table = match rows {
            GpuRows::BeamTable => self.beam_rows.unwrap_or(self.spherical_rows),
            _ => self.spherical_rows,
        };
        Params {
            n_points,
            row_mode: (rows == GpuRows::Ring) as u32,
            row_off: table.off,
            row_count: table.count,
            row_base: table.base,
            ..self.base_params
        }
    }

    /// The bind groups of the kernels that read the caller's points (and rings).
    fn frame_bindings(
        &self,
        points: &wgpu::Buffer,
        rings: Option<&wgpu::Buffer>,
    ) -> Result<FrameBindings> {
        let (ctx, b) = (&self.ctx, &self.b);
        let rings_or_dummy = rings.unwrap_or(&b.rings);
        Ok(FrameBindings {
            points: points.clone(),
            rings: rings.cloned(),
            project: prepare(
                ctx,
                Kernel::ProjectPoints,
                &[
                    ("params", &b.params),
                    ("points", points),
                    ("rings", rings_or_dummy),
                    ("tables", &b.tables),
                    ("pixel", &b.pixel),
                    ("unproj", &b.unproj),
                    ("zdepth", &b.zdepth),
                ],
                Workgroups::per_point(),
            )?,
            gather: prepare(
                ctx,
                Kernel::GatherPixels,
                &[
                    ("params", &b.params),
                    ("points", points),
                    ("unproj", &b.unproj),
                    ("zidx", &b.zidx),
                    ("range_img", &b.range),
                    ("idx_img", &b.idx),
                    ("input", &b.input),
                ],
                Workgroups::invocations((self.height * self.width) as usize),
            )?,
        })
    }
}

/// A queue write of `value` at the start of one of the stage's own buffers.
fn own_write(ctx: &GpuContext, buffer: &wgpu::Buffer, value: FrameValue) -> FrameStep {
    FrameStep::Write {
        buffer: ctx.buffer_id(buffer),
        label: ctx.buffer_label(buffer),
        offset: 0,
        value,
    }
}

impl FrameStage for GpuProjector {
    /// The parameter block (with the point count as a symbol), the z-buffer clears, then the
    /// projection pass and the fill + normals pass, reading `sources`' points (the projector's own
    /// when `None`) and rings (the row mode follows [`crate::stages::projection::RowSource::resolve`] with "rings available" =
    /// `sources.rings.is_some()`).
    fn frame_steps(&self, sources: &FrameSources<'_>) -> Result<Vec<FrameStep>> {
        let rows = self.rows_for(sources.rings.is_some())?;
        let (project, gather) = self.frame_bindings_for(sources, rows)?;
        let params = &self.b.params;
        let id = |b: &wgpu::Buffer| self.ctx.buffer_id(b);
        let clear = |b: &wgpu::Buffer, label: &str| FrameStep::Clear {
            buffer: id(b),
            label: label.into(),
            offset: 0,
            size: None,
        };
        let mut fill = vec![];
        if let Some(st) = &self.stage {
            fill.extend(st.passes.iter().cloned());
            fill.push(st.normals.clone());
        }
        Ok(vec![
            FrameStep::Write {
                buffer: id(params),
                label: "projection params".into(),
                offset: 0,
                value: FrameValue::Bytes(bytemuck::bytes_of(&self.frame_params(rows, 0)).to_vec()),
            },
            FrameStep::Write {
                buffer: id(params),
                label: "projection params".into(),
                offset: std::mem::offset_of!(Params, n_points) as u64,
                value: FrameValue::PointCount,
            },
            clear(&self.b.zdepth, "projection zbuffer depth"),
            clear(&self.b.zidx, "projection zbuffer index"),
            FrameStep::Pass {
                label: "fidnet projection".into(),
                dispatches: vec![project, self.resolve.clone(), gather],
            },
            FrameStep::Pass {
                label: "fidnet fill + normals".into(),
                dispatches: fill,
            },
        ])
    }
}
