//! The whole job for one scan: projection → input tensor → network → argmax → a label per point,
//! on the CPU reference or on a GPU, with the time of each stage.

use std::path::PathBuf;
use std::sync::{Arc, RwLock};
use std::time::Instant;

use crate::cpu::{CpuExecutor, CpuForward, CpuPrecision, CpuSetup, FeatureMap, PreparedCpu};
use crate::error::{Error, Result};
use crate::gpu::conv::Precision;
use crate::gpu::frame::segmenter::{Segmenter, SegmenterOptions};
use crate::gpu::GpuContext;
use crate::io::scan::Scan;
use crate::model::Model;
use crate::sensor::Sensor;
use crate::stages::postprocess::{PostInput, PostProcess};
use crate::stages::projection::{build_input, project, InputTensor, Projection, NOT_PROJECTED};

/// The result of segmenting one scan.
#[derive(Clone, Debug)]
pub struct Segmentation {
    /// The projection (range image and per-point pixel indices).
    pub projection: Projection,
    /// Learning class (0–19) per pixel, H×W.
    pub pixel_labels: Vec<u32>,
    /// Learning class per input point (0 for points left out of the image).
    pub point_labels: Vec<u32>,
    /// Logits `[classes][H][W]`, when asked for.
    pub logits: Option<FeatureMap>,
    /// (stage, milliseconds) in execution order.
    pub times: Vec<(String, f64)>,
}

/// Where the network runs.
#[derive(Debug)]
enum Backend {
    Cpu(Box<PreparedCpu>),
    Gpu {
        ctx: Box<GpuContext>,
        /// Replaced by a larger one when a scan exceeds its capacity (see [`capacity_for`]).
        seg: RwLock<Arc<Segmenter>>,
        precision: Precision,
    },
}

/// Where [`Pipeline::open`] runs the pipeline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceChoice {
    /// A GPU when one that is not a CPU rasteriser (lavapipe, SwiftShader) is found, else the CPU.
    #[default]
    Auto,
    /// The GPU (an error without one).
    Gpu,
    /// The CPU.
    Cpu,
}

/// The precision asked of [`Pipeline::open`]; what it means depends on where the pipeline runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PrecisionChoice {
    /// f32 everywhere.
    #[default]
    F32,
    /// f16 activation storage on the GPU (an error on `DeviceChoice::Cpu`; moot on the CPU fallback
    /// of `Auto`).
    F16,
    /// bf16 GEMMs on the CPU's bf16 kernel (CPU only; refused with `Auto`).
    Bf16,
}

impl PrecisionChoice {
    /// The GPU precision.
    pub fn gpu(self) -> Result<Precision> {
        match self {
            PrecisionChoice::F32 => Ok(Precision::F32),
            PrecisionChoice::F16 => Ok(Precision::F16),
            PrecisionChoice::Bf16 => Err(Error::InvalidSetting(
                "--precision bf16 runs on the CPU only (--device cpu, or bench --cpu)".into(),
            )),
        }
    }

    /// The CPU precision (bf16 on the CPU's best bf16 kernel; an error where it has none).
    pub fn cpu(self) -> Result<CpuPrecision> {
        match self {
            PrecisionChoice::F32 => Ok(CpuPrecision::F32),
            PrecisionChoice::F16 => Err(Error::InvalidSetting(
                "--precision f16 is GPU activation storage; on the CPU use f32 or bf16".into(),
            )),
            PrecisionChoice::Bf16 => CpuPrecision::bf16(),
        }
    }
}

/// Where a pipeline's kernel choices come from.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum TuneSource {
    /// The tune cache `fidnet tune` writes by default: the GPU's
    /// ([`crate::gpu::conv::tune::default_cache_path`]) or the CPU's ([`cpu_cache_path`]).
    #[default]
    DefaultCache,
    /// This tune cache file (for either device: each keys its lines by its own device).
    Cache(PathBuf),
    /// None: the default kernels.
    Defaults,
}

/// Points a GPU segmenter is sized for unless asked otherwise.
pub const DEFAULT_GPU_CAPACITY: u32 = 200_000;

/// The one capacity rule: room for `points` points, at least [`DEFAULT_GPU_CAPACITY`], at most
/// [`crate::limits::MAX_SCAN_POINTS`].
pub fn capacity_for(points: u64) -> u32 {
    points.clamp(
        DEFAULT_GPU_CAPACITY as u64,
        crate::limits::MAX_SCAN_POINTS as u64,
    ) as u32
}

/// [`capacity_for`] the largest of `files` by size (12 bytes a point is the densest format).
pub fn capacity_for_files(files: &[PathBuf]) -> u32 {
    let most = files
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len() / 12 + 1)
        .max()
        .unwrap_or(0);
    capacity_for(most)
}

/// Everything [`Pipeline::open`] decides.
#[derive(Clone, Debug, Default)]
pub struct OpenOptions {
    /// Where to run.
    pub device: DeviceChoice,
    /// GPU adapter whose name contains this (else the best one).
    pub adapter: Option<String>,
    /// Precision.
    pub precision: PrecisionChoice,
    /// The CPU executor (with `DeviceChoice::Cpu` and on `Auto`'s CPU fallback).
    pub cpu_executor: CpuExecutor,
    /// From pixel labels to point labels.
    pub post: PostProcess,
    /// The GPU's kernel choices.
    pub tune: TuneSource,
    /// Points per frame the GPU segmenter is first sized for (0: [`DEFAULT_GPU_CAPACITY`]); a
    /// larger scan replaces it by one of [`capacity_for`] its points plus a quarter.
    pub capacity: u32,
}

/// What [`Pipeline::open`] made, with notes for the user (e.g. an ignored tune cache).
#[derive(Debug)]
pub struct Opened {
    /// The pipeline.
    pub pipeline: Pipeline,
    /// One line each, to show as warnings.
    pub notes: Vec<String>,
}

/// Makes `ctx` follow the tune cache of `source`; a damaged cache is a note, not an error (the
/// default kernels are used).
pub fn follow_tune_cache(ctx: &mut GpuContext, source: &TuneSource) -> Option<String> {
    let path = match source {
        TuneSource::Defaults => return None,
        TuneSource::Cache(p) => p.clone(),
        // No cache directory (HOME unset): nothing was tuned, the default kernels it is.
        TuneSource::DefaultCache => crate::gpu::conv::tune::default_cache_path()?,
    };
    let e = crate::gpu::conv::tune::use_cache(ctx, &path).err()?;
    Some(format!(
        "ignoring the tune cache: {e}; using the default kernels"
    ))
}

/// The CPU tune cache `fidnet tune --device cpu` writes by default (`cpu-tune.tsv` in fidnet's
/// cache directory).
pub fn cpu_cache_path() -> Option<PathBuf> {
    crate::io::tune_file::cache_path(crate::cpu::fast::tune::CPU_CACHE_NAME)
}

/// The fast CPU executor's tuned choices for this CPU, its vector path and `precision` at the
/// sensor's frame size, from the cache `source` names (none stored, or no cache: `None`); a
/// damaged cache is an error.
pub fn cpu_tuning(
    source: &TuneSource,
    sensor: &Sensor,
    precision: CpuPrecision,
) -> Result<Option<crate::cpu::fast::tune::CpuTuning>> {
    use crate::cpu::fast::tune;
    let path = match source {
        TuneSource::Defaults => return Ok(None),
        TuneSource::Cache(p) => p.clone(),
        TuneSource::DefaultCache => match cpu_cache_path() {
            Some(p) => p,
            None => return Ok(None),
        },
    };
    let file = crate::io::tune_file::TuneFile::load(&path)?;
    let options = precision.fast_options();
    let frame = (sensor.height as usize, sensor.width as usize);
    let t = tune::CpuTuning::from_file(&file, &tune::cpu_key(&options), frame);
    Ok((!t.choices.is_empty()).then_some(t))
}

/// A model and sensor set up on one device, reused for many scans.
#[derive(Debug)]
pub struct Pipeline {
    model: Model,
    sensor: Sensor,
    post: PostProcess,
    backend: Backend,
    /// What opening it had to tell the user (e.g. an ignored CPU tune cache).
    notes: Vec<String>,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Pipeline {
    /// On the CPU with the fast executor (the default of `segment --device cpu`).
    pub fn cpu(model: Model, sensor: Sensor, post: PostProcess) -> Result<Pipeline> {
        Self::cpu_with(model, sensor, post, CpuExecutor::Fast)
    }

    /// On the CPU with the executor chosen.
    pub fn cpu_with(
        model: Model,
        sensor: Sensor,
        post: PostProcess,
        executor: CpuExecutor,
    ) -> Result<Pipeline> {
        let setup = CpuSetup {
            executor,
            ..CpuSetup::default()
        };
        Self::cpu_setup(model, sensor, post, setup)
    }

    /// On the CPU with the executor and precision chosen (bf16 where the CPU lacks it is an error).
    pub fn cpu_setup(
        model: Model,
        sensor: Sensor,
        post: PostProcess,
        setup: CpuSetup,
    ) -> Result<Pipeline> {
        sensor.validate()?;
        post.validate()?;
        let prepared = PreparedCpu::with_setup(setup, &model)?;
        Ok(Pipeline {
            model,
            sensor,
            post,
            backend: Backend::Cpu(Box::new(prepared)),
            notes: vec![],
        })
    }

    /// How many layers of the CPU executor run a tuned kernel choice, when on the CPU.
    pub fn cpu_tuned_layers(&self) -> Option<usize> {
        match &self.backend {
            Backend::Cpu(c) => Some(c.tuned_layers()),
            Backend::Gpu { .. } => None,
        }
    }

    /// The CPU executor, when on the CPU.
    pub fn cpu_executor(&self) -> Option<CpuExecutor> {
        match &self.backend {
            Backend::Cpu(c) => Some(c.executor()),
            Backend::Gpu { .. } => None,
        }
    }

    /// The CPU precision, when on the CPU.
    pub fn cpu_precision(&self) -> Option<CpuPrecision> {
        match &self.backend {
            Backend::Cpu(c) => Some(c.precision()),
            Backend::Gpu { .. } => None,
        }
    }

    /// The whole pipeline on the GPU `ctx` (projection to post-processing in one submission), for
    /// scans of up to `capacity` points.
    pub fn gpu(
        ctx: &GpuContext,
        model: Model,
        sensor: Sensor,
        post: PostProcess,
        precision: Precision,
        capacity: u32,
    ) -> Result<Pipeline> {
        let opts = SegmenterOptions {
            precision,
            post,
            capacity,
        };
        let seg = Segmenter::new(ctx, &model, &sensor, &opts)?;
        Ok(Pipeline {
            model,
            sensor,
            post,
            backend: Backend::Gpu {
                ctx: Box::new(ctx.clone()),
                seg: RwLock::new(Arc::new(seg)),
                precision,
            },
            notes: vec![],
        })
    }

    /// The library's front door: opens the pipeline `options` describe — the device (`Auto` takes
    /// a GPU that is not a CPU rasteriser, else the CPU with `options.cpu_executor`), the precision
    /// for it, the tune cache, the GPU capacity. Front ends (`fidnet segment`, `bag`, `node`, Python)
    /// all open their pipeline here.
    pub fn open(model: Model, sensor: Sensor, options: &OpenOptions) -> Result<Opened> {
        let mut notes = vec![];
        let mut tune = |ctx: &mut GpuContext, _: &Model, _: &Sensor, _: Precision| {
            notes.extend(follow_tune_cache(ctx, &options.tune));
            Ok(())
        };
        let mut pipeline = Self::open_with(model, sensor, options, &mut tune)?;
        notes.append(&mut pipeline.notes);
        Ok(Opened { pipeline, notes })
    }

    /// What opening the pipeline had to tell the user, one line each (e.g. an ignored CPU tune
    /// cache; [`Pipeline::open`] moves them into [`Opened::notes`]).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// [`Pipeline::open`] with `tune` instead of `options.tune` setting the GPU context's kernel
    /// choices (the CLI measures them there with `--tune`).
    pub fn open_with(
        model: Model,
        sensor: Sensor,
        options: &OpenOptions,
        tune: &mut dyn FnMut(&mut GpuContext, &Model, &Sensor, Precision) -> Result<()>,
    ) -> Result<Pipeline> {
        let post = options.post;
        let capacity = match options.capacity {
            0 => DEFAULT_GPU_CAPACITY,
            c => c,
        };
        let mut gpu = |mut ctx: GpuContext, model: Model, sensor: Sensor| {
            let precision = options.precision.gpu()?;
            tune(&mut ctx, &model, &sensor, precision)?;
            Pipeline::gpu(&ctx, model, sensor, post, precision, capacity)
        };
        let cpu = |model, sensor: Sensor, precision: CpuPrecision| {
            // A damaged cache is not worth failing a run for: say so and use the defaults.
            let (tuning, note) = match cpu_tuning(&options.tune, &sensor, precision) {
                Ok(t) => (t, None),
                Err(e) => (
                    None,
                    Some(format!(
                        "ignoring the CPU tune cache: {e}; using the default kernels"
                    )),
                ),
            };
            let setup = CpuSetup {
                executor: options.cpu_executor,
                precision,
                tuning: tuning.map(Arc::new),
            };
            let mut p = Pipeline::cpu_setup(model, sensor, post, setup)?;
            p.notes.extend(note);
            Ok(p)
        };
        let adapter = options.adapter.as_deref();
        match options.device {
            DeviceChoice::Cpu => cpu(model, sensor, options.precision.cpu()?),
            DeviceChoice::Gpu => {
                options.precision.gpu()?;
                gpu(GpuContext::new(adapter)?, model, sensor)
            }
            DeviceChoice::Auto => {
                if options.precision == PrecisionChoice::Bf16 {
                    return Err(Error::InvalidSetting(
                        "--precision bf16 runs on the CPU only: add --device cpu".into(),
                    ));
                }
                match GpuContext::new(adapter) {
                    Ok(ctx) if !ctx.is_cpu_adapter() => gpu(ctx, model, sensor),
                    // f16 is GPU storage: moot on the CPU fallback.
                    _ => cpu(model, sensor, CpuPrecision::F32),
                }
            }
        }
    }

    /// The GPU segmenter for a scan of `n` points: when the current one holds fewer, one of
    /// [`capacity_for`] `n + n/4` points replaces it (and serves the following scans).
    fn segmenter_for(&self, n: usize) -> Result<Option<Arc<Segmenter>>> {
        let Backend::Gpu {
            ctx,
            seg,
            precision,
        } = &self.backend
        else {
            return Ok(None);
        };
        let current = seg.read().unwrap_or_else(|e| e.into_inner()).clone();
        if n <= current.capacity() as usize {
            return Ok(Some(current));
        }
        let mut guard = seg.write().unwrap_or_else(|e| e.into_inner());
        if n <= guard.capacity() as usize {
            return Ok(Some(guard.clone()));
        }
        let capacity = capacity_for(n as u64 + n as u64 / 4);
        if capacity <= guard.capacity() {
            // Past the scan limit: the segmenter refuses the scan (no rebuild per scan).
            return Ok(Some(guard.clone()));
        }
        let opts = SegmenterOptions {
            precision: *precision,
            post: self.post,
            capacity,
        };
        let fresh = Arc::new(Segmenter::new(ctx, &self.model, &self.sensor, &opts)?);
        *guard = fresh.clone();
        Ok(Some(fresh))
    }

    /// The GPU segmenter in use (`None` on the CPU).
    pub fn segmenter(&self) -> Option<Arc<Segmenter>> {
        match &self.backend {
            Backend::Gpu { seg, .. } => Some(seg.read().unwrap_or_else(|e| e.into_inner()).clone()),
            Backend::Cpu(_) => None,
        }
    }

    /// The GPU context, when on a GPU.
    pub fn gpu_context(&self) -> Option<&GpuContext> {
        match &self.backend {
            Backend::Gpu { ctx, .. } => Some(ctx),
            Backend::Cpu(_) => None,
        }
    }

    /// The convolution kernel variant of every GPU layer (tuned or default); empty on the CPU.
    pub fn kernel_variants(&self) -> Vec<crate::gpu::network::VariantRow> {
        match &self.backend {
            Backend::Gpu { seg, .. } => {
                let seg = seg.read().unwrap_or_else(|e| e.into_inner());
                seg.network().variant_rows()
            }
            Backend::Cpu(_) => vec![],
        }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The sensor setting.
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// The post-processing method.
    pub fn post(&self) -> PostProcess {
        self.post
    }

    /// Segments one scan: a learning class for every point (post-processed), the pixel classes, the
    /// projection (for counts and pictures; on a GPU as the GPU computed it), and the time of each stage.
    pub fn segment(&self, scan: &Scan, want_logits: bool) -> Result<Segmentation> {
        crate::io::scan::check_rings(scan, &self.sensor)?;
        let mut times = vec![];
        match &self.backend {
            Backend::Cpu(cpu) => {
                let frame = run_cpu(&self.model, cpu, &self.sensor, &self.post, scan, false)?;
                Ok(Segmentation {
                    projection: frame.projection,
                    pixel_labels: frame.forward.labels,
                    point_labels: frame.point_labels,
                    logits: want_logits.then_some(frame.forward.logits),
                    times: frame.times,
                })
            }
            Backend::Gpu { .. } => {
                let seg = self
                    .segmenter_for(scan.points.len())?
                    .ok_or_else(|| Error::Internal("a GPU pipeline has a segmenter".into()))?;
                let t = Instant::now();
                // The GPU kernels read raw intensities; give them the values the CPU projects.
                let scan = scan.with_usable_intensities();
                let frame = seg.segment(&scan)?;
                let wall = ms(t);
                crate::stages::projection::ensure_usable(
                    &scan,
                    frame.projection.stats.filled_pixels,
                )?;
                if frame.non_finite {
                    let input = build_input(
                        &frame.projection,
                        &self.sensor,
                        self.model.net.wants_normals(),
                    );
                    return Err(non_finite(&self.model, &input, &scan));
                }
                if let Some(st) = frame.stage_times {
                    for (name, t) in st {
                        times.push((format!("GPU {name}"), t));
                    }
                }
                times.push((
                    "GPU frame, wall clock (upload → labels read back)".to_string(),
                    wall,
                ));
                let logits = if want_logits {
                    Some(seg.network().read_logits()?)
                } else {
                    None
                };
                Ok(Segmentation {
                    projection: frame.projection,
                    pixel_labels: frame.pixel_labels,
                    point_labels: frame.point_labels,
                    logits,
                    times,
                })
            }
        }
    }
}

/// Everything the CPU path computes for one scan.
#[derive(Clone, Debug)]
pub struct CpuFrame {
    /// The projection.
    pub projection: Projection,
    /// The network input built from it.
    pub input: InputTensor,
    /// The network's output (logits, pixel labels, per-stage times, stage outputs when kept).
    pub forward: CpuForward,
    /// Learning class per input point after post-processing.
    pub point_labels: Vec<u32>,
    /// (stage, milliseconds): projection, fill + normals, the network's stages, post-processing.
    pub times: Vec<(String, f64)>,
}

/// The one CPU orchestration (used by `segment`, `bench --cpu` and `verify`): projection → input
/// tensor → network (on the prepared executor `cpu`) → post-processing, each stage timed.
/// `keep_stages` keeps the stage outputs.
pub fn run_cpu(
    model: &Model,
    cpu: &PreparedCpu,
    sensor: &Sensor,
    post: &PostProcess,
    scan: &Scan,
    keep_stages: bool,
) -> Result<CpuFrame> {
    let mut times = vec![];
    let t = Instant::now();
    let projection = project(scan, sensor)?;
    times.push(("projection".to_string(), ms(t)));
    let t = Instant::now();
    let input = build_input(&projection, sensor, model.net.wants_normals());
    times.push(("fill + normals".to_string(), ms(t)));
    let forward = cpu.forward(model, &input, keep_stages)?;
    if !all_finite(&forward.logits.data) {
        return Err(non_finite(model, &input, scan));
    }
    times.extend(forward.times.iter().cloned());
    let t = Instant::now();
    let point_labels = crate::stages::postprocess::assign(
        post,
        &PostInput::from(&projection),
        &forward.labels,
        model.net.classes,
    );
    times.push((format!("post-processing ({post})"), ms(t)));
    Ok(CpuFrame {
        projection,
        input,
        forward,
        point_labels,
        times,
    })
}

fn all_finite(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// The error for a scan whose logits are not finite, naming the first stage (of the CPU reference,
/// run again with its stage outputs kept: this is the error path only) whose output is not.
pub fn non_finite(model: &Model, input: &InputTensor, scan: &Scan) -> crate::Error {
    let stage = match crate::cpu::forward(model, input, true) {
        Ok(f) => f
            .stages
            .iter()
            .find(|(_, fm)| !all_finite(&fm.data))
            .map(|(name, _)| name.clone())
            .unwrap_or_else(|| "logits".into()),
        Err(e) => return e,
    };
    let input_ok = all_finite(&input.data);
    crate::Error::NonFinite {
        path: scan.source.clone(),
        stage: if input_ok { stage } else { "input".into() },
    }
}

/// Each point takes its pixel's class (reference §6.0, no post-processing); points left out get 0.
pub fn point_labels_from_pixels(p: &Projection, pixel_labels: &[u32]) -> Vec<u32> {
    p.px.iter()
        .zip(&p.py)
        .map(|(&x, &y)| {
            if x == NOT_PROJECTED {
                0
            } else {
                pixel_labels[y as usize * p.width + x as usize]
            }
        })
        .collect()
}
