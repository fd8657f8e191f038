//! The one native player of a frame. Every stage (projector, network, post-processing) yields its
//! steps once, through [`FrameStage::frame_steps`]; native fidnet records a frame by playing those
//! steps into a command encoder here ([`FrameListing::record`]), and the exporter serialises the same
//! list for the browser, so the two hosts replay one description.

use std::borrow::Cow;

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::{FrameListing, FrameStep, FrameValue, Prepared};
use crate::gpu::GpuContext;

/// What the stages of a frame read that differs between frames of one stage: the buffer holding
/// the points and, for a frame whose rows come from ring indices, the ring buffer. The default
/// reads the projector's own point buffer, without rings.
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameSources<'a> {
    /// `vec4<f32>` x, y, z, intensity per point (STORAGE usage); `None`: the projector's own.
    pub points: Option<&'a wgpu::Buffer>,
    /// One u32 ring index per point, when the frame's rows come from rings.
    pub rings: Option<&'a wgpu::Buffer>,
}

/// A stage of the frame: the steps it records, in order, for frames reading `sources` (the point
/// count stays a symbol: [`FrameValue::PointCount`], per-point workgroups and copy sizes).
pub trait FrameStage {
    /// The stage's steps. Their buffers are in the stage's registry ([`GpuContext::registry`]).
    fn frame_steps(&self, sources: &FrameSources<'_>) -> Result<Vec<FrameStep>>;
}

/// Where a played frame writes its timestamps: the k-th pass or copy of the frame, in order, takes
/// slots `base + 2k` (begin) and `base + 2k + 1` (end) of `set`; passes through their timestamp
/// writes, copies through encoder timestamps (`TIMESTAMP_QUERY_INSIDE_ENCODERS`).
#[derive(Clone, Copy, Debug)]
pub struct PassTimestamps<'a> {
    /// The query set.
    pub set: &'a wgpu::QuerySet,
    /// The first slot.
    pub base: u32,
}

/// What one frame fills the listing's symbols with.
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameInputs<'a> {
    /// The frame's point count.
    pub n_points: u32,
    /// The points, for steps that write [`FrameValue::Points`] (`n_points` of them).
    pub points: Option<&'a [[f32; 4]]>,
    /// The ring indices, for steps that write [`FrameValue::Rings`] (`n_points` of them).
    pub rings: Option<&'a [u32]>,
    /// Pass and copy timestamps, or none.
    pub timestamps: Option<PassTimestamps<'a>>,
}

impl FrameListing {
    /// The steps of `stage` for `sources` with the buffers of `ctx`'s registry.
    pub fn of_stage(
        ctx: &GpuContext,
        stage: &impl FrameStage,
        sources: &FrameSources<'_>,
    ) -> Result<FrameListing> {
        Ok(FrameListing::new(ctx, stage.frame_steps(sources)?))
    }

    /// `steps` with the buffers of `ctx`'s registry (which their ids refer to).
    pub fn new(ctx: &GpuContext, steps: Vec<FrameStep>) -> FrameListing {
        FrameListing {
            steps,
            buffers: ctx.registry().map_or_else(Vec::new, |r| r.entries()),
        }
    }

    /// Timestamp slots a played frame writes: two per pass and per copy.
    pub fn timestamp_slots(&self) -> u32 {
        let timed = |s: &&FrameStep| matches!(s, FrameStep::Pass { .. } | FrameStep::Copy { .. });
        2 * self.steps.iter().filter(timed).count() as u32
    }

    /// Plays the frame: queue writes on `ctx`'s queue as they come (they take effect before the
    /// command buffer runs, so submit each frame before playing the next), and everything else
    /// into `encoder`, in order.
    pub fn record(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        inputs: &FrameInputs<'_>,
    ) -> Result<()> {
        let mut slot = inputs.timestamps.map(|t| t.base);
        for (i, step) in self.steps.iter().enumerate() {
            self.record_step(ctx, encoder, inputs, step, &mut slot)
                .map_err(|e| match e {
                    Error::Internal(m) => Error::Internal(format!("frame step {i}: {m}")),
                    e => e,
                })?;
        }
        Ok(())
    }

    fn record_step(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        inputs: &FrameInputs<'_>,
        step: &FrameStep,
        slot: &mut Option<u32>,
    ) -> Result<()> {
        let n = inputs.n_points;
        match step {
            FrameStep::Write {
                buffer,
                label,
                offset,
                value,
            } => {
                let bytes = value_bytes(value, inputs)?;
                if !bytes.is_empty() {
                    let b = self.buffer(*buffer, label)?;
                    ctx.queue.write_buffer(b, *offset, &bytes);
                }
            }
            FrameStep::Clear {
                buffer,
                label,
                offset,
                size,
            } => encoder.clear_buffer(self.buffer(*buffer, label)?, *offset, *size),
            FrameStep::Copy {
                src,
                dst,
                size,
                per_point,
            } => {
                let stamps = self.copy_stamps(ctx, inputs, slot)?;
                if let Some((set, at)) = stamps {
                    encoder.write_timestamp(set, at);
                }
                let bytes = size + per_point * n as u64;
                if bytes > 0 {
                    let (s, d) = (self.buffer(src.0, &src.1)?, self.buffer(dst.0, &dst.1)?);
                    encoder.copy_buffer_to_buffer(s, src.2, d, dst.2, bytes);
                }
                if let Some((set, at)) = stamps {
                    encoder.write_timestamp(set, at + 1);
                }
            }
            FrameStep::Pass { label, dispatches } => {
                let writes = inputs.timestamps.zip(*slot).map(|(t, at)| {
                    *slot = Some(at + 2);
                    wgpu::ComputePassTimestampWrites {
                        query_set: t.set,
                        beginning_of_pass_write_index: Some(at),
                        end_of_pass_write_index: Some(at + 1),
                    }
                });
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(label),
                    timestamp_writes: writes,
                });
                play_dispatches(&mut pass, dispatches, n);
            }
        }
        Ok(())
    }

    /// The query set and first slot of a timed copy (and moves `slot` on), when timed.
    fn copy_stamps<'q>(
        &self,
        ctx: &GpuContext,
        inputs: &FrameInputs<'q>,
        slot: &mut Option<u32>,
    ) -> Result<Option<(&'q wgpu::QuerySet, u32)>> {
        let (Some(t), Some(at)) = (inputs.timestamps, *slot) else {
            return Ok(None);
        };
        if !ctx
            .features
            .contains(wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS)
        {
            return Err(Error::InvalidSetting(
                "timing a frame's copies needs TIMESTAMP_QUERY_INSIDE_ENCODERS".into(),
            ));
        }
        *slot = Some(at + 2);
        Ok(Some((t.set, at)))
    }

    /// The buffer a step names (every buffer of a frame is in its registry).
    fn buffer(
        &self,
        id: Option<crate::gpu::device::dispatch::BufferId>,
        label: &str,
    ) -> Result<&wgpu::Buffer> {
        id.and_then(|id| self.buffers.get(id.0 as usize))
            .map(|e| &e.buffer)
            .ok_or_else(|| Error::Internal(format!("'{label}' is not in the frame's registry")))
    }
}

/// Records `dispatches` into `pass` for a frame of `n_points` points (what a pass step plays).
pub fn play_dispatches(pass: &mut wgpu::ComputePass<'_>, dispatches: &[Prepared], n_points: u32) {
    for d in dispatches {
        d.encode(pass, n_points);
    }
}

/// The bytes a write step writes for this frame.
fn value_bytes<'a>(value: &'a FrameValue, inputs: &FrameInputs<'a>) -> Result<Cow<'a, [u8]>> {
    let n = inputs.n_points as usize;
    let given = |what: &str, len: Option<usize>| match len {
        Some(len) if len == n => Ok(()),
        Some(len) => Err(Error::InvalidSetting(format!(
            "the frame has {n} points but {len} {what}"
        ))),
        None => Err(Error::Internal(format!(
            "the frame writes {what} and none were given"
        ))),
    };
    Ok(match value {
        FrameValue::PointCount => Cow::Owned(inputs.n_points.to_le_bytes().to_vec()),
        FrameValue::Points => {
            given("points", inputs.points.map(<[_]>::len))?;
            Cow::Borrowed(bytemuck::cast_slice(inputs.points.unwrap_or_default()))
        }
        FrameValue::Rings => {
            given("ring indices", inputs.rings.map(<[_]>::len))?;
            Cow::Borrowed(bytemuck::cast_slice(inputs.rings.unwrap_or_default()))
        }
        FrameValue::Bytes(b) => Cow::Borrowed(b.as_slice()),
    })
}
