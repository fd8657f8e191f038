//! The whole job for one scan: projection → input tensor → network → argmax → a label per point,
//! on the CPU reference or on a GPU, with the time of each stage.

use std::time::Instant;

use crate::cpu::FeatureMap;
use crate::error::{Error, Result};
use crate::gpu::conv::Precision;
use crate::gpu::segmenter::{Segmenter, SegmenterOptions};
use crate::gpu::GpuContext;
use crate::model::Model;
use crate::postprocess::{PostInput, PostProcess};
use crate::projection::{build_input, project, Projection, NOT_PROJECTED};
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
    Cpu,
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
    /// The CPU reference.
    pub fn cpu(model: Model, sensor: Sensor, post: PostProcess) -> Result<Pipeline> {
        sensor.validate()?;
        post.validate()?;
        Ok(Pipeline {
            model,
            sensor,
            post,
            backend: Backend::Cpu,
        })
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
            Backend::Cpu => None,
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
        let mut times = vec![];
        match &self.backend {
            Backend::Cpu => {
                let t = Instant::now();
                let projection = project(scan, &self.sensor)?;
                times.push(("projection".to_string(), ms(t)));
                let t = Instant::now();
                let input = build_input(&projection, &self.sensor, self.model.net.in_channels == 8);
                times.push(("fill + normals".to_string(), ms(t)));
                if input.channels != self.model.net.in_channels {
                    return Err(Error::InvalidSetting(format!(
                        "the model takes {} input channels; fidnet builds 8 (with normals) or 5",
                        self.model.net.in_channels
                    )));
                }
                let t = Instant::now();
                let out = crate::cpu::run(crate::cpu::CpuExecutor::Fast, &self.model, &input)?;
                times.push(("network + argmax".to_string(), ms(t)));
                let t = Instant::now();
                let point_labels = crate::postprocess::assign(
                    &self.post,
                    &PostInput::from(&projection),
                    &out.labels,
                    self.model.net.classes,
                );
                times.push((format!("post-processing ({})", self.post), ms(t)));
                Ok(Segmentation {
                    projection,
                    pixel_labels: out.labels,
                    point_labels,
                    logits: want_logits.then_some(out.logits),
                    times,
                })
            }
            Backend::Gpu { seg, .. } => {
                let t = Instant::now();
                let frame = seg.segment(scan)?;
                let wall = ms(t);
                crate::projection::ensure_usable(scan, frame.projection.stats.filled_pixels)?;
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

/// Each point takes its pixel's class (spec §6.0, no post-processing); points left out get 0.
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
