//! What a WebGPU host needs to run fidnet without Rust: each kernel as JSON (its composed WGSL, override
//! constants, entry point, explicit bind-group layout and the WebGPU features it needs), read by the
//! browser runtime in `web/` and by the Tint check of every kernel (`web/test/tint.test.js`).

use std::fmt::Write as _;

use super::kernels::Kernel;
use crate::error::{Error, Result};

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

/// The kernel's WGSL for a WebGPU host: [`Kernel::source`], plus `enable subgroups;` in front where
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

/// Every kernel of [`Kernel::all`] as one JSON document (`{format, version, kernels: [...]}`).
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
