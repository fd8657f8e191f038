//! What a WebGPU host needs to run fidnet without Rust: each kernel as JSON (its composed WGSL, override
//! constants, entry point, explicit bind-group layout and the WebGPU features it needs), read by the
//! browser runtime in `web/` and by the Tint check of every kernel (`web/test/tint.test.js`); and
//! each frame plan: the steps native fidnet records ([`crate::gpu::frame::segmenter::Segmenter::frame_listing`])
//! serialised with their kernels, buffers and bind groups (`plan.rs`), which the browser and the native
//! plan player ([`player`]) replay.

mod kernels;
mod plan;
pub mod player;

pub use kernels::{
    kernel_json, kernel_labels, kernel_set_json, layout, webgpu_requirements, webgpu_source,
    BindingType, KernelJson, KernelSet, LayoutEntry, WebgpuBindingType,
};
pub use plan::{
    plan_schema, At, BindEntry, BindGroupJson, BufferJson, Dispatch, Logits, LogitsChunk, Output,
    PerPointRule, Plan, Range, Step, Variant, WorkgroupsJson, WriteSymbol,
};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::gpu::shader::kernels::Kernel;

/// The format version of every JSON file this module writes (the runtime refuses others). It reaches
/// the browser runtime through the schema (`plan_schema`: `properties.version.const`), not by copy.
pub const FORMAT_VERSION: u32 = 1;

/// `value` as compact JSON text.
pub fn to_json<T: Serialize>(value: &T) -> Result<String> {
    serde_json::to_string(value).map_err(|e| Error::Internal(format!("writing JSON: {e}")))
}

/// A frame plan for one image size: the JSON a WebGPU host replays and the binary file its buffers'
/// initial contents (packed weights, lookup tables, uniforms) lie in, 256-byte aligned.
#[derive(Debug)]
pub struct ExportedPlan {
    /// The plan (`format: "fidnet-plan"`), as [`Plan`] serialises.
    pub json: String,
    /// The initial contents of every buffer created with contents, at the offsets the plan names.
    pub data: Vec<u8>,
}

/// What a plan variant is for: its name, the WebGPU features it needs, and the subgroup size it was
/// built for (`None`: any).
#[derive(Clone, Debug)]
pub struct VariantSpec {
    /// Shown by the page (`f32`, `f16`).
    pub name: String,
    /// WebGPU features its kernels need.
    pub requires: Vec<&'static str>,
    /// The fixed subgroup size its subgroup kernels were built for.
    pub subgroup_size: Option<u32>,
}

/// Alignment of each buffer's contents in the data file (so a host may map it in place).
pub const DATA_ALIGN: usize = 256;

/// One variant: the frame listing of `seg` (the steps native fidnet records, through
/// [`crate::gpu::frame::segmenter::Segmenter::frame_listing`]) with its kernels, buffers and bind groups;
/// contents are appended to `data`.
pub fn variant_json(
    seg: &crate::gpu::frame::segmenter::Segmenter,
    spec: &VariantSpec,
    capacity: u32,
    data: &mut Vec<u8>,
) -> Result<Variant> {
    let listing = seg.frame_listing(false)?;
    let mut table = FrameTables::new(&listing.buffers);
    let frame = listing
        .steps
        .iter()
        .map(|step| table.step_json(step))
        .collect::<Result<Vec<_>>>()?;
    let kernels = table
        .kernels
        .iter()
        .map(kernel_json)
        .collect::<Result<Vec<_>>>()?;
    let output = output_json(seg, &table)?;
    Ok(Variant {
        name: spec.name.clone(),
        requires: spec.requires.iter().map(|&f| f.to_string()).collect(),
        subgroup_size: spec.subgroup_size,
        max_points: capacity,
        kernels,
        buffers: buffer_table(&listing.buffers, data),
        bind_groups: std::mem::take(&mut table.groups),
        frame,
        output,
    })
}

/// The kernels and bind groups a frame's steps refer to, gathered as the steps are written.
struct FrameTables<'a> {
    buffers: &'a [crate::gpu::device::dispatch::BufferEntry],
    kernels: Vec<Kernel>,
    groups: Vec<BindGroupJson>,
}

impl<'a> FrameTables<'a> {
    fn new(buffers: &'a [crate::gpu::device::dispatch::BufferEntry]) -> Self {
        FrameTables {
            buffers,
            kernels: vec![],
            groups: vec![],
        }
    }

    /// A buffer's index in the table (every buffer of a frame is in the registry).
    fn id(&self, b: Option<crate::gpu::device::dispatch::BufferId>, what: &str) -> Result<u32> {
        b.map(|b| b.0)
            .ok_or_else(|| Error::Internal(format!("{what}: a buffer outside the registry")))
    }

    fn id_of(&self, buffer: &wgpu::Buffer) -> Result<u32> {
        let e = self.buffers.iter().find(|e| e.buffer == *buffer);
        self.id(e.map(|e| e.id), "an output")
    }

    fn step_json(&mut self, step: &crate::gpu::device::dispatch::FrameStep) -> Result<Step> {
        use crate::gpu::device::dispatch::{FrameStep, FrameValue};
        Ok(match step {
            FrameStep::Write {
                buffer,
                label,
                offset,
                value,
            } => {
                let (value, bytes) = match value {
                    FrameValue::Points => (Some(WriteSymbol::Points), None),
                    FrameValue::PointCount => (Some(WriteSymbol::PointCount), None),
                    FrameValue::Rings => {
                        return Err(Error::Internal("ring rows are not exported".into()))
                    }
                    FrameValue::Bytes(b) => (None, Some(b.to_vec())),
                };
                Step::Write {
                    buffer: self.id(*buffer, label)?,
                    offset: *offset,
                    value,
                    bytes,
                }
            }
            FrameStep::Clear {
                buffer,
                label,
                offset,
                size,
            } => {
                let whole = buffer
                    .and_then(|b| self.buffers.get(b.0 as usize))
                    .map_or(0, |e| e.size);
                Step::Clear {
                    buffer: self.id(*buffer, label)?,
                    offset: *offset,
                    size: size.unwrap_or(whole - offset),
                }
            }
            FrameStep::Copy {
                src,
                dst,
                size,
                per_point,
            } => Step::Copy {
                src: self.id(src.0, &src.1)?,
                src_offset: src.2,
                dst: self.id(dst.0, &dst.1)?,
                dst_offset: dst.2,
                size: *size,
                per_point: *per_point,
            },
            FrameStep::Pass { label, dispatches } => Step::Pass {
                label: label.clone(),
                dispatches: self.dispatches_json(dispatches)?,
            },
        })
    }

    /// A pass's dispatches; each adds its bind group (and its kernel, the first time) to the tables.
    fn dispatches_json(
        &mut self,
        dispatches: &[crate::gpu::device::dispatch::Prepared],
    ) -> Result<Vec<Dispatch>> {
        let mut list = vec![];
        for d in dispatches {
            let k = match self.kernels.iter().position(|k| *k == d.kernel) {
                Some(i) => i,
                None => {
                    self.kernels.push(d.kernel);
                    self.kernels.len() - 1
                }
            } as u32;
            let entries = d
                .bindings
                .iter()
                .map(|b| {
                    Ok(BindEntry {
                        binding: b.binding,
                        buffer: self.id(b.buffer, &b.label)?,
                        offset: b.offset,
                        size: b.size,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            self.groups.push(BindGroupJson { kernel: k, entries });
            list.push(Dispatch {
                kernel: k,
                bind_group: self.groups.len() as u32 - 1,
                workgroups: workgroups_json(d.workgroups),
            });
        }
        Ok(list)
    }
}

/// Fixed counts, or the per-point rule the host folds with the frame's point count.
fn workgroups_json(workgroups: crate::gpu::device::dispatch::Workgroups) -> WorkgroupsJson {
    match workgroups {
        crate::gpu::device::dispatch::Workgroups::PerPoint { per_point, group } => {
            WorkgroupsJson::PerPoint {
                per_point: PerPointRule {
                    invocations: per_point,
                    group,
                    max_x: crate::gpu::device::dispatch::MAX_GROUPS_PER_DIM,
                },
            }
        }
        w => WorkgroupsJson::Fixed(w.counts(0)),
    }
}

/// The buffer table; the contents of buffers created with contents go into `data`, aligned.
fn buffer_table(
    buffers: &[crate::gpu::device::dispatch::BufferEntry],
    data: &mut Vec<u8>,
) -> Vec<BufferJson> {
    let mut init_of = |contents: &Option<std::sync::Arc<[u8]>>| {
        contents.as_ref().map(|bytes| {
            data.resize(data.len().next_multiple_of(DATA_ALIGN), 0);
            let at = data.len();
            data.extend_from_slice(bytes);
            Range {
                offset: at as u64,
                size: bytes.len() as u64,
            }
        })
    };
    buffers
        .iter()
        .map(|e| BufferJson {
            label: e.label.clone(),
            size: e.size,
            // wgpu's usage bits are WebGPU's GPUBufferUsage bits.
            usage: e.usage.bits() & 0x3ff,
            category: e.category.name().into(),
            init: init_of(&e.contents),
        })
        .collect()
}

/// Where the host reads a frame's results.
fn output_json(
    seg: &crate::gpu::frame::segmenter::Segmenter,
    table: &FrameTables<'_>,
) -> Result<Output> {
    let (labels, pixels, flag, range) = seg.output_buffers();
    let at = |buffer: &wgpu::Buffer, offset: u64| -> Result<At> {
        Ok(At {
            buffer: table.id_of(buffer)?,
            offset,
        })
    };
    Ok(Output {
        labels: at(labels, 0)?,
        non_finite: at(pixels, flag)?,
        pixel_labels: at(pixels, 0)?,
        range: at(range, 0)?,
        logits: logits_json(seg.network(), table)?,
    })
}

/// Where the logits lie, each chunk C4HW4 of the network's activation element.
fn logits_json(net: &crate::gpu::network::GpuNetwork, table: &FrameTables<'_>) -> Result<Logits> {
    let chunks = net
        .logits_chunks()
        .into_iter()
        .map(|(buffer, offset, c0, count)| {
            Ok(LogitsChunk {
                buffer: table.id_of(buffer)?,
                offset,
                c0: c0 as u32,
                count: count as u32,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Logits {
        classes: net.classes() as u32,
        element: net.precision().name().into(),
        layout: "c4hw4".into(),
        chunks,
    })
}

/// A device on `adapter` with WebGPU's default limits and only `features`, so that what is planned
/// on it fits every WebGPU device (a plan splits and chunks by the limits it was made under).
pub fn webgpu_context(
    adapter: &wgpu::Adapter,
    features: wgpu::Features,
) -> Result<crate::gpu::GpuContext> {
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("fidnet export"),
        required_features: features & adapter.features(),
        required_limits: wgpu::Limits::default(),
        experimental_features: wgpu::ExperimentalFeatures::disabled(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: wgpu::Trace::Off,
    }))
    .map_err(|e| Error::wgpu("requesting a device with WebGPU's default limits", e))?;
    Ok(crate::gpu::GpuContext::from_device(device, queue).with_recording(true))
}

/// The plan of `model` on `sensor` at its image size for frames of up to `capacity` points: an `f32`
/// variant on core WebGPU, and where `adapter` has `SHADER_F16` an `f16` variant (activations stored
/// as f16, as `--precision f16`), which a host runs only where it has `shader-f16`.
pub fn export_plan(
    adapter: &wgpu::Adapter,
    model: &crate::model::Model,
    sensor: &crate::sensor::Sensor,
    post: crate::stages::postprocess::PostProcess,
    capacity: u32,
) -> Result<ExportedPlan> {
    use crate::gpu::conv::Precision;
    use crate::gpu::frame::segmenter::{Segmenter, SegmenterOptions};
    let mut variants = vec![];
    let mut data = vec![];
    let mut specs = vec![(
        Precision::F32,
        VariantSpec {
            name: "f32".into(),
            requires: vec![],
            subgroup_size: None,
        },
    )];
    if adapter.features().contains(wgpu::Features::SHADER_F16) {
        specs.insert(
            0,
            (
                Precision::F16,
                VariantSpec {
                    name: "f16".into(),
                    requires: vec!["shader-f16"],
                    subgroup_size: None,
                },
            ),
        );
    }
    for (precision, spec) in specs {
        let features = match precision {
            Precision::F16 => wgpu::Features::SHADER_F16,
            Precision::F32 => wgpu::Features::empty(),
        };
        let ctx = webgpu_context(adapter, features)?;
        let options = SegmenterOptions {
            precision,
            post,
            capacity,
        };
        let seg = Segmenter::new(&ctx, model, sensor, &options)?;
        variants.push(variant_json(&seg, &spec, capacity, &mut data)?);
    }
    let json = to_json(&Plan {
        format: "fidnet-plan".into(),
        version: FORMAT_VERSION,
        height: sensor.height,
        width: sensor.width,
        data_bytes: data.len() as u64,
        variants,
    })?;
    Ok(ExportedPlan { json, data })
}
