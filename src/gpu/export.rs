//! What a WebGPU host needs to run fidnet without Rust: each kernel as JSON (its composed WGSL, override
//! constants, entry point, explicit bind-group layout and the WebGPU features it needs), read by the
//! browser runtime in `web/` and by the Tint check of every kernel (`web/test/tint.test.js`).

use std::fmt::Write as _;

use crate::error::{Error, Result};
use crate::gpu::shader::kernels::Kernel;

/// The format version of every JSON file this module writes (the runtime refuses others).
pub const FORMAT_VERSION: u32 = 1;

/// A JSON value, written by [`Json::write`] (fidnet has no JSON dependency; this is all it needs).
#[derive(Clone, Debug)]
pub enum Json {
    /// `null`.
    Null,
    /// `true` / `false`.
    Bool(bool),
    /// A number (integers up to 2^53 are exact).
    Num(f64),
    /// A string.
    Str(String),
    /// An array.
    Arr(Vec<Json>),
    /// An object, keys in this order.
    Obj(Vec<(String, Json)>),
}

impl Json {
    /// An object from `(key, value)` pairs.
    pub fn obj<K: Into<String>>(pairs: impl IntoIterator<Item = (K, Json)>) -> Json {
        Json::Obj(pairs.into_iter().map(|(k, v)| (k.into(), v)).collect())
    }

    /// A string value.
    pub fn str(s: impl Into<String>) -> Json {
        Json::Str(s.into())
    }

    /// A number from an integer.
    pub fn int(n: impl Into<u64>) -> Json {
        Json::Num(n.into() as f64)
    }

    /// The value as JSON text.
    pub fn write(&self, out: &mut String) {
        match self {
            Json::Null => out.push_str("null"),
            Json::Bool(b) => out.push_str(if *b { "true" } else { "false" }),
            Json::Num(n) if n.is_finite() => {
                let _ = write!(out, "{n}");
            }
            Json::Num(_) => out.push_str("null"),
            Json::Str(s) => write_str(out, s),
            Json::Arr(items) => {
                out.push('[');
                for (i, v) in items.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    v.write(out);
                }
                out.push(']');
            }
            Json::Obj(pairs) => {
                out.push('{');
                for (i, (k, v)) in pairs.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    write_str(out, k);
                    out.push(':');
                    v.write(out);
                }
                out.push('}');
            }
        }
    }

    /// The value as JSON text.
    pub fn text(&self) -> String {
        let mut s = String::new();
        self.write(&mut s);
        s
    }
}

fn write_str(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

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

/// One kernel as JSON: `label`, `name`, `entry`, `source`, `constants`, `workgroupSize`, `layout`,
/// `requires` (WebGPU features) or `unsupported` (the reason no WebGPU host can run it).
pub fn kernel_json(kernel: &Kernel) -> Result<Json> {
    let layout = layout(kernel)?
        .into_iter()
        .map(|(binding, ty)| {
            Json::obj([
                ("binding", Json::int(binding)),
                ("type", Json::str(ty.webgpu())),
            ])
        })
        .collect();
    let constants = kernel
        .constants()
        .into_iter()
        .map(|(k, v)| (k.to_string(), Json::Num(v)))
        .collect();
    let mut fields = vec![
        ("label".to_string(), Json::str(format!("{kernel:?}"))),
        ("name".to_string(), Json::str(kernel.name())),
        ("entry".to_string(), Json::str(kernel.entry())),
        ("workgroupSize".to_string(), Json::int(kernel.invocations())),
        ("constants".to_string(), Json::Obj(constants)),
        ("layout".to_string(), Json::Arr(layout)),
    ];
    match webgpu_requirements(kernel) {
        Ok(req) => fields.push((
            "requires".into(),
            Json::Arr(req.into_iter().map(Json::str).collect()),
        )),
        Err(why) => fields.push(("unsupported".into(), Json::str(why))),
    }
    fields.push(("source".into(), Json::str(webgpu_source(kernel))));
    Ok(Json::Obj(fields))
}

/// Every kernel of `Kernel::all` as one JSON document (`{format, version, kernels: [...]}`).
pub fn kernel_set_json() -> Result<String> {
    let kernels = Kernel::all()
        .iter()
        .map(kernel_json)
        .collect::<Result<Vec<_>>>()?;
    Ok(Json::obj([
        ("format", Json::str("fidnet-kernels")),
        ("version", Json::int(FORMAT_VERSION)),
        ("kernels", Json::Arr(kernels)),
    ])
    .text())
}

/// A frame plan for one image size: the JSON a WebGPU host replays and the binary file its buffers'
/// initial contents (packed weights, lookup tables, uniforms) lie in, 256-byte aligned.
#[derive(Debug)]
pub struct ExportedPlan {
    /// The plan (`format: "fidnet-plan"`).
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

/// The JSON of one variant: the frame listing of `seg` (the steps native fidnet records, through
/// [`crate::gpu::frame::segmenter::Segmenter::frame_listing`]) with its kernels, buffers and bind groups;
/// contents are appended to `data`.
pub fn variant_json(
    seg: &crate::gpu::frame::segmenter::Segmenter,
    spec: &VariantSpec,
    capacity: u32,
    data: &mut Vec<u8>,
) -> Result<Json> {
    let listing = seg.frame_listing(false)?;
    let mut table = FrameTables::new(&listing.buffers);
    let steps = listing
        .steps
        .iter()
        .map(|step| table.step_json(step))
        .collect::<Result<Vec<_>>>()?;
    let kernels = table
        .kernels
        .iter()
        .map(kernel_json)
        .collect::<Result<Vec<_>>>()?;
    Ok(Json::obj([
        ("name", Json::str(spec.name.clone())),
        (
            "requires",
            Json::Arr(spec.requires.iter().map(|&f| Json::str(f)).collect()),
        ),
        (
            "subgroupSize",
            spec.subgroup_size.map_or(Json::Null, Json::int),
        ),
        ("maxPoints", Json::int(capacity)),
        ("kernels", Json::Arr(kernels)),
        ("buffers", Json::Arr(buffer_table(&listing.buffers, data))),
        ("bindGroups", Json::Arr(std::mem::take(&mut table.groups))),
        ("frame", Json::Arr(steps)),
        ("output", output_json(seg, &table)?),
    ]))
}

/// The kernels and bind groups a frame's steps refer to, gathered as the steps are written.
struct FrameTables<'a> {
    buffers: &'a [crate::gpu::device::dispatch::BufferEntry],
    kernels: Vec<Kernel>,
    groups: Vec<Json>,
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
    fn id(&self, b: Option<crate::gpu::device::dispatch::BufferId>, what: &str) -> Result<Json> {
        b.map(|b| Json::int(b.0))
            .ok_or_else(|| Error::Internal(format!("{what}: a buffer outside the registry")))
    }

    fn id_of(&self, buffer: &wgpu::Buffer) -> Result<Json> {
        let e = self.buffers.iter().find(|e| e.buffer == *buffer);
        self.id(e.map(|e| e.id), "an output")
    }

    fn step_json(&mut self, step: &crate::gpu::device::dispatch::FrameStep) -> Result<Json> {
        use crate::gpu::device::dispatch::FrameStep;
        Ok(match step {
            FrameStep::Write {
                buffer,
                label,
                offset,
                value,
            } => Json::obj([
                ("op", Json::str("write")),
                ("buffer", self.id(*buffer, label)?),
                ("offset", Json::int(*offset)),
                write_value_json(value)?,
            ]),
            FrameStep::Clear {
                buffer,
                label,
                offset,
                size,
            } => {
                let whole = buffer
                    .and_then(|b| self.buffers.get(b.0 as usize))
                    .map_or(0, |e| e.size);
                Json::obj([
                    ("op", Json::str("clear")),
                    ("buffer", self.id(*buffer, label)?),
                    ("offset", Json::int(*offset)),
                    ("size", Json::int(size.unwrap_or(whole - offset))),
                ])
            }
            FrameStep::Copy {
                src,
                dst,
                size,
                per_point,
            } => Json::obj([
                ("op", Json::str("copy")),
                ("src", self.id(src.0, &src.1)?),
                ("srcOffset", Json::int(src.2)),
                ("dst", self.id(dst.0, &dst.1)?),
                ("dstOffset", Json::int(dst.2)),
                ("size", Json::int(*size)),
                ("perPoint", Json::int(*per_point)),
            ]),
            FrameStep::Pass { label, dispatches } => Json::obj([
                ("op", Json::str("pass")),
                ("label", Json::str(label.clone())),
                ("dispatches", self.dispatches_json(dispatches)?),
            ]),
        })
    }

    /// A pass's dispatches; each adds its bind group (and its kernel, the first time) to the tables.
    fn dispatches_json(
        &mut self,
        dispatches: &[crate::gpu::device::dispatch::Prepared],
    ) -> Result<Json> {
        let mut list = vec![];
        for d in dispatches {
            let k = match self.kernels.iter().position(|k| *k == d.kernel) {
                Some(i) => i,
                None => {
                    self.kernels.push(d.kernel);
                    self.kernels.len() - 1
                }
            };
            let entries = d
                .bindings
                .iter()
                .map(|b| {
                    Ok(Json::obj([
                        ("binding", Json::int(b.binding)),
                        ("buffer", self.id(b.buffer, &b.label)?),
                        ("offset", Json::int(b.offset)),
                        ("size", Json::int(b.size)),
                    ]))
                })
                .collect::<Result<Vec<_>>>()?;
            self.groups.push(Json::obj([
                ("kernel", Json::int(k as u64)),
                ("entries", Json::Arr(entries)),
            ]));
            list.push(Json::obj([
                ("kernel", Json::int(k as u64)),
                ("bindGroup", Json::int(self.groups.len() as u64 - 1)),
                ("workgroups", workgroups_json(d.workgroups)),
            ]));
        }
        Ok(Json::Arr(list))
    }
}

/// What a per-frame queue write writes: a symbol the host fills in, or bytes.
fn write_value_json(
    value: &crate::gpu::device::dispatch::FrameValue,
) -> Result<(&'static str, Json)> {
    use crate::gpu::device::dispatch::FrameValue;
    match value {
        FrameValue::Points => Ok(("value", Json::str("points"))),
        FrameValue::PointCount => Ok(("value", Json::str("pointCount"))),
        FrameValue::Rings => Err(Error::Internal("ring rows are not exported".into())),
        FrameValue::Bytes(b) => Ok((
            "bytes",
            Json::Arr(b.iter().map(|&x| Json::int(x)).collect()),
        )),
    }
}

/// Fixed counts, or the per-point rule the host folds with the frame's point count.
fn workgroups_json(workgroups: crate::gpu::device::dispatch::Workgroups) -> Json {
    match workgroups {
        crate::gpu::device::dispatch::Workgroups::PerPoint { per_point, group } => Json::obj([(
            "perPoint",
            Json::obj([
                ("invocations", Json::int(per_point)),
                ("group", Json::int(group)),
                (
                    "maxX",
                    Json::int(crate::gpu::device::dispatch::MAX_GROUPS_PER_DIM),
                ),
            ]),
        )]),
        w => Json::Arr(w.counts(0).iter().map(|&c| Json::int(c)).collect()),
    }
}

/// The buffer table; the contents of buffers created with contents go into `data`, aligned.
fn buffer_table(
    buffers: &[crate::gpu::device::dispatch::BufferEntry],
    data: &mut Vec<u8>,
) -> Vec<Json> {
    let mut init_of = |contents: &Option<std::sync::Arc<[u8]>>| match contents {
        Some(bytes) => {
            data.resize(data.len().next_multiple_of(DATA_ALIGN), 0);
            let at = data.len();
            data.extend_from_slice(bytes);
            Json::obj([
                ("offset", Json::int(at as u64)),
                ("size", Json::int(bytes.len() as u64)),
            ])
        }
        None => Json::Null,
    };
    buffers
        .iter()
        .map(|e| {
            Json::obj([
                ("label", Json::str(e.label.clone())),
                ("size", Json::int(e.size)),
                // wgpu's usage bits are WebGPU's GPUBufferUsage bits.
                ("usage", Json::int(e.usage.bits() & 0x3ff)),
                ("category", Json::str(e.category.name())),
                ("init", init_of(&e.contents)),
            ])
        })
        .collect()
}

/// Where the host reads a frame's results.
fn output_json(
    seg: &crate::gpu::frame::segmenter::Segmenter,
    table: &FrameTables<'_>,
) -> Result<Json> {
    let (labels, pixels, flag, range) = seg.output_buffers();
    let at = |buffer: &wgpu::Buffer, offset: u64| -> Result<Json> {
        Ok(Json::obj([
            ("buffer", table.id_of(buffer)?),
            ("offset", Json::int(offset)),
        ]))
    };
    Ok(Json::obj([
        ("labels", at(labels, 0)?),
        ("nonFinite", at(pixels, flag)?),
        ("pixelLabels", at(pixels, 0)?),
        ("range", at(range, 0)?),
        ("logits", logits_json(seg.network(), table)?),
    ]))
}

/// Where the logits lie: `{classes, element, layout, chunks: [{buffer, offset, c0, count}]}`, each
/// chunk C4HW4 (4-channel blocks of H×W pixels) of `element` (`f32` or `f16`), as
/// [`crate::gpu::network::GpuNetwork::read_logits`] reads them.
fn logits_json(net: &crate::gpu::network::GpuNetwork, table: &FrameTables<'_>) -> Result<Json> {
    let chunks = net
        .logits_chunks()
        .into_iter()
        .map(|(buffer, offset, c0, count)| {
            Ok(Json::obj([
                ("buffer", table.id_of(buffer)?),
                ("offset", Json::int(offset)),
                ("c0", Json::int(c0 as u64)),
                ("count", Json::int(count as u64)),
            ]))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Json::obj([
        ("classes", Json::int(net.classes() as u64)),
        ("element", Json::str(net.precision().name())),
        ("layout", Json::str("c4hw4")),
        ("chunks", Json::Arr(chunks)),
    ]))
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
    let json = Json::obj([
        ("format", Json::str("fidnet-plan")),
        ("version", Json::int(FORMAT_VERSION)),
        ("height", Json::int(sensor.height)),
        ("width", Json::int(sensor.width)),
        ("dataBytes", Json::int(data.len() as u64)),
        ("variants", Json::Arr(variants)),
    ])
    .text();
    Ok(ExportedPlan { json, data })
}
