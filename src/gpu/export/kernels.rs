//! Each kernel as a WebGPU host reads it: its composed WGSL, override constants, entry point,
//! explicit bind-group layout and the WebGPU features it needs; and the whole kernel set.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{to_json, FORMAT_VERSION};
use crate::error::{Error, Result};
use crate::gpu::shader::kernels::Kernel;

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
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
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
    #[serde(serialize_with = "ser_constants", deserialize_with = "de_constants")]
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
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct LayoutEntry {
    /// Binding number.
    pub binding: u32,
    /// `GPUBufferBindingType`.
    #[serde(rename = "type")]
    pub ty: WebgpuBindingType,
}

/// `GPUBufferBindingType`'s names of [`BindingType`].
#[derive(Clone, Copy, Debug, Serialize, Deserialize, JsonSchema)]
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

/// Override constants from a JSON object (their order does not matter to a pipeline).
fn de_constants<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<Vec<(String, f64)>, D::Error> {
    let map = std::collections::BTreeMap::<String, f64>::deserialize(d)?;
    Ok(map.into_iter().collect())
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
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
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
