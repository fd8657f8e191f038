//! The whole job for one scan: projection → input tensor → network → argmax → a label per point,
//! on the CPU reference or on a GPU, with the time of each stage.

use std::time::Instant;

use crate::cpu::{CpuExecutor, CpuForward, CpuPrecision, CpuSetup, FeatureMap, PreparedCpu};
use crate::error::Result;
use crate::gpu::conv::Precision;
use crate::gpu::segmenter::{Segmenter, SegmenterOptions};
use crate::gpu::GpuContext;
use crate::model::Model;
use crate::postprocess::{PostInput, PostProcess};
use crate::projection::{build_input, project, InputTensor, Projection, NOT_PROJECTED};
use crate::scan::Scan;
use crate::sensor::Sensor;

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
        seg: Box<Segmenter>,
    },
}

/// A model and sensor set up on one device, reused for many scans.
#[derive(Debug)]
pub struct Pipeline {
    model: Model,
    sensor: Sensor,
    post: PostProcess,
    backend: Backend,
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
        })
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
                seg: Box::new(seg),
            },
        })
    }

    /// The GPU context, when on a GPU.
    pub fn gpu_context(&self) -> Option<&GpuContext> {
        match &self.backend {
            Backend::Gpu { ctx, .. } => Some(ctx),
            Backend::Cpu(_) => None,
        }
    }

    /// The convolution kernel variant of every GPU layer (tuned or default); empty on the CPU.
    pub fn kernel_variants(&self) -> Vec<crate::bench::VariantRow> {
        match &self.backend {
            Backend::Gpu { seg, .. } => crate::bench::variant_rows(seg.network()),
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
        crate::scan::check_rings(scan, &self.sensor)?;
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
            Backend::Gpu { seg, .. } => {
                let t = Instant::now();
                // The GPU kernels read raw intensities; give them the values the CPU projects.
                let scan = scan.with_usable_intensities();
                let frame = seg.segment(&scan)?;
                let wall = ms(t);
                crate::projection::ensure_usable(&scan, frame.projection.stats.filled_pixels)?;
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
    let point_labels = crate::postprocess::assign(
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
