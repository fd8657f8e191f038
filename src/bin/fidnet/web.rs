//! `fidnet web`: the browser version as a self-contained static site (page, runtime, three.js, the
//! sample scan, frame plans, their JSON Schema and packed weights, all embedded in the binary but the
//! plans; `python3 -m http.server` serves it), or with `--kernels FILE` the kernel set as JSON (what the
//! Tint check in `web/test/` compiles), with `--schema FILE` the plan's JSON Schema (from which
//! `web/scripts/plan_types.js` derives `web/src/plan.d.ts`) and with `--list-kernels` its labels.

use std::path::Path;

use crate::args::WebArgs;
use fidnet::error::{Error, Result};
use fidnet::gpu::export::{to_json, FORMAT_VERSION};
use fidnet::stages::postprocess::PostProcess;
use serde::Serialize;

/// The page and the runtime, embedded so that an installed binary writes the site anywhere.
const SITE_FILES: [(&str, &str); 6] = [
    ("index.html", include_str!("../../../web/site/index.html")),
    ("app.js", include_str!("../../../web/site/app.js")),
    ("style.css", include_str!("../../../web/site/style.css")),
    ("fidnet.js", include_str!("../../../web/src/fidnet.js")),
    ("scan.js", include_str!("../../../web/src/scan.js")),
    ("schema.js", include_str!("../../../web/src/schema.js")),
];

/// three.js files the page imports, vendored unchanged from the npm package under web/vendor/three
/// (its README says which version; `web/test/vendor.test.js` checks them against the lockfile's).
const THREE_FILES: [(&str, &[u8]); 3] = [
    (
        "vendor/three.module.js",
        include_bytes!("../../../web/vendor/three/three.module.js"),
    ),
    (
        "vendor/three.core.js",
        include_bytes!("../../../web/vendor/three/three.core.js"),
    ),
    (
        "vendor/OrbitControls.js",
        include_bytes!("../../../web/vendor/three/OrbitControls.js"),
    ),
];

/// The bundled sample scan, offered on the page of every site (`--sample` replaces it).
const SAMPLE_BYTES: &[u8] = include_bytes!("../../../data/sample/000000.bin");

pub fn cmd_web(a: &WebArgs) -> Result<()> {
    if a.list_kernels {
        for label in fidnet::gpu::export::kernel_labels() {
            println!("{label}");
        }
        return Ok(());
    }
    if let Some(path) = &a.kernels {
        let json = fidnet::gpu::export::kernel_set_json()?;
        fidnet::io::fsutil::write_atomic(path, json.as_bytes())?;
        println!("wrote {}", path.display());
        return Ok(());
    }
    if let Some(path) = &a.schema {
        fidnet::io::fsutil::write_atomic(path, plan_schema_text()?.as_bytes())?;
        println!("wrote {}", path.display());
        return Ok(());
    }
    let out = a
        .out
        .as_ref()
        .ok_or_else(|| Error::InvalidSetting("--out DIR is required".into()))?;
    if out.exists() && std::fs::read_dir(out).map_or(true, |mut d| d.next().is_some()) {
        return Err(Error::InvalidSetting(format!(
            "{}: exists and is not an empty folder; name a new one",
            out.display()
        )));
    }
    let sizes = a
        .size
        .iter()
        .map(|s| parse_size(s))
        .collect::<Result<Vec<_>>>()?;
    // Build beside the target and rename at the end: a failed run leaves nothing half-written.
    let tmp = fidnet::io::fsutil::temp_sibling(out);
    let result = write_site(a, &tmp, &sizes);
    if let Err(e) = result {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if out.exists() {
        std::fs::remove_dir(out).map_err(|e| Error::io(out, e))?;
    }
    std::fs::rename(&tmp, out).map_err(|e| Error::io(out, e))?;
    println!(
        "wrote {} (serve it: python3 -m http.server -d {})",
        out.display(),
        out.display()
    );
    Ok(())
}

/// The plan's JSON Schema as the site holds it (`plan.schema.json`).
fn plan_schema_text() -> Result<String> {
    serde_json::to_string_pretty(&fidnet::gpu::export::plan_schema())
        .map_err(|e| Error::Internal(format!("writing the plan schema: {e}")))
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let bad = || Error::InvalidSetting(format!("--size {s}: expected HEIGHTxWIDTH, e.g. 64x2048"));
    let (h, w) = s.split_once('x').ok_or_else(bad)?;
    Ok((
        h.trim().parse().map_err(|_| bad())?,
        w.trim().parse().map_err(|_| bad())?,
    ))
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    let path = dir.join(name);
    if let Some(parent) = path.parent() {
        fidnet::io::fsutil::create_dir_all(parent)?;
    }
    std::fs::write(&path, bytes).map_err(|e| Error::io(&path, e))
}

fn write_site(a: &WebArgs, dir: &Path, sizes: &[(u32, u32)]) -> Result<()> {
    fidnet::io::fsutil::create_dir_all(dir)?;
    for (name, text) in SITE_FILES {
        write(dir, name, text.as_bytes())?;
    }
    for (name, bytes) in THREE_FILES {
        write(dir, name, bytes)?;
    }
    let sample = match &a.sample {
        Some(p) => fidnet::io::fsutil::read_input(p, fidnet::limits::MAX_SCAN_BYTES, "scan")?,
        None => SAMPLE_BYTES.to_vec(),
    };
    write(dir, "sample.bin", &sample)?;
    write(dir, "plan.schema.json", plan_schema_text()?.as_bytes())?;
    let model = fidnet::model::Model::load_spec(&a.weights, 0)?;
    let adapter = pick_adapter(a.adapter.as_deref())?;
    let mut plans = vec![];
    for &(h, w) in sizes {
        let sensor = fidnet::sensor::Sensor::preset("hdl64")?.with_overrides(
            &fidnet::sensor::SensorOverrides {
                height: Some(h),
                width: Some(w),
                ..Default::default()
            },
        );
        let plan = fidnet::gpu::export::export_plan(
            &adapter,
            &model,
            &sensor,
            PostProcess::Nla,
            a.max_points,
        )?;
        let (json, bin) = (format!("plan-{h}x{w}.json"), format!("plan-{h}x{w}.bin"));
        write(dir, &json, plan.json.as_bytes())?;
        write(dir, &bin, &plan.data)?;
        println!(
            "planned {h}x{w}: {} + {} bytes",
            plan.json.len(),
            plan.data.len()
        );
        plans.push(PlanEntry {
            height: h,
            width: w,
            plan: json,
            data: bin,
        });
    }
    let (height, width) = sizes[0];
    let site = SiteIndex {
        format: "fidnet-site",
        version: FORMAT_VERSION,
        default: Size { height, width },
        plans,
        weights: a.weights.clone(),
        max_points: a.max_points,
        sample: Some("sample.bin".into()),
        classes: classes(),
        schema: "plan.schema.json",
    };
    write(dir, "plans.json", to_json(&site)?.as_bytes())
}

/// The site's index (`plans.json`).
#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct SiteIndex {
    format: &'static str,
    version: u32,
    default: Size,
    plans: Vec<PlanEntry>,
    weights: String,
    max_points: u32,
    sample: Option<String>,
    classes: Vec<Class>,
    /// The JSON Schema every plan of the site is validated against.
    schema: &'static str,
}

/// An image size.
#[derive(Serialize)]
struct Size {
    height: u32,
    width: u32,
}

/// One image size's plan and data file.
#[derive(Serialize)]
struct PlanEntry {
    height: u32,
    width: u32,
    plan: String,
    data: String,
}

/// A learning class: name, SemanticKITTI id (the `.label` value) and RGB colour.
#[derive(Serialize)]
struct Class {
    name: &'static str,
    id: u32,
    rgb: [u8; 3],
}

/// Names, SemanticKITTI ids (`.label` values) and RGB colours of the learning classes.
fn classes() -> Vec<Class> {
    use fidnet::classes::{color_rgb, LEARNING_MAP_INV, NAMES};
    (0..NAMES.len())
        .map(|c| Class {
            name: NAMES[c],
            id: LEARNING_MAP_INV[c].into(),
            rgb: color_rgb(c as u32),
        })
        .collect()
}

/// The adapter whose name contains `filter`, else a GPU before a CPU rasteriser.
fn pick_adapter(filter: Option<&str>) -> Result<wgpu::Adapter> {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let mut adapters: Vec<wgpu::Adapter> =
        pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
            .into_iter()
            .filter(|a| {
                let name = a.get_info().name.to_lowercase();
                filter.is_none_or(|f| name.contains(&f.to_lowercase()))
            })
            .collect();
    adapters.sort_by_key(|a| a.get_info().device_type == wgpu::DeviceType::Cpu);
    adapters.into_iter().next().ok_or_else(|| {
        Error::NoAdapter(
            "no adapter to plan the frames on (see `fidnet bench --list-adapters`)".into(),
        )
    })
}
