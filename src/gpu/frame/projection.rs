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
use crate::io::scan::Scan;
use crate::sensor::{ProjectionChoice, RowMode, Sensor};
use crate::stages::projection::{
    beam_table_row, pixel_angles, spherical_row, InputTensor, ProjectionStats, RowSource,
    NOT_PROJECTED,
};

use crate::gpu::device::dispatch::{
    BufferCategory, FrameListing, FrameStep, FrameValue, Prepared, Workgroups,
};
use crate::gpu::device::player::{FrameInputs, FrameSources, FrameStage, PassTimestamps};
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::{GpuContext, Region};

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

/// Where a step table lies in the `tables` buffer.
#[derive(Clone, Copy, Debug)]
struct StepTable {
    off: u32,
    count: u32,
    base: u32,
}

/// How the rows of one frame are chosen on the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum GpuRows {
    Spherical,
    BeamTable,
    Ring,
}

/// The column formula of [`crate::stages::projection::column_of`] applied to a given yaw (`−atan2(y, x)`):
/// `clamp(floor(0.5·(yaw/π + 1)·W), 0, W − 1)` in f32. The GPU's column table is built from it; the tests
/// check that it agrees with `column_of`.
pub fn column_of_yaw(yaw: f32, width: usize) -> u32 {
    let u = 0.5 * (yaw / std::f32::consts::PI + 1.0);
    let f = (u * width as f32).floor();
    let hi = (width - 1) as f32;
    let m = if f < hi { f } else { hi };
    if m > 0.0 {
        m as u32
    } else {
        0
    }
}

/// Monotone map of f32 onto u32 (the WGSL `ordered_key`): −0 sorts just below +0.
fn ordered_key(v: f32) -> u32 {
    let b = v.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

fn from_ordered_key(k: u32) -> f32 {
    if k & 0x8000_0000 != 0 {
        f32::from_bits(k & 0x7fff_ffff)
    } else {
        f32::from_bits(!k)
    }
}

/// Breakpoints of a step function over the f32 interval `[lo, hi]`, found by bisection on the ordered
/// f32 line: `f` returns `(key, value)` where `key` is monotone in the argument and changes exactly where
/// `value` does. Returns the value at `lo` and `(threshold key, value from there on)` in ascending order.
fn step_breakpoints(lo: f32, hi: f32, f: impl Fn(f32) -> (u32, u32)) -> (u32, Vec<[u32; 2]>) {
    let (ka, kb) = (ordered_key(lo), ordered_key(hi));
    let (fa, fb) = (f(lo), f(hi));
    let mut out = Vec::new();
    let mut stack = vec![(ka, fa, kb, fb)];
    while let Some((a, va, b, vb)) = stack.pop() {
        if va.0 == vb.0 {
            continue;
        }
        if b == a + 1 {
            out.push([b, vb.1]);
            continue;
        }
        let m = a + (b - a) / 2;
        let vm = f(from_ordered_key(m));
        // Left half popped first, so the breakpoints come out in ascending order.
        stack.push((m, vm, b, vb));
        stack.push((a, va, m, vm));
    }
    (fa.1, out)
}

/// Debug read-back of the hole-filling stage (for tests against [`crate::stages::projection::fill_nearest`]).
#[derive(Clone, Debug, PartialEq)]
pub struct GpuFillDebug {
    /// Seed label of every pixel (1-based row-major seed rank, 0 = no seed reached).
    pub labels: Vec<u32>,
    /// L1 distance to that seed (`i32::MAX` where none was reached).
    pub dist: Vec<u32>,
    /// `D[label − 1]`, the nearest-filled range before blurring.
    pub nearest: Vec<f32>,
    /// The 7×7 Gaussian of `nearest`.
    pub blurred: Vec<f32>,
}

/// What [`GpuProjector::run`] reads back: the fields of [`crate::stages::projection::Projection`] that the GPU
/// produces, plus the input tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuProjectionOutput {
    /// Image rows.
    pub height: usize,
    /// Image columns.
    pub width: usize,
    /// Depth of the winning point, −1 where empty (H×W, row-major).
    pub range: Vec<f32>,
    /// Original index of the winning point, −1 where empty.
    pub idx: Vec<i32>,
    /// `py·W + px` of every point (original order), [`NOT_PROJECTED`] if left out.
    pub pixel: Vec<u32>,
    /// Column of every point, [`NOT_PROJECTED`] if left out.
    pub px: Vec<u32>,
    /// Row of every point, [`NOT_PROJECTED`] if left out.
    pub py: Vec<u32>,
    /// Depth of every point; 0 for points left out.
    pub unproj_range: Vec<f32>,
    /// Counts, as the CPU reports them.
    pub stats: ProjectionStats,
    /// The network input, `[C][H][W]` (C = 8, or 5 without normals).
    pub input: InputTensor,
}

/// Buffers, pipelines and bind groups of the hole filling, blur and normals (absent without normals).
struct NormalStage {
    f: FillBuffers,
    passes: Vec<Prepared>,
    normals: Prepared,
}

/// The hole filling's and the blur's buffers.
struct FillBuffers {
    dist: wgpu::Buffer,
    labels: wgpu::Buffer,
    vrank: wgpu::Buffer,
    row_totals: wgpu::Buffer,
    row_offsets: wgpu::Buffer,
    dtable: wgpu::Buffer,
    nearest: wgpu::Buffer,
    blur_tmp: wgpu::Buffer,
    blurred: wgpu::Buffer,
}

impl FillBuffers {
    fn new(ctx: &GpuContext, h: u32, hw: u64) -> FillBuffers {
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

/// The step and angle tables of one sensor, packed into one u32 buffer, and where each lies.
struct Tables {
    words: Vec<u32>,
    col: StepTable,
    spherical_rows: StepTable,
    beam_rows: Option<StepTable>,
    theta_off: u32,
    phi_off: u32,
}

impl Tables {
    /// Step tables built from the reference's own f32 formulas (so that every pixel border is exact),
    /// then the sines and cosines of the pixel angles.
    fn build(sensor: &Sensor) -> Tables {
        let (hu, wu) = (sensor.height as usize, sensor.width as usize);
        let fov = sensor.fov_rad() as f32;
        let fov_down_abs = sensor.fov_down_rad().abs() as f32;
        let mut words = vec![];
        let col = push_table(
            &mut words,
            step_breakpoints(-4.0, 4.0, |yaw| {
                let c = column_of_yaw(yaw, wu);
                (c, c)
            }),
        );
        let spherical_rows = push_table(
            &mut words,
            step_breakpoints(-1.0, 1.0, |s| {
                let r = spherical_row(s, 1.0, fov_down_abs, fov, hu);
                (r, r)
            }),
        );
        let beam_rows = match &sensor.rows {
            RowMode::BeamTable(t) => Some(push_table(&mut words, beam_breakpoints(t))),
            _ => None,
        };
        let (theta, phi) = pixel_angles(hu, wu, sensor.fov_rad(), sensor.fov_down_rad().abs());
        let mut angles = |a: &[f64]| {
            let off = words.len() as u32;
            for a in a {
                words.extend([(a.sin() as f32).to_bits(), (a.cos() as f32).to_bits()]);
            }
            off
        };
        let (theta_off, phi_off) = (angles(&theta), angles(&phi));
        Tables {
            words,
            col,
            spherical_rows,
            beam_rows,
            theta_off,
            phi_off,
        }
    }

    /// The frame-independent parameters.
    fn base_params(&self, sensor: &Sensor) -> Params {
        let (h, w) = (sensor.height, sensor.width);
        let d_phi = sensor.fov_rad() / h as f64;
        let d_theta = 2.0 * std::f64::consts::PI / w as f64;
        Params {
            height: h,
            width: w,
            ring0_top: sensor.ring0_top as u32,
            remission_scale: sensor.remission_scale,
            n_pixels: h * w,
            col_off: self.col.off,
            col_count: self.col.count,
            col_base: self.col.base,
            theta_off: self.theta_off,
            phi_off: self.phi_off,
            k_phi: (1.0 / (6.0 * d_phi)) as f32,
            k_theta: (1.0 / (6.0 * d_theta)) as f32,
            ..Params::default()
        }
    }
}

fn push_table(tables: &mut Vec<u32>, (base, pts): (u32, Vec<[u32; 2]>)) -> StepTable {
    let t = StepTable {
        off: tables.len() as u32,
        count: pts.len() as u32,
        base,
    };
    tables.extend(pts.iter().flatten());
    t
}

/// The beam table's rows as a step function of `z / depth`: the nearest entry's rank among the
/// sorted elevations is monotone in the elevation.
fn beam_breakpoints(t: &[f32]) -> (u32, Vec<[u32; 2]>) {
    let mut sorted: Vec<f32> = t.to_vec();
    sorted.sort_by(f32::total_cmp);
    sorted.dedup();
    let rank = |row: u32| sorted.partition_point(|&e| e.total_cmp(&t[row as usize]).is_lt()) as u32;
    step_breakpoints(-1.0, 1.0, |s| {
        let r = beam_table_row(s, 1.0, t);
        (rank(r), r)
    })
}

/// Sizes of the stage's buffers.
#[derive(Clone, Copy)]
struct Sizes {
    /// Points per frame.
    cap: u64,
    /// Pixels.
    hw: u64,
    /// Input channels (8 or 5).
    channels: u64,
}

/// The stage's buffers (the hole filling's are in [`NormalStage`]).
struct Buffers {
    params: wgpu::Buffer,
    tables: wgpu::Buffer,
    points: wgpu::Buffer,
    rings: wgpu::Buffer,
    pixel: wgpu::Buffer,
    unproj: wgpu::Buffer,
    zdepth: wgpu::Buffer,
    zidx: wgpu::Buffer,
    range: wgpu::Buffer,
    idx: wgpu::Buffer,
    input: wgpu::Buffer,
    staging: wgpu::Buffer,
}

impl Buffers {
    fn new(ctx: &GpuContext, tables: &[u32], base: &Params, n: Sizes) -> Buffers {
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

/// `kernel` with each buffer bound whole at the binding of that name.
fn prepare(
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
    fn new(ctx: &GpuContext, b: &Buffers, h: u32, hw: u64) -> Result<NormalStage> {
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
    fn fill_passes(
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

/// Fails when a buffer of the stage would exceed one storage binding.
fn check_bindings(ctx: &GpuContext, n: Sizes) -> Result<()> {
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

    /// Row mode of a frame, following [`RowSource::resolve`] with "rings available" = `has_rings`.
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
    /// The row mode follows [`RowSource::resolve`]: ring rows when `rings` is given (unless the sensor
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

    /// Uploads `scan`, runs the stage and reads everything back (the GPU counterpart of
    /// `project` + `build_input`). Fails like [`crate::stages::projection::project`] on a scan with no
    /// projectable point, and when the scan has more points than the capacity.
    pub fn run(&self, scan: &Scan) -> Result<GpuProjectionOutput> {
        let _guard = self.run_lock.lock().unwrap_or_else(|p| p.into_inner());
        let n = scan.points.len();
        if n > self.capacity as usize {
            return Err(Error::Limit {
                what: format!("{}: points", scan.source.display()),
                limit: format!("the GPU projector's capacity of {}", self.capacity),
                found: n.to_string(),
            });
        }
        let rings = RowSource::resolve(scan, &self.sensor)?.ring_u32(n);
        let mut steps = vec![own_write(&self.ctx, &self.b.points, FrameValue::Points)];
        if rings.is_some() {
            steps.push(own_write(&self.ctx, &self.b.rings, FrameValue::Rings));
        }
        let sources = FrameSources {
            points: None,
            rings: rings.is_some().then_some(&self.b.rings),
        };
        steps.extend(self.frame_steps(&sources)?);
        let inputs = FrameInputs {
            n_points: n as u32,
            points: Some(&scan.points),
            rings: rings.as_deref(),
            timestamps: None,
        };
        let mut enc = self.ctx.encoder("fidnet projection");
        FrameListing::new(&self.ctx, steps).record(&self.ctx, &mut enc, &inputs)?;
        let (offsets, bytes) = self.copy_outputs(&mut enc, n as u64);
        self.ctx.queue.submit(Some(enc.finish()));
        let words: Vec<u32> = self.ctx.map_and_read(&self.b.staging, bytes)?;
        self.unpack(scan, &words, &offsets)
    }

    /// Copies pixel, unproj_range, range, idx and the input into the staging buffer; returns their
    /// word offsets there and the bytes copied.
    fn copy_outputs(&self, enc: &mut wgpu::CommandEncoder, n: u64) -> ([usize; 5], u64) {
        let hw = (self.height * self.width) as u64;
        let c = self.channels() as u64;
        let b = &self.b;
        let mut off = 0u64;
        let mut offsets = [0; 5];
        let parts = [
            (&b.pixel, n * 4),
            (&b.unproj, n * 4),
            (&b.range, hw * 4),
            (&b.idx, hw * 4),
            (&b.input, c * hw * 4),
        ];
        for (k, (buf, bytes)) in parts.into_iter().enumerate() {
            if bytes > 0 {
                enc.copy_buffer_to_buffer(buf, 0, &b.staging, off, bytes);
            }
            offsets[k] = off as usize / 4;
            off += bytes;
        }
        (offsets, off)
    }

    /// The read-back words as the stage's output.
    fn unpack(
        &self,
        scan: &Scan,
        words: &[u32],
        offsets: &[usize; 5],
    ) -> Result<GpuProjectionOutput> {
        let n = scan.points.len();
        let (hw, c) = ((self.height * self.width) as usize, self.channels());
        let f32s =
            |a: usize, len: usize| bytemuck::cast_slice::<u32, f32>(&words[a..a + len]).to_vec();
        let pixel = words[offsets[0]..offsets[0] + n].to_vec();
        let idx: Vec<i32> = bytemuck::cast_slice(&words[offsets[3]..offsets[3] + hw]).to_vec();
        let w = self.width;
        let split = |f: fn(u32, u32) -> u32| -> Vec<u32> {
            pixel
                .iter()
                .map(|&p| if p == NOT_PROJECTED { p } else { f(p, w) })
                .collect()
        };
        let (px, py) = (split(|p, w| p % w), split(|p, w| p / w));
        let not_projected = pixel.iter().filter(|&&p| p == NOT_PROJECTED).count();
        let filled = idx.iter().filter(|&&i| i >= 0).count();
        if filled == 0 {
            return Err(Error::UnusableScan {
                path: scan.source.clone(),
                msg: format!("none of its {n} points can be projected"),
            });
        }
        Ok(GpuProjectionOutput {
            height: self.height as usize,
            width: self.width as usize,
            range: f32s(offsets[2], hw),
            idx,
            pixel,
            px,
            py,
            unproj_range: f32s(offsets[1], n),
            stats: ProjectionStats {
                points: n,
                not_projected,
                filled_pixels: filled,
                shared: n - not_projected - filled,
            },
            input: InputTensor {
                channels: c,
                height: self.height as usize,
                width: self.width as usize,
                data: f32s(offsets[4], c * hw),
            },
        })
    }

    /// Reads back the hole-filling buffers of the last frame (labels, distances, nearest fill, blur).
    pub fn read_fill(&self) -> Result<GpuFillDebug> {
        let st = self.stage.as_ref().ok_or_else(|| {
            Error::InvalidSetting(
                "this GPU projector was built without normals (no hole filling)".into(),
            )
        })?;
        let bytes = (self.height * self.width) as u64 * 4;
        Ok(GpuFillDebug {
            labels: self.ctx.read_buffer(&st.f.labels, 0, bytes)?,
            dist: self.ctx.read_buffer(&st.f.dist, 0, bytes)?,
            nearest: self.ctx.read_buffer(&st.f.nearest, 0, bytes)?,
            blurred: self.ctx.read_buffer(&st.f.blurred, 0, bytes)?,
        })
    }

    /// Runs only the hole filling and blur on a given H×W range image (−1 = empty) and reads them back:
    /// the GPU counterpart of [`crate::stages::projection::fill_nearest`] + [`crate::stages::projection::gaussian_blur_7`],
    /// for tests on hand-made images. Overwrites the projector's range image.
    pub fn run_fill(&self, range: &[f32]) -> Result<GpuFillDebug> {
        let _guard = self.run_lock.lock().unwrap_or_else(|p| p.into_inner());
        let st = self.stage.as_ref().ok_or_else(|| {
            Error::InvalidSetting(
                "this GPU projector was built without normals (no hole filling)".into(),
            )
        })?;
        let hw = (self.height * self.width) as usize;
        if range.len() != hw {
            return Err(Error::InvalidSetting(format!(
                "range image has {} values, the projector's image {hw}",
                range.len()
            )));
        }
        let bytes = |b: &[u8]| FrameValue::Bytes(b.to_vec());
        let steps = vec![
            own_write(&self.ctx, &self.b.range, bytes(bytemuck::cast_slice(range))),
            own_write(
                &self.ctx,
                &self.b.params,
                bytes(bytemuck::bytes_of(&self.base_params)),
            ),
            FrameStep::Pass {
                label: "fidnet fill".into(),
                dispatches: st.passes.clone(),
            },
        ];
        let mut enc = self.ctx.encoder("fidnet fill");
        FrameListing::new(&self.ctx, steps).record(&self.ctx, &mut enc, &FrameInputs::default())?;
        self.ctx.queue.submit(Some(enc.finish()));
        drop(_guard);
        self.read_fill()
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
    /// when `None`) and rings (the row mode follows [`RowSource::resolve`] with "rings available" =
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
