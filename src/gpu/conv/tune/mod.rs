//! Kernel variants chosen per adapter by measurement (`fidnet tune`).
//!
//! Every convolution of the planned network has a [`TuneKey`] (its [`crate::gpu::conv::ConvShape`] and
//! precision). [`tune`] times every [`ConvVariant`] that computes a shape on a representative slice of
//! it (a band of rows sized to about [`TUNE_FLOPS`], grown on fast devices, never the whole frame on a
//! slow one) and keeps the fastest. The choices are stored in a cache file ([`TuneCache`]) keyed by
//! adapter name, driver, backend and [`KERNEL_SET_VERSION`]; [`GpuNetwork`](crate::gpu::network::GpuNetwork)
//! reads them from [`GpuContext::tuning`] and uses the default rule
//! ([`crate::gpu::conv::rule::default_variant`]) for every shape without one.
//!
//! The file is plain text, one choice per line: `adapter-key TAB shape-key TAB variant TAB ms`, `#`
//! comments; later lines win.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::gpu::conv::call::{ConvArgs, ConvCall, ConvKernel};
use crate::gpu::conv::interface::F4_OUT_TILE;
use crate::gpu::conv::pipelines::ConvPipelines;
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::{
    activation_bytes, to_blocked, upload_blocked, ConvWeights, LayerWeights,
};
use crate::gpu::GpuContext;
use crate::error::{Error, Result};

/// Bumped whenever a kernel variant changes: cache entries of another version are ignored.
pub const KERNEL_SET_VERSION: u32 = 6;

/// About how many floating-point operations one timed dispatch of a slice does (at least 2 rows of at
/// least [`MIN_SLICE_COLS`] columns).
pub const TUNE_FLOPS: u64 = 1 << 29;

/// The budget of the 3×3 stride-1 shapes' slices, a multiple of [`TUNE_FLOPS`]: the F(4×4) variants
/// make 38 dispatches per call (two transforms, 36 GEMMs), and on a slice of [`TUNE_FLOPS`] their
/// fixed per-dispatch cost dominated (lavapipe timed them at a third of the speed they have in the
/// whole frame, and the tuner kept slower kernels).
pub const WINOGRAD_SLICE_FACTOR: u64 = 8;

/// The narrowest slice (columns) a wide layer is cut to when two full rows exceed [`TUNE_FLOPS`].
pub const MIN_SLICE_COLS: usize = 256;

/// Rounds of measurements, the variants interleaved in each (each variant keeps its best), so that a
/// change of load on a shared device does not favour whichever variant ran first.
const ROUNDS: usize = 3;

/// A slice is grown (doubling its rows, up to the whole input) while one dispatch takes less than this.
const MIN_SLICE_MS: f64 = 20.0;

/// Timed dispatches per measurement aim at about this long.
const MEASURE_MS: f64 = 60.0;

/// The tuner's view of a convolution (shape and precision).
pub mod table;

pub use table::{TuneKey, TuneTable};

impl TuneKey {
    /// The variants that compute this shape and are worth timing on it.
    pub fn variants(&self) -> Vec<ConvVariant> {
        ConvVariant::all()
            .filter(|v| v.computes(&self.conv, self.precision) && v.worth_timing(&self.conv))
            .collect()
    }

    fn flops_per_row(&self) -> u64 {
        let c = &self.conv;
        let ow = c.out_w() as u64;
        2 * ow * (c.cout * c.cin) as u64 * c.taps() as u64 / c.stride as u64
    }
}

/// The adapter part of the cache key: name, driver, backend, kernel-set version.
pub fn adapter_key(ctx: &GpuContext) -> String {
    let (name, driver, backend) = match &ctx.adapter_info {
        Some(i) => (
            i.name.clone(),
            format!("{} {}", i.driver, i.driver_info),
            format!("{:?}", i.backend),
        ),
        None => ("application device".into(), String::new(), String::new()),
    };
    let clean = |s: &str| s.replace(['\t', '\n'], " ");
    format!(
        "{} | {} | {} | kernels v{KERNEL_SET_VERSION}",
        clean(&name),
        clean(&driver),
        clean(&backend)
    )
}

/// The cache file: every adapter's choices (an [`crate::io::tune_file::TuneFile`], which keeps
/// the lines of other devices and of variants this build does not know when it is saved).
#[derive(Clone, Debug, Default)]
pub struct TuneCache {
    file: crate::io::tune_file::TuneFile,
}

/// `$XDG_CACHE_HOME/fidnet/tune.tsv`, else `$HOME/.cache/fidnet/tune.tsv`.
pub fn default_cache_path() -> Option<PathBuf> {
    crate::io::tune_file::cache_path("tune.tsv")
}

/// Makes `ctx` follow the choices the tune cache at `path` holds for its adapter (none stored: the
/// default kernels). A missing file is an empty cache; a damaged one is an error, which callers that
/// are not `fidnet tune` report as a note and run with the defaults.
pub fn use_cache(ctx: &mut GpuContext, path: &Path) -> Result<()> {
    let table = TuneCache::load(path)?.table(&adapter_key(ctx));
    ctx.tuning = (!table.is_empty()).then(|| std::sync::Arc::new(table));
    Ok(())
}

impl TuneCache {
    /// Reads `path`; a missing file is an empty cache.
    pub fn load(path: &Path) -> Result<TuneCache> {
        Ok(TuneCache {
            file: crate::io::tune_file::TuneFile::load(path)?,
        })
    }

    /// The choices stored for `adapter` (a key from [`adapter_key`]); a variant this build does
    /// not know (another version's) is skipped.
    pub fn table(&self, adapter: &str) -> TuneTable {
        let mut t = TuneTable::default();
        for (shape, variant) in self.file.choices(adapter) {
            if let Some(v) = ConvVariant::from_name(variant) {
                t.choices.insert(shape.to_string(), v);
            }
        }
        t
    }

    /// Replaces `adapter`'s choice for each tuned shape.
    pub fn update(&mut self, adapter: &str, results: &[ShapeResult]) {
        for r in results {
            let (key, name) = (r.shape.key(), r.chosen.name());
            self.file.set(adapter, &key, name, r.chosen_ms());
        }
    }

    /// Writes the cache to `path` (atomically, creating its directory).
    pub fn save(&self, path: &Path) -> Result<()> {
        let header = "fidnet tune cache: adapter | driver | backend | kernel set, layer shape, variant, ms";
        self.file.save(path, header)
    }
}

/// The measurements of one shape.
#[derive(Clone, Debug)]
pub struct ShapeResult {
    /// The shape.
    pub shape: TuneKey,
    /// Rows of the slice timed.
    pub rows: usize,
    /// Columns of the slice timed.
    pub cols: usize,
    /// Milliseconds per dispatch of the slice, per variant.
    pub times: Vec<(ConvVariant, f64)>,
    /// The fastest.
    pub chosen: ConvVariant,
}

impl ShapeResult {
    /// The chosen variant's time.
    pub fn chosen_ms(&self) -> f64 {
        self.times
            .iter()
            .find(|t| t.0 == self.chosen)
            .map_or(0.0, |t| t.1)
    }
}

/// Times every eligible variant of every distinct shape in `shapes` and picks the fastest of each.
/// `progress` is called once per shape with its result.
pub fn tune(
    ctx: &GpuContext,
    shapes: &[TuneKey],
    mut progress: impl FnMut(&ShapeResult),
) -> Result<Vec<ShapeResult>> {
    let mut seen = vec![];
    let mut out = vec![];
    for s in shapes {
        if seen.contains(s) {
            continue;
        }
        seen.push(*s);
        let Some(r) = tune_shape_until(ctx, s, None)? else {
            continue;
        };
        progress(&r);
        out.push(r);
    }
    Ok(out)
}

/// [`tune`] within `budget`: the distinct shapes of `shapes` in the order given (most worth it
/// first), each started only while the time spent plus the longest shape so far fits the budget,
/// and given up (the shape left untuned) when the budget runs out while it is measured, so the
/// budget is overrun by at most one measurement. The shapes not tuned are not in the result.
pub fn tune_within(
    ctx: &GpuContext,
    shapes: &[TuneKey],
    budget: std::time::Duration,
    mut progress: impl FnMut(&ShapeResult),
) -> Result<Vec<ShapeResult>> {
    let start = Instant::now();
    let deadline = start + budget;
    let mut longest = std::time::Duration::ZERO;
    let mut out: Vec<ShapeResult> = vec![];
    for s in shapes {
        if out.iter().any(|r| r.shape == *s) {
            continue;
        }
        if start.elapsed() + longest > budget {
            break;
        }
        let t = Instant::now();
        let Some(r) = tune_shape_until(ctx, s, Some(deadline))? else {
            break;
        };
        longest = longest.max(t.elapsed());
        progress(&r);
        out.push(r);
    }
    Ok(out)
}

/// Rows of the first slice of `shape`: about [`slice_flops`], at most the input, at least and a
/// multiple of 2, or of 4 for 3×3 stride-1 shapes (the F(4×4) Winograd's output tiles are 4 rows: a
/// 2-row slice would make it compute twice the rows the layer has per row it is timed on).
fn first_rows(shape: &TuneKey) -> usize {
    let unit = if winograd_shape(shape) {
        F4_OUT_TILE
    } else {
        2
    };
    let rows = (slice_flops(shape) / shape.flops_per_row().max(1)) as usize;
    (rows.max(unit).next_multiple_of(unit)).min(shape.conv.in_h)
}

/// A shape the F(4×4) Winograd computes (3×3 stride 1).
fn winograd_shape(shape: &TuneKey) -> bool {
    shape.conv.is_3x3_s1()
}

/// About how many floating-point operations the slice of `shape` does: [`TUNE_FLOPS`], times
/// [`WINOGRAD_SLICE_FACTOR`] for 3×3 stride-1 shapes.
fn slice_flops(shape: &TuneKey) -> u64 {
    if winograd_shape(shape) {
        TUNE_FLOPS * WINOGRAD_SLICE_FACTOR
    } else {
        TUNE_FLOPS
    }
}

/// Columns of the slice: the input's, unless two rows of it are over twice [`slice_flops`] (then about
/// that budget, a multiple of 128 and at least [`MIN_SLICE_COLS`]).
fn slice_cols(shape: &TuneKey, rows: usize) -> usize {
    let flops = shape.flops_per_row() * rows as u64;
    let budget = slice_flops(shape);
    let in_w = shape.conv.in_w;
    if flops <= 2 * budget {
        return in_w;
    }
    let cols = (in_w as u64 * budget / flops) as usize;
    cols.next_multiple_of(128).clamp(MIN_SLICE_COLS, in_w)
}

/// Times every variant of `shape` that the adapter runs and picks the fastest; given up (`None`)
/// when `deadline` passes before its last measurement (never without one).
fn tune_shape_until(
    ctx: &GpuContext,
    shape: &TuneKey,
    deadline: Option<Instant>,
) -> Result<Option<ShapeResult>> {
    let late = || deadline.is_some_and(|d| Instant::now() > d);
    let variants: Vec<ConvVariant> = shape
        .variants()
        .into_iter()
        .filter(|v| v.available_on(ctx, shape.precision))
        .collect();
    let mut rows = first_rows(shape);
    let cols = slice_cols(shape, rows);
    let mut bench = SliceBench::new(ctx, shape, rows, cols)?;
    // Grow the slice while the device is so fast that one dispatch says little.
    while rows < shape.conv.in_h && bench.once(ctx, ConvVariant::Direct)? < MIN_SLICE_MS {
        rows = (rows * 2).min(shape.conv.in_h);
        bench = SliceBench::new(ctx, shape, rows, cols)?;
    }
    if late() {
        return Ok(None);
    }
    let calls = variants
        .iter()
        .map(|&v| bench.call(ctx, v))
        .collect::<Result<Vec<_>>>()?;
    // Preparing a call runs a variant's device self-check where it has one; one that failed is
    // no longer available (its calls would time the fallback kernel under its name).
    let (variants, calls): (Vec<ConvVariant>, Vec<ConvCall>) = variants
        .into_iter()
        .zip(calls)
        .filter(|(v, _)| v.available_on(ctx, shape.precision))
        .unzip();
    let mut times: Vec<(ConvVariant, f64)> = variants.iter().map(|&v| (v, f64::MAX)).collect();
    for _ in 0..ROUNDS {
        for (t, call) in times.iter_mut().zip(&calls) {
            if late() {
                return Ok(None);
            }
            t.1 = t.1.min(SliceBench::measure(ctx, call)?);
        }
    }
    let chosen = times
        .iter()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(ConvVariant::Direct, |t| t.0);
    Ok(Some(ShapeResult {
        shape: *shape,
        rows,
        cols,
        times,
        chosen,
    }))
}

/// Random data of one slice of a shape, on the device.
struct SliceBench {
    shape: TuneKey,
    rows: usize,
    cols: usize,
    pipes: ConvPipelines,
    weight: Vec<f32>,
    bias: Vec<f32>,
    input: wgpu::Buffer,
    output: wgpu::Buffer,
}

impl SliceBench {
    fn new(ctx: &GpuContext, shape: &TuneKey, rows: usize, cols: usize) -> Result<SliceBench> {
        let (s, precision) = (shape.conv.with_input(rows, cols), shape.precision);
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = |n: usize, scale: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 7;
                    seed ^= seed << 17;
                    ((seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * scale
                })
                .collect()
        };
        let weight = rnd(s.weight_len(), 0.1);
        let bias = rnd(s.cout, 0.1);
        let x = rnd(s.input_len(), 1.0);
        let input = upload_blocked(
            ctx,
            "tune input",
            precision,
            &to_blocked(&x, s.cin, rows, cols),
        );
        let output = ctx.storage_buffer(
            "tune output",
            activation_bytes(precision, s.cout, s.out_h(), s.out_w()),
            wgpu::BufferUsages::empty(),
        );
        Ok(SliceBench {
            shape: *shape,
            rows,
            cols,
            pipes: ConvPipelines::new(ctx, precision)?,
            weight,
            bias,
            input,
            output,
        })
    }

    /// Milliseconds of `reps` dispatches of `call` in one pass, waited for.
    fn run(ctx: &GpuContext, call: &ConvCall, reps: usize) -> Result<f64> {
        let t = Instant::now();
        ctx.submit_pass("fidnet tune", |pass| {
            for _ in 0..reps {
                call.encode(pass);
            }
        });
        ctx.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::wgpu("waiting for a tuning run", e))?;
        Ok(t.elapsed().as_secs_f64() * 1e3 / reps as f64)
    }

    fn call(&self, ctx: &GpuContext, v: ConvVariant) -> Result<ConvCall> {
        let (s, precision) = (&self.shape.conv, self.shape.precision);
        let layer = LayerWeights {
            weight_oihw: &self.weight,
            bias: Some(&self.bias),
            cout: s.cout,
            cin: s.cin,
            kernel: s.kernel,
        };
        let w = ConvWeights::upload_for(ctx, precision, v, &layer)?;
        self.pipes.prepare(
            ctx,
            &w,
            &ConvArgs {
                input: &self.input,
                in_channels: (0, s.cin),
                in_h: self.rows,
                in_w: self.cols,
                output: &self.output,
                out_channels: (0, s.cout),
                residual: None,
                stride: s.stride,
                leaky: true,
                accumulate: false,
                epilogue: true,
            },
        )
    }

    /// One dispatch of `v` (after one to compile and warm up).
    fn once(&self, ctx: &GpuContext, v: ConvVariant) -> Result<f64> {
        let call = self.call(ctx, v)?;
        Self::run(ctx, &call, 1)?;
        Self::run(ctx, &call, 1)
    }

    /// Milliseconds per dispatch of `call`: one dispatch, or as many as fill about [`MEASURE_MS`] when
    /// one is shorter.
    fn measure(ctx: &GpuContext, call: &ConvCall) -> Result<f64> {
        let first = Self::run(ctx, call, 1)?;
        let reps = (MEASURE_MS / first.max(1e-3)).ceil() as usize;
        if reps <= 1 {
            return Ok(first);
        }
        Ok(first.min(Self::run(ctx, call, reps.min(50))?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::device::precision::Precision;
    use crate::model::shape::ConvShape;

    fn shape(kernel: usize, cin: usize) -> TuneKey {
        TuneKey {
            conv: ConvShape {
                kernel,
                stride: 1,
                cin,
                cout: 128,
                in_h: 64,
                in_w: 2048,
            },
            precision: Precision::F32,
        }
    }

    fn with(s: TuneKey, f: impl FnOnce(&mut ConvShape)) -> TuneKey {
        let mut conv = s.conv;
        f(&mut conv);
        TuneKey { conv, ..s }
    }

    fn result(s: TuneKey, chosen: ConvVariant) -> ShapeResult {
        ShapeResult {
            shape: s,
            rows: 2,
            cols: 256,
            times: vec![(ConvVariant::Direct, 2.0), (chosen, 1.0)],
            chosen,
        }
    }

    #[test]
    fn cache_round_trips_per_adapter_and_later_entries_win() {
        let dir = std::env::temp_dir().join(format!("fidnet-tune-test-{}", std::process::id()));
        let path = dir.join("sub").join("tune.tsv");
        let (a, b) = (shape(3, 128), shape(1, 512));
        let mut cache = TuneCache::default();
        cache.update("gpu A", &[result(a, ConvVariant::Winograd2)]);
        cache.update("gpu B", &[result(a, ConvVariant::Direct64)]);
        cache.update(
            "gpu A",
            &[
                result(a, ConvVariant::Winograd2Reg),
                result(b, ConvVariant::Direct64),
            ],
        );
        cache.save(&path).unwrap();
        let back = TuneCache::load(&path).unwrap();
        let ta = back.table("gpu A");
        assert_eq!(ta.choose(&a), Some(ConvVariant::Winograd2Reg));
        assert_eq!(ta.choose(&b), Some(ConvVariant::Direct64));
        assert_eq!(back.table("gpu B").choose(&a), Some(ConvVariant::Direct64));
        assert_eq!(back.table("gpu B").choose(&b), None);
        assert!(back.table("gpu C").is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn cache_skips_unknown_variants_and_rejects_malformed_lines() {
        let dir = std::env::temp_dir().join(format!("fidnet-tune-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("tune.tsv");
        std::fs::write(&path, "# c\ngpu\tk3s1 1>1 2x2 f32\tfuture-kernel\t1.0\n").unwrap();
        assert!(TuneCache::load(&path).unwrap().table("gpu").is_empty());
        std::fs::write(&path, "gpu\tk3s1 1>1 2x2 f32\n").unwrap();
        assert!(matches!(TuneCache::load(&path), Err(Error::Format { .. })));
        assert!(TuneCache::load(&dir.join("missing.tsv"))
            .unwrap()
            .file
            .lines
            .is_empty());
        // A line of another device or of a variant this build does not know survives a save.
        let foreign = "cpu X | avx2 | f32 | cpu kernels v1\tk3s1 8>8 4x4\tf6x24\t1.000\n";
        std::fs::write(&path, format!("gpu\tk3s1 1>1 2x2 f32\tfuture-kernel\t1.0\n{foreign}"))
            .unwrap();
        TuneCache::load(&path).unwrap().save(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("future-kernel") && text.contains(foreign), "{text}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn variants_and_slices_follow_the_shape() {
        let s3 = shape(3, 512);
        assert_eq!(s3.variants().len(), 8);
        assert!(s3.variants().contains(&ConvVariant::WinogradF4Gemm));
        assert!(s3.variants().contains(&ConvVariant::Subgroup));
        assert!(s3.variants().contains(&ConvVariant::WinogradF4Subgroup));
        let s16 = TuneKey {
            precision: Precision::F16,
            ..s3
        };
        assert_eq!(s16.variants().len(), 10);
        let s2 = with(s3, |c| c.stride = 2);
        assert_eq!(
            s2.variants(),
            vec![
                ConvVariant::Direct,
                ConvVariant::Direct64,
                ConvVariant::Direct16x8,
                ConvVariant::Subgroup
            ]
        );
        // 512→128 3×3 at width 2048 is 2.4 GFLOP a row: the slice is the 4-row minimum of 3×3
        // stride-1 shapes (one F(4×4) tile row), cut to 128·k columns of about 8·TUNE_FLOPS.
        assert_eq!(first_rows(&s3), 4);
        assert_eq!(slice_cols(&s3, 4), 1024);
        // 128→128 is 0.6 GFLOP a row: 8 whole rows (a multiple of 4) are about 8·TUNE_FLOPS.
        let s128 = with(s3, |c| c.cin = 128);
        assert_eq!((first_rows(&s128), slice_cols(&s128, 8)), (8, 2048));
        // Other shapes keep the 2-row minimum.
        assert_eq!(first_rows(&s2), 2);
        let small = with(s3, |c| {
            c.cin = 8;
            c.cout = 64;
            c.kernel = 1;
        });
        assert_eq!(first_rows(&small), 64);
        // The 32-channel tile is timed on narrow layers only.
        assert!(small.variants().contains(&ConvVariant::Direct32));
        assert!(!s2.variants().contains(&ConvVariant::Direct32));
        assert_eq!(s3.key(), "k3s1 512>128 64x2048 f32");
    }
}
