//! The whole job for one scan: projection → input tensor → network → argmax → a label per point,
//! on the CPU reference or on a GPU, with the time of each stage.

use std::time::Instant;

use crate::cpu::FeatureMap;
use crate::error::{Error, Result};
use crate::gpu::conv::Precision;
use crate::gpu::network::{GpuNetwork, PlanOptions};
use crate::gpu::GpuContext;
use crate::model::Model;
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
    Cpu,
    Gpu {
        ctx: Box<GpuContext>,
        net: Box<GpuNetwork>,
    },
}

/// A model and sensor set up on one device, reused for many scans.
#[derive(Debug)]
pub struct Pipeline {
    model: Model,
    sensor: Sensor,
    backend: Backend,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Pipeline {
    /// The CPU reference.
    pub fn cpu(model: Model, sensor: Sensor) -> Result<Pipeline> {
        sensor.validate()?;
        Ok(Pipeline {
            model,
            sensor,
            backend: Backend::Cpu,
        })
    }

    /// The GPU executor on `ctx`, planned for the sensor's image size.
    pub fn gpu(
        ctx: &GpuContext,
        model: Model,
        sensor: Sensor,
        precision: Precision,
    ) -> Result<Pipeline> {
        sensor.validate()?;
        let opts = PlanOptions {
            precision,
            ..Default::default()
        };
        let net = GpuNetwork::new(
            ctx,
            &model,
            sensor.height as usize,
            sensor.width as usize,
            &opts,
            None,
        )?;
        Ok(Pipeline {
            model,
            sensor,
            backend: Backend::Gpu {
                ctx: Box::new(ctx.clone()),
                net: Box::new(net),
            },
        })
    }

    /// True when the network runs on a GPU.
    pub fn is_gpu(&self) -> bool {
        matches!(self.backend, Backend::Gpu { .. })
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

    /// Projects, runs the network and labels every projected point with its pixel's class.
    pub fn segment(&self, scan: &Scan, want_logits: bool) -> Result<Segmentation> {
        let mut times = vec![];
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
        let (pixel_labels, logits) = self.network(&input, want_logits, &mut times)?;
        let point_labels = point_labels_from_pixels(&projection, &pixel_labels);
        Ok(Segmentation {
            projection,
            pixel_labels,
            point_labels,
            logits,
            times,
        })
    }

    fn network(
        &self,
        input: &InputTensor,
        want_logits: bool,
        times: &mut Vec<(String, f64)>,
    ) -> Result<(Vec<u32>, Option<FeatureMap>)> {
        match &self.backend {
            Backend::Cpu => {
                let t = Instant::now();
                let out = crate::cpu::forward(&self.model, input, false)?;
                times.push(("network (CPU)".to_string(), ms(t)));
                Ok((out.labels, want_logits.then_some(out.logits)))
            }
            Backend::Gpu { net, .. } => {
                let t = Instant::now();
                net.upload_input(input)?;
                let (labels, stage_times) = net.run(true)?;
                let wall = ms(t);
                if let Some(st) = stage_times {
                    for (name, t) in st {
                        times.push((format!("GPU {name}"), t));
                    }
                }
                times.push((
                    "network (GPU, wall incl. upload + read-back)".to_string(),
                    wall,
                ));
                let logits = if want_logits {
                    Some(net.read_logits()?)
                } else {
                    None
                };
                Ok((labels, logits))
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
