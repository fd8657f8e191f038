//! GPU twin of the projection stage: [`crate::projection::project`] and [`crate::projection::build_input`]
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
use crate::projection::{
    beam_table_row, pixel_angles, spherical_row, InputTensor, ProjectionStats, RowSource,
    NOT_PROJECTED,
};
use crate::scan::Scan;
use crate::sensor::{ProjectionChoice, RowMode, Sensor};

use super::GpuContext;

const PARAMS_WGSL: &str = include_str!("../../shaders/projection_params.wgsl");
const EXACT_WGSL: &str = include_str!("../../shaders/exact_f32.wgsl");
const PROJECT_WGSL: &str = include_str!("../../shaders/project_points.wgsl");
const RESOLVE_WGSL: &str = include_str!("../../shaders/zbuffer_resolve.wgsl");
const GATHER_WGSL: &str = include_str!("../../shaders/gather_pixels.wgsl");
const FILL_SEEDS_WGSL: &str = include_str!("../../shaders/fill_seeds.wgsl");
const FILL_ROWS_WGSL: &str = include_str!("../../shaders/fill_rows.wgsl");
const FILL_TABLE_WGSL: &str = include_str!("../../shaders/fill_table.wgsl");
const FILL_LOOKUP_WGSL: &str = include_str!("../../shaders/fill_lookup.wgsl");
const BLUR7_WGSL: &str = include_str!("../../shaders/blur7.wgsl");
const NORMALS_WGSL: &str = include_str!("../../shaders/normals.wgsl");

/// Invocations per workgroup of the per-point and per-pixel kernels (fixed in their WGSL).
const WG: u32 = 256;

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
    let k = |name: &'static str, exact: bool, body: &str, constants: Vec<(&'static str, f64)>| {
        let wgsl = if exact {
            format!("{PARAMS_WGSL}\n{EXACT_WGSL}\n{body}")
        } else {
            format!("{PARAMS_WGSL}\n{body}")
        };
        KernelSource {
            name,
            wgsl,
            constants,
        }
    };
    let wg = || vec![("WG", WG as f64)];
    vec![
        k("project_points", true, PROJECT_WGSL, vec![]),
        k("zbuffer_resolve", false, RESOLVE_WGSL, vec![]),
        k("gather_pixels", true, GATHER_WGSL, vec![]),
        k("fill_seeds", true, FILL_SEEDS_WGSL, wg()),
        k("fill_rows", false, FILL_ROWS_WGSL, wg()),
        k("fill_table", false, FILL_TABLE_WGSL, vec![]),
        k("fill_lookup", false, FILL_LOOKUP_WGSL, vec![]),
        k("blur7_rows", true, BLUR7_WGSL, vec![("AXIS", 0.0)]),
        k("blur7_cols", true, BLUR7_WGSL, vec![("AXIS", 1.0)]),
        k("normals", true, NORMALS_WGSL, vec![]),
    ]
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

/// The column formula of [`crate::projection::column_of`] applied to a given yaw (`−atan2(y, x)`):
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

/// Debug read-back of the hole-filling stage (for tests against [`crate::projection::fill_nearest`]).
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

/// What [`GpuProjector::run`] reads back: the fields of [`crate::projection::Projection`] that the GPU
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
    dist: wgpu::Buffer,
    labels: wgpu::Buffer,
    nearest: wgpu::Buffer,
    blurred: wgpu::Buffer,
    passes: Vec<(wgpu::ComputePipeline, wgpu::BindGroup, (u32, u32))>,
    normals: (wgpu::ComputePipeline, wgpu::BindGroup, (u32, u32)),
}

/// Bind groups that reference the caller's point (and ring) buffers, kept until those change.
struct FrameBindings {
    points: wgpu::Buffer,
    rings: Option<wgpu::Buffer>,
    project: wgpu::BindGroup,
    gather: wgpu::BindGroup,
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
    params: wgpu::Buffer,
    points: wgpu::Buffer,
    rings: wgpu::Buffer,
    pixel: wgpu::Buffer,
    unproj: wgpu::Buffer,
    zdepth: wgpu::Buffer,
    zidx: wgpu::Buffer,
    range: wgpu::Buffer,
    idx: wgpu::Buffer,
    input: wgpu::Buffer,
    tables: wgpu::Buffer,
    staging: wgpu::Buffer,
    project: wgpu::ComputePipeline,
    resolve: (wgpu::ComputePipeline, wgpu::BindGroup),
    gather: wgpu::ComputePipeline,
    stage: Option<NormalStage>,
    frame: Mutex<Option<FrameBindings>>,
    run_lock: Mutex<()>,
}

/// Workgroup grid for `n` invocations of a 256-wide kernel (2-D beyond 65535 groups; see `linear_id`).
fn grid(n: u32) -> (u32, u32) {
    let groups = n.div_ceil(WG).max(1);
    if groups <= 65535 {
        (groups, 1)
    } else {
        let y = groups.div_ceil(65535);
        (groups.div_ceil(y), y)
    }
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
        let (h, w) = (sensor.height, sensor.width);
        let hw = h as u64 * w as u64;
        let channels: u64 = if with_normals { 8 } else { 5 };
        let cap = capacity.max(1) as u64;
        let max_binding = ctx.limits.max_storage_buffer_binding_size;
        for (what, bytes) in [
            ("input tensor", channels * hw * 4),
            ("point buffer", cap * 16),
        ] {
            if bytes > max_binding {
                return Err(Error::InvalidSetting(format!(
                    "GPU projection: the {what} needs {bytes} bytes, over the device's {max_binding}-byte \
                     storage binding limit"
                )));
            }
        }

        // Step tables, built from the reference's own f32 formulas so that every pixel border is exact.
        let (hu, wu) = (h as usize, w as usize);
        let fov = sensor.fov_rad() as f32;
        let fov_down_abs = sensor.fov_down_rad().abs() as f32;
        let mut tables: Vec<u32> = Vec::new();
        fn push_table(tables: &mut Vec<u32>, (base, pts): (u32, Vec<[u32; 2]>)) -> StepTable {
            let t = StepTable {
                off: tables.len() as u32,
                count: pts.len() as u32,
                base,
            };
            tables.extend(pts.iter().flatten());
            t
        }
        let col = push_table(
            &mut tables,
            step_breakpoints(-4.0, 4.0, |yaw| {
                let c = column_of_yaw(yaw, wu);
                (c, c)
            }),
        );
        let spherical_rows = push_table(
            &mut tables,
            step_breakpoints(-1.0, 1.0, |s| {
                let r = spherical_row(s, 1.0, fov_down_abs, fov, hu);
                (r, r)
            }),
        );
        let beam_rows = match &sensor.rows {
            RowMode::BeamTable(t) => {
                // The nearest entry's rank among the sorted elevations is monotone in the elevation.
                let mut sorted: Vec<f32> = t.clone();
                sorted.sort_by(f32::total_cmp);
                sorted.dedup();
                let rank = |row: u32| {
                    sorted.partition_point(|&e| e.total_cmp(&t[row as usize]).is_lt()) as u32
                };
                Some(push_table(
                    &mut tables,
                    step_breakpoints(-1.0, 1.0, |s| {
                        let r = beam_table_row(s, 1.0, t);
                        (rank(r), r)
                    }),
                ))
            }
            _ => None,
        };
        let (theta, phi) = pixel_angles(hu, wu, sensor.fov_rad(), sensor.fov_down_rad().abs());
        let theta_off = tables.len() as u32;
        for a in &theta {
            tables.extend([(a.sin() as f32).to_bits(), (a.cos() as f32).to_bits()]);
        }
        let phi_off = tables.len() as u32;
        for a in &phi {
            tables.extend([(a.sin() as f32).to_bits(), (a.cos() as f32).to_bits()]);
        }
        let d_phi = sensor.fov_rad() / h as f64;
        let d_theta = 2.0 * std::f64::consts::PI / w as f64;
        let base_params = Params {
            height: h,
            width: w,
            ring0_top: sensor.ring0_top as u32,
            remission_scale: sensor.remission_scale,
            n_pixels: hw as u32,
            col_off: col.off,
            col_count: col.count,
            col_base: col.base,
            theta_off,
            phi_off,
            k_phi: (1.0 / (6.0 * d_phi)) as f32,
            k_theta: (1.0 / (6.0 * d_theta)) as f32,
            ..Params::default()
        };

        let usage = wgpu::BufferUsages::empty();
        let storage = |label: &str, bytes: u64| ctx.storage_buffer(label, bytes, usage);
        let params = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("projection params"),
            size: std::mem::size_of::<Params>() as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ctx.queue
            .write_buffer(&params, 0, bytemuck::bytes_of(&base_params));
        let tables_buf = storage("projection tables", tables.len() as u64 * 4);
        ctx.queue
            .write_buffer(&tables_buf, 0, bytemuck::cast_slice(&tables));
        let points = storage("projection points", cap * 16);
        let rings = storage("projection rings", cap * 4);
        let pixel = storage("projection pixel", cap * 4);
        let unproj = storage("projection unproj_range", cap * 4);
        let zdepth = storage("projection zbuffer depth", hw * 4);
        let zidx = storage("projection zbuffer index", hw * 4);
        let range = storage("projection range", hw * 4);
        let idx = storage("projection idx", hw * 4);
        let input = storage("projection input", channels * hw * 4);
        let staging_bytes = cap * 8 + hw * 8 + channels * hw * 4;
        let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("projection readback"),
            size: staging_bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        let sources = shader_sources();
        let make = |name: &str| {
            let k = sources
                .iter()
                .find(|k| k.name == name)
                .expect("known kernel");
            let module = ctx.shader(name, &k.wgsl);
            ctx.pipeline(name, &module, "main", &k.constants)
        };
        let project = make("project_points");
        let resolve_p = make("zbuffer_resolve");
        let resolve_bg = ctx.bind_buffers(
            "zbuffer_resolve",
            &resolve_p,
            &[&params, &pixel, &unproj, &zdepth, &zidx],
        );
        let gather = make("gather_pixels");

        let stage = if with_normals {
            let dist = storage("fill dist", hw * 4);
            let labels = storage("fill labels", hw * 4);
            let vrank = storage("fill valid rank", hw * 4);
            let row_totals = storage("fill row totals", h as u64 * 8);
            let row_offsets = storage("fill row offsets", (h as u64 + 1) * 8);
            let dtable = storage("fill depth table", hw * 4);
            let nearest = storage("fill nearest", hw * 4);
            let blur_tmp = storage("blur rows", hw * 4);
            let blurred = storage("blur", hw * 4);
            let pixels = grid(hw as u32);
            let seeds_p = make("fill_seeds");
            let seeds_bg = ctx.bind_buffers(
                "fill_seeds",
                &seeds_p,
                &[&params, &range, &dist, &labels, &vrank, &row_totals],
            );
            let rows_p = make("fill_rows");
            let rows_bg = ctx.bind_buffers(
                "fill_rows",
                &rows_p,
                &[&params, &row_totals, &row_offsets, &dist, &labels],
            );
            let table_p = make("fill_table");
            let table_bg = ctx.bind_buffers(
                "fill_table",
                &table_p,
                &[&params, &range, &vrank, &row_offsets, &dtable],
            );
            let lookup_p = make("fill_lookup");
            let lookup_bg = ctx.bind_buffers(
                "fill_lookup",
                &lookup_p,
                &[&params, &labels, &row_offsets, &dtable, &nearest],
            );
            let br_p = make("blur7_rows");
            let br_bg = ctx.bind_buffers("blur7_rows", &br_p, &[&params, &nearest, &blur_tmp]);
            let bc_p = make("blur7_cols");
            let bc_bg = ctx.bind_buffers("blur7_cols", &bc_p, &[&params, &blur_tmp, &blurred]);
            let n_p = make("normals");
            let n_bg = ctx.bind_buffers(
                "normals",
                &n_p,
                &[&params, &range, &idx, &blurred, &tables_buf, &input],
            );
            Some(NormalStage {
                passes: vec![
                    (seeds_p, seeds_bg, (h, 1)),
                    (rows_p, rows_bg, (1, 1)),
                    (table_p, table_bg, pixels),
                    (lookup_p, lookup_bg, pixels),
                    (br_p, br_bg, pixels),
                    (bc_p, bc_bg, pixels),
                ],
                normals: (n_p, n_bg, pixels),
                dist,
                labels,
                nearest,
                blurred,
            })
        } else {
            None
        };

        Ok(GpuProjector {
            ctx: ctx.clone(),
            sensor: sensor.clone(),
            height: h,
            width: w,
            capacity: cap as u32,
            with_normals,
            base_params,
            spherical_rows,
            beam_rows,
            params,
            points,
            rings,
            pixel,
            unproj,
            zdepth,
            zidx,
            range,
            idx,
            input,
            tables: tables_buf,
            staging,
            project,
            resolve: (resolve_p, resolve_bg),
            gather,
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
        &self.input
    }
    /// Per point (first `n_points` entries valid): `py·W + px` as u32, `u32::MAX` = not projected.
    pub fn pixel_buffer(&self) -> &wgpu::Buffer {
        &self.pixel
    }
    /// Per point: depth as f32, 0 for points left out.
    pub fn unproj_range_buffer(&self) -> &wgpu::Buffer {
        &self.unproj
    }
    /// The range image (f32, −1 where empty).
    pub fn range_buffer(&self) -> &wgpu::Buffer {
        &self.range
    }
    /// The index image (i32, −1 where empty).
    pub fn idx_buffer(&self) -> &wgpu::Buffer {
        &self.idx
    }
    /// The hole-filling labels (u32 per pixel), when built with normals.
    pub fn labels_buffer(&self) -> Option<&wgpu::Buffer> {
        self.stage.as_ref().map(|s| &s.labels)
    }
    /// The projector's own point buffer (`capacity` × `vec4<f32>`), which [`GpuProjector::run`] fills; an
    /// application may write its points here and pass it to [`GpuProjector::encode`].
    pub fn points_buffer(&self) -> &wgpu::Buffer {
        &self.points
    }
    /// The projector's own ring buffer (`capacity` × u32), the counterpart of [`GpuProjector::points_buffer`].
    pub fn rings_buffer(&self) -> &wgpu::Buffer {
        &self.rings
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
    /// rings), and writes the buffers this projector exposes.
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
        let rows = self.rows_for(rings.is_some())?;
        self.encode_rows(encoder, points, rings, n_points, rows, None)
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
        let rows = self.rows_for(rings.is_some())?;
        self.encode_rows(
            encoder,
            points,
            rings,
            n_points,
            rows,
            Some((query_set, base)),
        )
    }

    fn encode_rows(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        points: &wgpu::Buffer,
        rings: Option<&wgpu::Buffer>,
        n_points: u32,
        rows: GpuRows,
        stamps: Option<(&wgpu::QuerySet, u32)>,
    ) -> Result<()> {
        if n_points > self.capacity {
            return Err(Error::InvalidSetting(format!(
                "{n_points} points exceed the GPU projector's capacity of {}",
                self.capacity
            )));
        }
        if points.size() < n_points as u64 * 16
            || rings.is_some_and(|r| r.size() < n_points as u64 * 4)
        {
            return Err(Error::InvalidSetting(format!(
                "point or ring buffer too small for {n_points} points"
            )));
        }
        let rings = if rows == GpuRows::Ring { rings } else { None };
        let table = match rows {
            GpuRows::BeamTable => self.beam_rows.unwrap_or(self.spherical_rows),
            _ => self.spherical_rows,
        };
        let params = Params {
            n_points,
            row_mode: (rows == GpuRows::Ring) as u32,
            row_off: table.off,
            row_count: table.count,
            row_base: table.base,
            ..self.base_params
        };
        self.ctx
            .queue
            .write_buffer(&self.params, 0, bytemuck::bytes_of(&params));

        let mut frame = self.frame.lock().unwrap_or_else(|p| p.into_inner());
        let stale = frame
            .as_ref()
            .is_none_or(|f| &f.points != points || f.rings.as_ref() != rings);
        if stale {
            let ctx = &self.ctx;
            let rings_or_dummy = rings.unwrap_or(&self.rings);
            *frame = Some(FrameBindings {
                points: points.clone(),
                rings: rings.cloned(),
                project: ctx.bind_buffers(
                    "project_points",
                    &self.project,
                    &[
                        &self.params,
                        points,
                        rings_or_dummy,
                        &self.tables,
                        &self.pixel,
                        &self.unproj,
                        &self.zdepth,
                    ],
                ),
                gather: ctx.bind_buffers(
                    "gather_pixels",
                    &self.gather,
                    &[
                        &self.params,
                        points,
                        &self.unproj,
                        &self.zidx,
                        &self.range,
                        &self.idx,
                        &self.input,
                    ],
                ),
            });
        }
        let fb = frame.as_ref().expect("frame bindings just made");

        encoder.clear_buffer(&self.zdepth, 0, None);
        encoder.clear_buffer(&self.zidx, 0, None);
        let pts = grid(n_points);
        let pixels = grid(self.height * self.width);
        let writes = |k: u32| {
            stamps.map(|(qs, base)| wgpu::ComputePassTimestampWrites {
                query_set: qs,
                beginning_of_pass_write_index: Some(base + 2 * k),
                end_of_pass_write_index: Some(base + 2 * k + 1),
            })
        };
        let dispatch = |pass: &mut wgpu::ComputePass<'_>,
                        p: &wgpu::ComputePipeline,
                        bg: &wgpu::BindGroup,
                        g: (u32, u32)| {
            pass.set_pipeline(p);
            pass.set_bind_group(0, bg, &[]);
            pass.dispatch_workgroups(g.0, g.1, 1);
        };
        {
            // Projection and z-buffer, then (a second pass, timed apart) fill + blur + normals.
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("fidnet projection"),
                timestamp_writes: writes(0),
            });
            dispatch(&mut pass, &self.project, &fb.project, pts);
            dispatch(&mut pass, &self.resolve.0, &self.resolve.1, pts);
            dispatch(&mut pass, &self.gather, &fb.gather, pixels);
        }
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("fidnet fill + normals"),
            timestamp_writes: writes(1),
        });
        if let Some(st) = &self.stage {
            for (p, bg, g) in &st.passes {
                dispatch(&mut pass, p, bg, *g);
            }
            dispatch(&mut pass, &st.normals.0, &st.normals.1, st.normals.2);
        }
        Ok(())
    }

    /// Uploads `scan`, runs the stage and reads everything back (the GPU counterpart of
    /// `project` + `build_input`). Fails like [`crate::projection::project`] on a scan with no
    /// projectable point, and when the scan has more points than the capacity.
    pub fn run(&self, scan: &Scan) -> Result<GpuProjectionOutput> {
        let _guard = self.run_lock.lock().unwrap_or_else(|p| p.into_inner());
        let n = scan.points.len();
        if n > self.capacity as usize {
            return Err(Error::InvalidSetting(format!(
                "{}: {n} points exceed the GPU projector's capacity of {}",
                scan.source.display(),
                self.capacity
            )));
        }
        let source = RowSource::resolve(scan, &self.sensor)?;
        let queue = &self.ctx.queue;
        if n > 0 {
            queue.write_buffer(&self.points, 0, bytemuck::cast_slice(&scan.points));
        }
        let rows = match &source {
            RowSource::Ring { .. } => {
                let r = source.ring_u32(n).unwrap_or_default();
                if n > 0 {
                    queue.write_buffer(&self.rings, 0, bytemuck::cast_slice(&r));
                }
                GpuRows::Ring
            }
            RowSource::Spherical => GpuRows::Spherical,
            RowSource::BeamTable(_) => GpuRows::BeamTable,
        };
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("fidnet projection"),
            });
        self.encode_rows(
            &mut enc,
            &self.points,
            Some(&self.rings),
            n as u32,
            rows,
            None,
        )?;

        let hw = (self.height * self.width) as u64;
        let c = self.channels() as u64;
        let n64 = n as u64;
        let mut off = 0u64;
        let mut offsets = Vec::new();
        for (buf, bytes) in [
            (&self.pixel, n64 * 4),
            (&self.unproj, n64 * 4),
            (&self.range, hw * 4),
            (&self.idx, hw * 4),
            (&self.input, c * hw * 4),
        ] {
            if bytes > 0 {
                enc.copy_buffer_to_buffer(buf, 0, &self.staging, off, bytes);
            }
            offsets.push(off as usize / 4);
            off += bytes;
        }
        queue.submit(Some(enc.finish()));
        let words: Vec<u32> = self.ctx.map_and_read(&self.staging, off)?;
        let (n, hw, c) = (n, hw as usize, c as usize);
        let f32s =
            |a: usize, len: usize| bytemuck::cast_slice::<u32, f32>(&words[a..a + len]).to_vec();
        let pixel = words[offsets[0]..offsets[0] + n].to_vec();
        let unproj_range = f32s(offsets[1], n);
        let range = f32s(offsets[2], hw);
        let idx: Vec<i32> = bytemuck::cast_slice(&words[offsets[3]..offsets[3] + hw]).to_vec();
        let input = f32s(offsets[4], c * hw);

        let w = self.width;
        let px = pixel
            .iter()
            .map(|&p| if p == NOT_PROJECTED { p } else { p % w })
            .collect();
        let py = pixel
            .iter()
            .map(|&p| if p == NOT_PROJECTED { p } else { p / w })
            .collect();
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
            range,
            idx,
            pixel,
            px,
            py,
            unproj_range,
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
                data: input,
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
            labels: self.ctx.read_buffer(&st.labels, 0, bytes)?,
            dist: self.ctx.read_buffer(&st.dist, 0, bytes)?,
            nearest: self.ctx.read_buffer(&st.nearest, 0, bytes)?,
            blurred: self.ctx.read_buffer(&st.blurred, 0, bytes)?,
        })
    }

    /// Runs only the hole filling and blur on a given H×W range image (−1 = empty) and reads them back:
    /// the GPU counterpart of [`crate::projection::fill_nearest`] + [`crate::projection::gaussian_blur_7`],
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
        let queue = &self.ctx.queue;
        queue.write_buffer(&self.range, 0, bytemuck::cast_slice(range));
        queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&self.base_params));
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("fidnet fill"),
            });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("fidnet fill"),
                timestamp_writes: None,
            });
            for (p, bg, g) in &st.passes {
                pass.set_pipeline(p);
                pass.set_bind_group(0, bg, &[]);
                pass.dispatch_workgroups(g.0, g.1, 1);
            }
        }
        queue.submit(Some(enc.finish()));
        drop(_guard);
        self.read_fill()
    }
}
