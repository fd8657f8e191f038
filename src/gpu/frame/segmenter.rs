//! The whole pipeline on the GPU, for applications that own the device: points already on the GPU go
//! in, a label per point comes out, all recorded into the caller's command encoder (projection → fill
//! and normals → network → argmax → NLA/KNN) with no CPU round trip. Buffers, pipelines and bind
//! groups are made once at creation, for point counts up to a capacity chosen then.

use crate::error::{Error, Result};
use crate::gpu::conv::Precision;
use crate::gpu::device::dispatch::{
    BufferCategory, BufferEntry, FrameListing, FrameStep, FrameValue,
};
use crate::gpu::device::player::{FrameInputs, FrameSources, FrameStage, PassTimestamps};
use crate::gpu::frame::postprocess::{GpuPostProcess, PostBuffers, PostCall};
use crate::gpu::frame::projection::GpuProjector;
use crate::gpu::network::{GpuNetwork, PlanOptions, StageTimes};
use crate::gpu::{GpuContext, TimestampQueries};
use crate::io::scan::Scan;
use crate::model::Model;
use crate::sensor::Sensor;
use crate::stages::postprocess::PostProcess;
use crate::stages::projection::{Projection, RowSource};

/// How to build a [`Segmenter`].
#[derive(Clone, Debug)]
pub struct SegmenterOptions {
    /// Activation storage precision of the network.
    pub precision: Precision,
    /// Post-processing from pixel labels to point labels.
    pub post: PostProcess,
    /// Largest point count of a frame.
    pub capacity: u32,
}

impl Default for SegmenterOptions {
    fn default() -> Self {
        SegmenterOptions {
            precision: Precision::F32,
            post: PostProcess::Nla,
            capacity: 200_000,
        }
    }
}

/// Labels and intermediate results of one frame read back by [`Segmenter::segment`].
#[derive(Clone, Debug)]
pub struct GpuFrame {
    /// Whether a logit of the frame was NaN or infinite (its labels are then meaningless).
    pub non_finite: bool,
    /// Learning class (0–19) per input point; 0 for points left out of the image.
    pub point_labels: Vec<u32>,
    /// Learning class per pixel (the network's argmax), H×W.
    pub pixel_labels: Vec<u32>,
    /// GPU time per stage in milliseconds (when the adapter has timestamp queries).
    pub stage_times: Option<Vec<(String, f64)>>,
    /// The projection as the GPU computed it (range and idx images, per-point pixels and ranges).
    pub projection: Projection,
}

/// FIDNet on the GPU from points to labels.
///
/// ```no_run
/// use fidnet::gpu::frame::segmenter::{Segmenter, SegmenterOptions};
/// # fn main() -> fidnet::Result<()> {
/// // The application's device and queue (here made by fidnet for brevity).
/// let app = fidnet::gpu::GpuContext::new(None)?;
/// let ctx = fidnet::gpu::GpuContext::from_device(app.device.clone(), app.queue.clone());
/// let model = fidnet::model::Model::load(std::path::Path::new("data/demo_w4.safetensors"))?;
/// let seg = Segmenter::new(&ctx, &model, &fidnet::sensor::Sensor::default(), &SegmenterOptions::default())?;
/// // Convenience path: points from the CPU, labels back to the CPU.
/// let points: Vec<[f32; 4]> = vec![[10.0, 0.5, -1.0, 0.3]; 1000];
/// let labels = seg.segment_points(&points)?;
/// assert_eq!(labels.len(), points.len());
/// // Or record into your own encoder with `seg.encode(&mut encoder, &points_buf, None, n, &labels_buf)`.
/// # Ok(()) }
/// ```
pub struct Segmenter {
    ctx: GpuContext,
    sensor: Sensor,
    projector: GpuProjector,
    net: GpuNetwork,
    post: PostCall,
    labels: wgpu::Buffer,
    staging: wgpu::Buffer,
    capacity: u32,
    timestamps: Option<TimestampQueries>,
    bench: Option<TimestampQueries>,
    upload: wgpu::Buffer,
    lock: std::sync::Mutex<()>,
}

impl std::fmt::Debug for Segmenter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Segmenter")
            .field("sensor", &self.sensor.name)
            .field("capacity", &self.capacity)
            .finish_non_exhaustive()
    }
}

/// How a frame's points arrive and its labels leave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Delivery {
    /// In the application's buffers, which the projection binds; the labels stay in the segmenter's.
    Application,
    /// Written into the projector's point (and ring) buffers.
    Written,
    /// Written into the upload buffer and copied into the projector inside the frame, the labels
    /// copied into the staging buffer at its end (so that the benchmark times both on the GPU).
    Staged,
}

/// Projection passes of a frame (projection, then fill + normals) and post-processing passes.
const PROJECTION_PASSES: u32 = 2;
const POST_PASSES: u32 = 1;

/// Checks the sensor and the capacity; whether the model's input has normals (8 channels) or not (5).
fn check_inputs(model: &Model, sensor: &Sensor, options: &SegmenterOptions) -> Result<bool> {
    sensor.validate()?;
    if options.capacity == 0 {
        return Err(Error::InvalidSetting(
            "segmenter capacity must be at least one point".into(),
        ));
    }
    match model.net.in_channels {
        8 => Ok(true),
        5 => Ok(false),
        c => Err(Error::InvalidSetting(format!(
            "the model takes {c} input channels; fidnet builds 8 (with normals) or 5"
        ))),
    }
}

/// The per-pass timestamps of [`Segmenter::segment`] and the benchmark's (which also times the
/// upload and download copies), where the device has them: two slots per timed step.
fn timestamp_sets(
    ctx: &GpuContext,
    net: &GpuNetwork,
) -> (Option<TimestampQueries>, Option<TimestampQueries>) {
    let passes = PROJECTION_PASSES + net.pass_stages().len() as u32 + POST_PASSES;
    let stages = ctx.timestamp_queries(
        "fidnet segmenter timestamps",
        2 * passes,
        wgpu::Features::TIMESTAMP_QUERY,
    );
    let bench = ctx.timestamp_queries(
        "fidnet bench timestamps",
        2 * (passes + 2),
        wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS,
    );
    (stages, bench)
}

impl Segmenter {
    /// Builds the pipeline for `model` and `sensor` on `ctx` (own device, or the application's via
    /// [`GpuContext::from_device`]).
    pub fn new(
        ctx: &GpuContext,
        model: &Model,
        sensor: &Sensor,
        options: &SegmenterOptions,
    ) -> Result<Segmenter> {
        let with_normals = check_inputs(model, sensor, options)?;
        let (h, w) = (sensor.height as usize, sensor.width as usize);
        let ctx = &ctx.with_registry();
        let projector = GpuProjector::new(ctx, sensor, options.capacity, with_normals)?;
        let plan = PlanOptions {
            precision: options.precision,
            ..Default::default()
        };
        let net = GpuNetwork::new(ctx, model, h, w, &plan, Some(projector.input_buffer()))?;
        let labels = ctx.storage(
            "fidnet point labels",
            options.capacity as u64 * 4,
            BufferCategory::PostProcessing,
        );
        let post_kernels = GpuPostProcess::new(ctx, &options.post, h, w, model.net.classes)?;
        let bufs = PostBuffers {
            pixel: projector.pixel_buffer(),
            unproj_range: projector.unproj_range_buffer(),
            range: projector.range_buffer(),
            pred: net.labels_buffer(),
            out_labels: &labels,
        };
        let post = post_kernels.prepare(ctx, &bufs, options.capacity as usize)?;
        let staging = ctx.create_buffer(
            "fidnet segmenter staging",
            // Point labels, pixels, ranges (per point); pixel labels, range and idx images; the
            // network's non-finite flag.
            3 * (options.capacity as u64 + (h * w) as u64) * 4 + 4,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            BufferCategory::Staging,
        );
        let (timestamps, bench) = timestamp_sets(ctx, &net);
        // Points are staged here and copied into the projector inside the frame, so the benchmark can
        // time the upload on the GPU too.
        let upload = ctx.create_buffer(
            "fidnet upload",
            options.capacity as u64 * 16,
            wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            BufferCategory::Staging,
        );
        Ok(Segmenter {
            bench,
            upload,
            ctx: ctx.clone(),
            sensor: sensor.clone(),
            projector,
            net,
            post,
            labels,
            staging,
            capacity: options.capacity,
            timestamps,
            lock: std::sync::Mutex::new(()),
        })
    }

    /// Records one frame into `encoder`: `points` holds `n_points` × (x, y, z, intensity) f32 (as
    /// `vec4<f32>`, STORAGE usage), `rings` optionally a u32 ring index per point; `out_labels`
    /// (COPY_DST usage) receives a u32 learning class per point (0–19; 0 for points left out of the
    /// image).
    ///
    /// The point count is written with `Queue::write_buffer`, so submit each frame before recording
    /// the next. Only `points`, `rings` and `out_labels` come from the caller; everything else is the
    /// segmenter's own, made at creation.
    pub fn encode(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        points: &wgpu::Buffer,
        rings: Option<&wgpu::Buffer>,
        n_points: u32,
        out_labels: &wgpu::Buffer,
    ) -> Result<()> {
        if n_points > self.capacity {
            return Err(Error::InvalidSetting(format!(
                "{n_points} points exceed the segmenter's capacity of {}",
                self.capacity
            )));
        }
        if !out_labels.usage().contains(wgpu::BufferUsages::COPY_DST) {
            return Err(Error::InvalidSetting(
                "the label buffer needs COPY_DST usage (fidnet copies the labels into it)".into(),
            ));
        }
        if !points.usage().contains(wgpu::BufferUsages::STORAGE)
            || points.size() < n_points as u64 * 16
        {
            return Err(Error::InvalidSetting(format!(
                "the points buffer needs STORAGE usage and {} bytes for {n_points} points",
                n_points as u64 * 16
            )));
        }
        if out_labels.size() < n_points as u64 * 4 {
            return Err(Error::InvalidSetting(format!(
                "the label buffer holds {} bytes, {n_points} labels need {}",
                out_labels.size(),
                n_points as u64 * 4
            )));
        }
        let sources = FrameSources {
            points: Some(points),
            rings,
        };
        let inputs = FrameInputs {
            n_points,
            ..FrameInputs::default()
        };
        self.listing(&sources, Delivery::Application)?
            .record(&self.ctx, encoder, &inputs)?;
        if n_points > 0 {
            encoder.copy_buffer_to_buffer(&self.labels, 0, out_labels, 0, n_points as u64 * 4);
        }
        Ok(())
    }

    /// The steps of one frame on the segmenter's own buffers ([`Segmenter::segment`] without the
    /// read-back): the points (and rings, for a sensor that takes rows from rings) written, the
    /// projector's, the network's and the post-processing's steps, in recording order. It is what
    /// [`Segmenter::segment`] plays, and what the exporter serialises.
    pub fn frame_listing(&self, rings: bool) -> Result<FrameListing> {
        self.listing(&self.own_sources(rings), Delivery::Written)
    }

    /// The frame's steps: the points' delivery, then every stage's [`FrameStage::frame_steps`].
    fn listing(&self, sources: &FrameSources<'_>, delivery: Delivery) -> Result<FrameListing> {
        let pr = &self.projector;
        let mut steps = match delivery {
            Delivery::Application => vec![],
            Delivery::Written => vec![self.write(pr.points_buffer(), FrameValue::Points)],
            Delivery::Staged => vec![self.write(&self.upload, FrameValue::Points)],
        };
        if delivery != Delivery::Application && sources.rings.is_some() {
            steps.push(self.write(pr.rings_buffer(), FrameValue::Rings));
        }
        if delivery == Delivery::Staged {
            steps.push(self.copy_per_point(&self.upload, pr.points_buffer(), 16));
        }
        let stages: [&dyn FrameStage; 3] = [pr, &self.net, &self.post];
        for stage in stages {
            steps.extend(stage.frame_steps(sources)?);
        }
        if delivery == Delivery::Staged {
            steps.push(self.copy_per_point(&self.labels, &self.staging, 4));
        }
        Ok(FrameListing::new(&self.ctx, steps))
    }

    /// The projector's own point buffer, and its ring buffer when the frame has rings.
    fn own_sources(&self, rings: bool) -> FrameSources<'_> {
        FrameSources {
            points: None,
            rings: rings.then_some(self.projector.rings_buffer()),
        }
    }

    /// A queue write of `value` at the start of `buffer` (one of the segmenter's).
    fn write(&self, buffer: &wgpu::Buffer, value: FrameValue) -> FrameStep {
        FrameStep::Write {
            buffer: self.ctx.buffer_id(buffer),
            label: self.ctx.buffer_label(buffer),
            offset: 0,
            value,
        }
    }

    /// A copy of `bytes` per point from the start of `src` to the start of `dst`.
    fn copy_per_point(&self, src: &wgpu::Buffer, dst: &wgpu::Buffer, bytes: u64) -> FrameStep {
        let end = |b: &wgpu::Buffer| (self.ctx.buffer_id(b), self.ctx.buffer_label(b), 0);
        FrameStep::Copy {
            src: end(src),
            dst: end(dst),
            size: 0,
            per_point: bytes,
        }
    }

    /// Fails when `scan` has more points than the capacity; its ring indices, when its rows come
    /// from rings (from the file or an organized layout).
    fn scan_rings(&self, scan: &Scan) -> Result<Option<Vec<u32>>> {
        let n = scan.points.len();
        if n > self.capacity as usize {
            return Err(Error::InvalidSetting(format!(
                "{}: {n} points exceed the segmenter's capacity of {}",
                scan.source.display(),
                self.capacity
            )));
        }
        Ok(RowSource::resolve(scan, &self.sensor)?.ring_u32(n))
    }

    /// Plays the frame of `delivery` for `scan` into `enc`, with `timestamps` (from slot 0).
    fn play_scan(
        &self,
        enc: &mut wgpu::CommandEncoder,
        scan: &Scan,
        delivery: Delivery,
        timestamps: Option<&TimestampQueries>,
    ) -> Result<()> {
        let rings = self.scan_rings(scan)?;
        let listing = self.listing(&self.own_sources(rings.is_some()), delivery)?;
        if let Some(ts) = timestamps.filter(|ts| ts.count != listing.timestamp_slots()) {
            return Err(Error::Internal(format!(
                "{} timestamp slots for a frame that writes {}",
                ts.count,
                listing.timestamp_slots()
            )));
        }
        let inputs = FrameInputs {
            n_points: scan.points.len() as u32,
            points: Some(&scan.points),
            rings: rings.as_deref(),
            timestamps: timestamps.map(|ts| PassTimestamps {
                set: &ts.set,
                base: 0,
            }),
        };
        listing.record(&self.ctx, enc, &inputs)
    }

    /// Convenience: uploads `scan`, runs one frame, and reads the labels back.
    pub fn segment(&self, scan: &Scan) -> Result<GpuFrame> {
        let _g = self.lock.lock().unwrap_or_else(|p| p.into_inner());
        let n = scan.points.len();
        let q = &self.ctx.queue;
        let mut enc = self.ctx.encoder("fidnet frame");
        let timestamps = self.timestamps.as_ref();
        self.play_scan(&mut enc, scan, Delivery::Written, timestamps)?;
        let hw = (self.sensor.height * self.sensor.width) as u64;
        let offset = self.copy_results(&mut enc, n as u64);
        if let Some(ts) = &self.timestamps {
            ts.resolve(&mut enc);
        }
        q.submit(Some(enc.finish()));
        let all: Vec<u32> = self.ctx.map_and_read(&self.staging, offset)?;
        let (n, hw) = (n, hw as usize);
        let floats = |a: &[u32]| a.iter().map(|&b| f32::from_bits(b)).collect::<Vec<f32>>();
        let projection = Projection::from_images(
            scan,
            &self.sensor,
            floats(&all[3 * n + hw..3 * n + 2 * hw]),
            all[3 * n + 2 * hw..3 * n + 3 * hw]
                .iter()
                .map(|&b| b as i32)
                .collect(),
            &all[n..2 * n],
            floats(&all[2 * n..3 * n]),
        );
        let stage_times = self.segment_stage_times()?;
        Ok(GpuFrame {
            non_finite: all[all.len() - 1] != 0,
            point_labels: all[..n].to_vec(),
            pixel_labels: all[3 * n..3 * n + hw].to_vec(),
            stage_times,
            projection,
        })
    }

    /// Copies the frame's results into the staging buffer: labels, pixels and ranges per point, the
    /// label, range and idx images, then the non-finite flag. Returns the bytes copied.
    fn copy_results(&self, enc: &mut wgpu::CommandEncoder, n: u64) -> u64 {
        let hw = (self.sensor.height * self.sensor.width) as u64;
        let nb = n * 4;
        // One read-back: labels, pixels and ranges per point, then the label, range and idx images.
        let pr = &self.projector;
        let parts: [(&wgpu::Buffer, u64); 6] = [
            (&self.labels, nb),
            (pr.pixel_buffer(), nb),
            (pr.unproj_range_buffer(), nb),
            (self.net.labels_buffer(), hw * 4),
            (pr.range_buffer(), hw * 4),
            (pr.idx_buffer(), hw * 4),
        ];
        let mut offset = 0;
        for (buf, bytes) in parts {
            if bytes > 0 {
                enc.copy_buffer_to_buffer(buf, 0, &self.staging, offset, bytes);
            }
            offset += bytes;
        }
        let flag_at = self.net.non_finite_flag_offset();
        enc.copy_buffer_to_buffer(self.net.labels_buffer(), flag_at, &self.staging, offset, 4);
        offset += 4;
        offset
    }

    /// The stage times of the last [`Segmenter::segment`], where the device has timestamps.
    fn segment_stage_times(&self) -> Result<Option<Vec<(String, f64)>>> {
        let Some(ts) = &self.timestamps else {
            return Ok(None);
        };
        let t = ts.read_ms(&self.ctx)?;
        // The summed times of passes a..b.
        let d = |a: u32, b: u32| -> f64 {
            (a..b)
                .map(|p| (t[2 * p as usize + 1] - t[2 * p as usize]).max(0.0))
                .sum()
        };
        let net_end = PROJECTION_PASSES + self.net.pass_stages().len() as u32;
        Ok(Some(vec![
            (
                "projection + fill + normals".to_string(),
                d(0, PROJECTION_PASSES),
            ),
            (
                "network + argmax".to_string(),
                d(PROJECTION_PASSES, net_end),
            ),
            (
                "post-processing".to_string(),
                d(net_end, net_end + POST_PASSES),
            ),
        ]))
    }

    /// One frame for benchmarks: the points are written to a staging buffer, copied to the projector,
    /// and every stage is timestamped (upload, projection, fill + normals, each network pass, post-
    /// processing, download). Returns the labels and (stage, GPU milliseconds) in execution order, or
    /// no times when the adapter lacks `TIMESTAMP_QUERY_INSIDE_ENCODERS`.
    pub fn timed_frame(&self, scan: &Scan) -> Result<(Vec<u32>, StageTimes)> {
        let _g = self.lock.lock().unwrap_or_else(|p| p.into_inner());
        let n = scan.points.len();
        let mut enc = self.ctx.encoder("fidnet timed frame");
        let b = self.bench.as_ref();
        self.play_scan(&mut enc, scan, Delivery::Staged, b)?;
        let passes = self.net.pass_stages();
        if let Some(b) = b {
            b.resolve(&mut enc);
        }
        self.ctx.queue.submit(Some(enc.finish()));
        let labels: Vec<u32> = if n > 0 {
            self.ctx.map_and_read(&self.staging, n as u64 * 4)?
        } else {
            vec![]
        };
        let times = match b {
            Some(b) => self.stage_times(b, &passes)?,
            None => vec![],
        };
        Ok((labels, times))
    }

    /// The stage times of a [`Segmenter::timed_frame`] from its timestamps: upload, projection, fill +
    /// normals, the network's `passes` (a stage in several passes summed), post-processing, download.
    fn stage_times(&self, b: &TimestampQueries, passes: &[String]) -> Result<StageTimes> {
        let t = b.read_ms(&self.ctx)?;
        let d = |i: u32| (t[i as usize + 1] - t[i as usize]).max(0.0);
        let post0 = 6 + 2 * passes.len() as u32;
        let mut times = vec![
            ("upload".to_string(), d(0)),
            ("projection".to_string(), d(2)),
            ("fill + normals".to_string(), d(4)),
        ];
        for (i, stage) in passes.iter().enumerate() {
            let ms = d(6 + 2 * i as u32);
            match times.iter_mut().find(|(s, _)| s == stage) {
                Some(e) => e.1 += ms,
                None => times.push((stage.clone(), ms)),
            }
        }
        times.push(("post-processing".to_string(), d(post0)));
        times.push(("download".to_string(), d(post0 + 2)));
        Ok(times)
    }

    /// Convenience: labels (learning classes) for points x, y, z, intensity given on the CPU.
    pub fn segment_points(&self, points: &[[f32; 4]]) -> Result<Vec<u32>> {
        let scan = Scan {
            points: points.to_vec(),
            ring: None,
            source: "points".into(),
        };
        Ok(self.segment(&scan)?.point_labels)
    }

    /// The network (for logits and stage read-back, memory and FLOP figures).
    pub fn network(&self) -> &GpuNetwork {
        &self.net
    }

    /// The projector (for its buffers).
    pub fn projector(&self) -> &GpuProjector {
        &self.projector
    }

    /// The point capacity.
    pub fn capacity(&self) -> u32 {
        self.capacity
    }

    /// The sensor setting.
    pub fn sensor(&self) -> &Sensor {
        &self.sensor
    }

    /// Bytes of every buffer the segmenter created (projector, network, post-processing, staging,
    /// uniforms, timestamp queries), at their allocated sizes, from its buffer registry.
    pub fn memory_bytes(&self) -> u64 {
        self.memory().iter().map(|(_, b)| b).sum()
    }

    /// [`Segmenter::memory_bytes`] per category.
    pub fn memory(&self) -> Vec<(BufferCategory, u64)> {
        self.ctx
            .registry()
            .map_or_else(Vec::new, |r| r.bytes_by_category())
    }

    /// Where a frame's results lie, for hosts that replay [`Segmenter::frame_listing`]: the per-point
    /// learning classes, the pixel labels (H×W u32) with the non-finite flag word at the given
    /// offset, and the range image (H×W f32).
    pub fn output_buffers(&self) -> (&wgpu::Buffer, &wgpu::Buffer, u64, &wgpu::Buffer) {
        let net = &self.net;
        let flag = net.non_finite_flag_offset();
        (
            &self.labels,
            net.labels_buffer(),
            flag,
            self.projector.range_buffer(),
        )
    }

    /// Every buffer the segmenter created, by id.
    pub fn buffers(&self) -> Vec<BufferEntry> {
        self.ctx.registry().map_or_else(Vec::new, |r| r.entries())
    }
}
