//! `fidnet web`: the browser version as a self-contained static site (page, runtime, frame plans and
//! packed weights; `python3 -m http.server` serves it), or with `--kernels FILE` the kernel set as JSON
//! (what the Tint check in `web/test/` compiles).

use std::path::{Path, PathBuf};

use clap::Args;

use fidnet::error::{Error, Result};
use fidnet::gpu::export::{Json, FORMAT_VERSION};
use fidnet::stages::postprocess::PostProcess;

/// The page and the runtime, embedded so that an installed binary writes the site anywhere.
const SITE_FILES: [(&str, &str); 5] = [
    ("index.html", include_str!("../../../web/site/index.html")),
    ("app.js", include_str!("../../../web/site/app.js")),
    ("style.css", include_str!("../../../web/site/style.css")),
    ("fidnet.js", include_str!("../../../web/src/fidnet.js")),
    ("scan.js", include_str!("../../../web/src/scan.js")),
];

/// three.js files the page imports, from the npm package (`npm ci` in web/).
const THREE_FILES: [(&str, &str); 3] = [
    ("build/three.module.js", "vendor/three.module.js"),
    ("build/three.core.js", "vendor/three.core.js"),
    (
        "examples/jsm/controls/OrbitControls.js",
        "vendor/OrbitControls.js",
    ),
];

#[derive(Args)]
pub struct WebArgs {
    /// The folder to write the site into (must not exist, or be empty).
    #[arg(long, required_unless_present = "kernels")]
    pub out: Option<PathBuf>,
    /// Instead of a site, write every kernel of the kernel set (WGSL for WebGPU, overrides, entry
    /// point, explicit layout, WebGPU features) to this JSON file.
    #[arg(long, conflicts_with = "out")]
    pub kernels: Option<PathBuf>,
    /// Weights: a safetensors file, `demo` (the embedded demo model) or `random`.
    #[arg(long, default_value = "demo")]
    pub weights: String,
    /// Image sizes to plan, HEIGHTxWIDTH, comma-separated; the first is the page's default.
    #[arg(long, default_value = "64x2048,64x512", value_delimiter = ',')]
    pub size: Vec<String>,
    /// Most points of a scan the site segments (buffers are sized for it).
    #[arg(long, default_value_t = 200_000)]
    pub max_points: u32,
    /// The three.js npm package folder (`npm ci` in web/ installs it).
    #[arg(long, default_value = "web/node_modules/three")]
    pub three: PathBuf,
    /// The sample scan offered on the page (default: the bundled sample, when under the working
    /// directory).
    #[arg(long)]
    pub sample: Option<PathBuf>,
    /// The adapter that plans the frames (name contains this); plans use WebGPU's default limits.
    #[arg(long)]
    pub adapter: Option<String>,
}

pub fn cmd_web(a: &WebArgs) -> Result<()> {
    if let Some(path) = &a.kernels {
        let json = fidnet::gpu::export::kernel_set_json()?;
        fidnet::io::fsutil::write_atomic(path, json.as_bytes())?;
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
    for (from, to) in THREE_FILES {
        let src = a.three.join(from);
        let bytes = std::fs::read(&src).map_err(|e| {
            Error::InvalidSetting(format!(
                "{}: {e}; the page vendors three.js from npm: run `npm ci` in web/ or pass --three",
                src.display()
            ))
        })?;
        write(dir, to, &bytes)?;
    }
    let sample = a
        .sample
        .clone()
        .or_else(|| Some(PathBuf::from(crate::SAMPLE_SCAN)).filter(|p| p.is_file()));
    if let Some(p) = &sample {
        let bytes = fidnet::io::fsutil::read_input(p, fidnet::limits::MAX_SCAN_BYTES, "scan")?;
        write(dir, "sample.bin", &bytes)?;
    }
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
        plans.push(Json::obj([
            ("height", Json::int(h)),
            ("width", Json::int(w)),
            ("plan", Json::str(json)),
            ("data", Json::str(bin)),
        ]));
    }
    let (h, w) = sizes[0];
    let site = Json::obj([
        ("format", Json::str("fidnet-site")),
        ("version", Json::int(FORMAT_VERSION)),
        (
            "default",
            Json::obj([("height", Json::int(h)), ("width", Json::int(w))]),
        ),
        ("plans", Json::Arr(plans)),
        ("weights", Json::str(a.weights.clone())),
        ("maxPoints", Json::int(a.max_points)),
        (
            "sample",
            sample.map_or(Json::Null, |_| Json::str("sample.bin")),
        ),
        ("classes", classes_json()),
    ]);
    write(dir, "plans.json", site.text().as_bytes())
}

/// Names, SemanticKITTI ids (`.label` values) and RGB colours of the learning classes.
fn classes_json() -> Json {
    use fidnet::classes::{color_rgb, LEARNING_MAP_INV, NAMES};
    Json::Arr(
        (0..NAMES.len())
            .map(|c| {
                let rgb = color_rgb(c as u32);
                Json::obj([
                    ("name", Json::str(NAMES[c])),
                    ("id", Json::int(LEARNING_MAP_INV[c])),
                    (
                        "rgb",
                        Json::Arr(rgb.iter().map(|&v| Json::int(v)).collect()),
                    ),
                ])
            })
            .collect(),
    )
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
