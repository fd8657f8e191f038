//! What a WebGPU host needs to run fidnet without Rust: each kernel as JSON (its composed WGSL, override
//! constants, entry point, explicit bind-group layout and the WebGPU features it needs), read by the
//! browser runtime in `web/` and by the Tint check of every kernel (`web/test/tint.test.js`).

use schemars::JsonSchema;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::gpu::shader::kernels::Kernel;

/// The format version of every JSON file this module writes (the runtime refuses others). It reaches
/// the browser runtime through the schema (`plan_schema`: `properties.version.const`), not by copy.
pub const FORMAT_VERSION: u32 = 1;

/// How a binding is declared, as WebGPU's `GPUBufferBindingType` names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BindingType {
    /// `var<uniform>`.
    Uniform,
    /// `var<storage, read>`.
    ReadOnlyStorage,
    /// `var<storage, read_write>`.
    Storage,
}

impl BindingType {
    /// WebGPU's name.
    pub fn webgpu(self) -> &'static str {
        match self {
            BindingType::Uniform => "uniform",
            BindingType::ReadOnlyStorage => "read-only-storage",
            BindingType::Storage => "storage",
        }
    }
}

/// A kernel's explicit bind-group layout (group 0): `(binding, type)` for every binding its entry
/// point uses, read from naga's reflection of the composed source; the conv kernels all bind the
/// shared layout of `conv_io.wgsl` (every binding declared), as native does.
pub fn layout(kernel: &Kernel) -> Result<Vec<(u32, BindingType)>> {
    let source = kernel.source();
    let module = naga::front::wgsl::parse_str(&source).map_err(|e| {
        Error::Internal(format!("{}: {}", kernel.name(), e.emit_to_string(&source)))
    })?;
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| Error::Internal(format!("{}: {}", kernel.name(), e.emit_to_string(&source))))?;
    let entry = module
        .entry_points
        .iter()
        .position(|e| e.name == kernel.entry())
        .ok_or_else(|| {
            Error::Internal(format!("{} has no entry {}", kernel.name(), kernel.entry()))
        })?;
    let uses = info.get_entry_point(entry);
    let mut out = vec![];
    for (handle, var) in module.global_variables.iter() {
        let Some(rb) = &var.binding else { continue };
        if rb.group != 0 || (!kernel.is_conv() && uses[handle].is_empty()) {
            continue;
        }
        let ty = match var.space {
            naga::AddressSpace::Uniform => BindingType::Uniform,
            naga::AddressSpace::Storage { access }
                if access.contains(naga::StorageAccess::STORE) =>
            {
                BindingType::Storage
            }
            naga::AddressSpace::Storage { .. } => BindingType::ReadOnlyStorage,
            _ => continue,
        };
        out.push((rb.binding, ty));
    }
    out.sort_by_key(|&(b, _)| b);
    Ok(out)
}

/// The WebGPU features a kernel's source needs (`shader-f16`, `subgroups`), or why no WebGPU
/// implementation can run it (`Err`): cooperative matrices are a wgpu extension.
pub fn webgpu_requirements(kernel: &Kernel) -> std::result::Result<Vec<&'static str>, String> {
    let source = kernel.source();
    let enables = |ext: &str| {
        source
            .lines()
            .any(|l| l.trim_start().starts_with("enable ") && l.contains(ext))
    };
    if enables("wgpu_cooperative_matrix") {
        return Err("cooperative matrices (`enable wgpu_cooperative_matrix;`) are a wgpu extension, not WebGPU".into());
    }
    let mut out = vec![];
    if enables("f16") {
        out.push("shader-f16");
    }
    if uses_subgroup_builtins(&source) {
        out.push("subgroups");
    }
    Ok(out)
}

/// True when `source` calls a subgroup builtin or reads a subgroup builtin value (comments aside).
fn uses_subgroup_builtins(source: &str) -> bool {
    source.lines().any(|line| {
        let code = line.split("//").next().unwrap_or("");
        code.contains("subgroupShuffle")
            || code.contains("subgroupBroadcast")
            || code.contains("subgroupAdd")
            || code.contains("subgroup_invocation_id")
            || code.contains("subgroup_size")
            || code.contains("subgroup_id")
    })
}

/// The kernel's WGSL for a WebGPU host: `Kernel::source`, plus `enable subgroups;` in front where
/// it uses subgroup builtins. WGSL requires that directive and Tint enforces it, while naga 30 refuses
/// it ("not yet implemented"), so native compiles the source without it; this is the only change.
pub fn webgpu_source(kernel: &Kernel) -> String {
    let source = kernel.source();
    if uses_subgroup_builtins(&source) {
        format!("enable subgroups;\n{source}")
    } else {
        source
    }
}

/// One kernel as a WebGPU host reads it (the order of the fields is the order in the JSON).
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct KernelJson {
    /// `Kernel`'s debug name, unique in the set.
    pub label: String,
    /// The root WGSL file's name.
    pub name: String,
    /// The entry point.
    pub entry: String,
    /// Invocations per workgroup.
    pub workgroup_size: u32,
    /// Override constants, by name.
    #[serde(serialize_with = "ser_constants")]
    #[schemars(with = "std::collections::BTreeMap<String, f64>")]
    pub constants: Vec<(String, f64)>,
    /// The explicit bind-group layout (group 0).
    pub layout: Vec<LayoutEntry>,
    /// The WebGPU features it needs (absent when no WebGPU host can run it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub requires: Option<Vec<String>>,
    /// Why no WebGPU host can run it (absent when one can).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unsupported: Option<String>,
    /// Its WGSL for WebGPU ([`webgpu_source`]).
    pub source: String,
}

/// One binding of a kernel's layout.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct LayoutEntry {
    /// Binding number.
    pub binding: u32,
    /// `GPUBufferBindingType`.
    #[serde(rename = "type")]
    pub ty: WebgpuBindingType,
}

/// `GPUBufferBindingType`'s names of [`BindingType`].
#[derive(Clone, Copy, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum WebgpuBindingType {
    /// `uniform`.
    Uniform,
    /// `read-only-storage`.
    ReadOnlyStorage,
    /// `storage`.
    Storage,
}

impl From<BindingType> for WebgpuBindingType {
    fn from(t: BindingType) -> Self {
        match t {
            BindingType::Uniform => WebgpuBindingType::Uniform,
            BindingType::ReadOnlyStorage => WebgpuBindingType::ReadOnlyStorage,
            BindingType::Storage => WebgpuBindingType::Storage,
        }
    }
}

/// Override constants as a JSON object in their order; whole numbers as integers.
fn ser_constants<S: serde::Serializer>(
    constants: &[(String, f64)],
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut map = s.serialize_map(Some(constants.len()))?;
    for (k, v) in constants {
        if v.fract() == 0.0 && v.abs() < 9.007_199_254_740_992e15 {
            map.serialize_entry(k, &(*v as i64))?;
        } else {
            map.serialize_entry(k, v)?;
        }
    }
    map.end()
}

/// One kernel for a WebGPU host: `label`, `name`, `entry`, `workgroupSize`, `constants`, `layout`,
/// `requires` (WebGPU features) or `unsupported` (the reason no WebGPU host can run it), `source`.
pub fn kernel_json(kernel: &Kernel) -> Result<KernelJson> {
    let layout = layout(kernel)?
        .into_iter()
        .map(|(binding, ty)| LayoutEntry {
            binding,
            ty: ty.into(),
        })
        .collect();
    let (requires, unsupported) = match webgpu_requirements(kernel) {
        Ok(req) => (Some(req.into_iter().map(String::from).collect()), None),
        Err(why) => (None, Some(why)),
    };
    Ok(KernelJson {
        label: format!("{kernel:?}"),
        name: kernel.name().into(),
        entry: kernel.entry().into(),
        workgroup_size: kernel.invocations(),
        constants: kernel
            .constants()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
        layout,
        requires,
        unsupported,
        source: webgpu_source(kernel),
    })
}

/// The kernel set: every kernel of `Kernel::all` (`fidnet web --kernels FILE`).
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct KernelSet {
    /// `fidnet-kernels`.
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// The kernels.
    pub kernels: Vec<KernelJson>,
}

/// Every kernel of `Kernel::all` as one JSON document (`{format, version, kernels: [...]}`).
pub fn kernel_set_json() -> Result<String> {
    let kernels = Kernel::all()
        .iter()
        .map(kernel_json)
        .collect::<Result<Vec<_>>>()?;
    to_json(&KernelSet {
        format: "fidnet-kernels".into(),
        version: FORMAT_VERSION,
        kernels,
    })
}

/// The labels of every kernel of the kernel set, in its order (`fidnet web --list-kernels`).
pub fn kernel_labels() -> Vec<String> {
    Kernel::all().iter().map(|k| format!("{k:?}")).collect()
}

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

/// The frame plan of one image size (`plan-HxW.json`); its JSON Schema is [`plan_schema`].
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Plan {
    /// `fidnet-plan`.
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// Length of the data file.
    pub data_bytes: u64,
    /// The variants, most capable first.
    pub variants: Vec<Variant>,
}

/// One variant of a plan: its kernels, buffers, bind groups, frame steps and outputs.
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Variant {
    /// Shown by the page (`f32`, `f16`).
    pub name: String,
    /// WebGPU features its kernels need.
    pub requires: Vec<String>,
    /// The fixed subgroup size its subgroup kernels were built for (`null`: any).
    pub subgroup_size: Option<u32>,
    /// Most points of a frame.
    pub max_points: u32,
    /// The kernels its dispatches name, by index.
    pub kernels: Vec<KernelJson>,
    /// The buffer table, by index.
    pub buffers: Vec<BufferJson>,
    /// The bind groups, by index.
    pub bind_groups: Vec<BindGroupJson>,
    /// The frame's steps in order.
    pub frame: Vec<Step>,
    /// Where the results lie.
    pub output: Output,
}

/// One buffer of the table.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct BufferJson {
    /// Its label.
    pub label: String,
    /// Allocated bytes.
    pub size: u64,
    /// `GPUBufferUsage` bits.
    pub usage: u32,
    /// What it holds (`BufferCategory::name`).
    pub category: String,
    /// Where its initial contents lie in the data file (`null`: none).
    pub init: Option<Range>,
}

/// Bytes of the data file.
#[derive(Clone, Copy, Debug, Serialize, JsonSchema)]
pub struct Range {
    /// First byte.
    pub offset: u64,
    /// Bytes.
    pub size: u64,
}

/// One bind group: a kernel's layout and the buffer region of each binding.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct BindGroupJson {
    /// Index in the variant's kernels.
    pub kernel: u32,
    /// Its bindings.
    pub entries: Vec<BindEntry>,
}

/// One binding of a bind group.
#[derive(Clone, Copy, Debug, Serialize, JsonSchema)]
pub struct BindEntry {
    /// Binding number.
    pub binding: u32,
    /// Index in the buffer table.
    pub buffer: u32,
    /// First byte.
    pub offset: u64,
    /// Bytes bound.
    pub size: u64,
}

/// One step of a frame, tagged by `op`.
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(tag = "op", rename_all = "camelCase")]
pub enum Step {
    /// A queue write before the frame's commands: `value` (a symbol the host fills in: `points`,
    /// `pointCount`) or `bytes`.
    #[serde(rename_all = "camelCase")]
    Write {
        /// Buffer index.
        buffer: u32,
        /// First byte.
        offset: u64,
        /// The symbol written.
        #[serde(skip_serializing_if = "Option::is_none")]
        value: Option<WriteSymbol>,
        /// The bytes written.
        #[serde(skip_serializing_if = "Option::is_none")]
        bytes: Option<Vec<u8>>,
    },
    /// `clearBuffer`.
    #[serde(rename_all = "camelCase")]
    Clear {
        /// Buffer index.
        buffer: u32,
        /// First byte.
        offset: u64,
        /// Bytes cleared.
        size: u64,
    },
    /// `copyBufferToBuffer` of `size + perPoint · points` bytes.
    #[serde(rename_all = "camelCase")]
    Copy {
        /// Source buffer index.
        src: u32,
        /// Source offset.
        src_offset: u64,
        /// Destination buffer index.
        dst: u32,
        /// Destination offset.
        dst_offset: u64,
        /// Fixed bytes.
        size: u64,
        /// Bytes per point of the frame.
        per_point: u64,
    },
    /// A compute pass.
    #[serde(rename_all = "camelCase")]
    Pass {
        /// Its label (the stage).
        label: String,
        /// Its dispatches in order.
        dispatches: Vec<Dispatch>,
    },
}

/// What a `write` step writes that the host knows only per frame.
#[derive(Clone, Copy, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub enum WriteSymbol {
    /// The frame's points (x, y, z, intensity f32 each).
    Points,
    /// The frame's point count (u32).
    PointCount,
}

/// One dispatch of a pass.
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Dispatch {
    /// Index in the variant's kernels.
    pub kernel: u32,
    /// Index in the variant's bind groups.
    pub bind_group: u32,
    /// Its grid.
    pub workgroups: WorkgroupsJson,
}

/// Fixed workgroup counts `[x, y, z]`, or the per-point rule the host folds with the frame's point
/// count.
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(untagged)]
pub enum WorkgroupsJson {
    /// `[x, y, z]`.
    Fixed([u32; 3]),
    /// `{perPoint: {...}}`.
    #[serde(rename_all = "camelCase")]
    PerPoint {
        /// The rule.
        per_point: PerPointRule,
    },
}

/// `g = ⌈n · invocations / group⌉` workgroups as `[min(g, maxX), ⌈g / x⌉, 1]`.
#[derive(Clone, Copy, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct PerPointRule {
    /// Invocations per point.
    pub invocations: u32,
    /// Invocations per workgroup.
    pub group: u32,
    /// Most workgroups along x.
    pub max_x: u32,
}

/// Where the host reads a frame's results.
#[derive(Clone, Debug, Serialize, JsonSchema)]
#[serde(rename_all = "camelCase")]
pub struct Output {
    /// The learning class of every point (u32).
    pub labels: At,
    /// The non-finite-logits flag (u32, 0 = none).
    pub non_finite: At,
    /// The learning class of every pixel (u32, H×W).
    pub pixel_labels: At,
    /// The range image (f32, H×W).
    pub range: At,
    /// The logits.
    pub logits: Logits,
}

/// A place in a buffer.
#[derive(Clone, Copy, Debug, Serialize, JsonSchema)]
pub struct At {
    /// Buffer index.
    pub buffer: u32,
    /// First byte.
    pub offset: u64,
}

/// Where the logits lie: chunks C4HW4 (4-channel blocks of H×W pixels) of `element`, as
/// [`crate::gpu::network::GpuNetwork::read_logits`] reads them.
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Logits {
    /// Classes.
    pub classes: u32,
    /// `f32` or `f16`.
    pub element: String,
    /// `c4hw4`.
    pub layout: String,
    /// The chunks, by channel.
    pub chunks: Vec<LogitsChunk>,
}

/// Channels `c0 … c0+count-1` at `offset` of `buffer`.
#[derive(Clone, Copy, Debug, Serialize, JsonSchema)]
pub struct LogitsChunk {
    /// Buffer index.
    pub buffer: u32,
    /// First byte.
    pub offset: u64,
    /// First channel.
    pub c0: u32,
    /// Channels.
    pub count: u32,
}

/// The JSON Schema of [`Plan`] (draft 2020-12, derived from the structs), with `format` and
/// `version` fixed to `fidnet-plan` and [`FORMAT_VERSION`] (`fidnet web` writes it as
/// `plan.schema.json`; the browser runtime validates every plan against it and reads the version
/// from it).
pub fn plan_schema() -> serde_json::Value {
    let mut schema = schemars::schema_for!(Plan).to_value();
    if let Some(props) = schema.get_mut("properties").and_then(|p| p.as_object_mut()) {
        props.insert(
            "format".into(),
            serde_json::json!({ "type": "string", "const": "fidnet-plan" }),
        );
        props.insert(
            "version".into(),
            serde_json::json!({ "type": "integer", "const": FORMAT_VERSION }),
        );
    }
    schema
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
