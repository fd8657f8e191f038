//! `fidnet`: the command-line front end. Thin: parsing and printing only; the work is in the library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Args, Parser, Subcommand, ValueEnum};

use fidnet::error::{Error, Result};
use fidnet::scan::{read_scan, Scan, ScanFormat};
use fidnet::sensor::{ProjectionChoice, Sensor, PRESET_NAMES};

#[derive(Parser)]
#[command(
    name = "fidnet",
    version,
    about = "FIDNet LiDAR semantic segmentation on any GPU (wgpu) or the CPU"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Project a scan into the 8-channel range image the network reads, and report the counts.
    Project(ProjectArgs),
    /// Print the architecture, parameter count and dtype found in a weight file.
    Info(InfoArgs),
    /// Run the CPU reference and the GPU on the same input and compare them stage by stage.
    Verify(VerifyArgs),
    /// Segment scans: a class for every point, written as SemanticKITTI .label files.
    Segment(SegmentArgs),
    /// Score predictions against ground truth with the semantic-kitti-api protocol.
    Eval(EvalArgs),
    /// Time the whole pipeline (scan in → labels out) per stage on a GPU or the CPU reference.
    Bench(BenchArgs),
}

#[derive(Args)]
struct InfoArgs {
    /// A safetensors weight file (or `random`).
    weights: String,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
enum PrecisionArg {
    F32,
    F16,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
enum CpuExecutorArg {
    Fast,
    Reference,
}

impl CpuExecutorArg {
    fn get(self) -> fidnet::cpu::CpuExecutor {
        match self {
            CpuExecutorArg::Fast => fidnet::cpu::CpuExecutor::Fast,
            CpuExecutorArg::Reference => fidnet::cpu::CpuExecutor::Reference,
        }
    }
}

impl PrecisionArg {
    fn get(self) -> fidnet::gpu::conv::Precision {
        match self {
            PrecisionArg::F32 => fidnet::gpu::conv::Precision::F32,
            PrecisionArg::F16 => fidnet::gpu::conv::Precision::F16,
        }
    }
}

#[derive(Args)]
struct VerifyArgs {
    /// The scan (default: the bundled sample).
    scan: Option<PathBuf>,
    /// A safetensors weight file, or `random` (released shapes, seeded).
    #[arg(long)]
    weights: String,
    /// Seed for `--weights random`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Activation storage precision on the GPU.
    #[arg(long, value_enum, default_value_t = PrecisionArg::F32)]
    precision: PrecisionArg,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    adapter: Option<String>,
    #[command(flatten)]
    sensor: SensorArgs,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
enum AutoDeviceArg {
    Auto,
    Gpu,
    Cpu,
}

#[derive(Args)]
struct SegmentArgs {
    /// Scans: files, folders of scans, or SemanticKITTI sequence folders (…/sequences/08).
    #[arg(required = true)]
    scans: Vec<PathBuf>,
    /// A safetensors weight file, or `random` (released shapes, seeded).
    #[arg(long, default_value = "data/demo_w4.safetensors")]
    weights: String,
    /// Seed for `--weights random`.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// auto: a real GPU when there is one, else the CPU reference (a CPU rasteriser such as lavapipe
    /// is used only when asked for with `gpu`).
    #[arg(long, value_enum, default_value_t = AutoDeviceArg::Auto)]
    device: AutoDeviceArg,
    /// Activation storage precision on the GPU.
    #[arg(long, value_enum, default_value_t = PrecisionArg::F32)]
    precision: PrecisionArg,
    /// From pixel labels to point labels: nla (default), knn, none.
    #[arg(long, default_value = "nla")]
    post: String,
    /// KNN neighbours.
    #[arg(long, default_value_t = 5)]
    knn_k: usize,
    /// KNN search window (odd).
    #[arg(long, default_value_t = 5)]
    knn_search: usize,
    /// KNN Gaussian sigma.
    #[arg(long, default_value_t = 1.0)]
    knn_sigma: f32,
    /// KNN range cutoff in metres.
    #[arg(long, default_value_t = 1.0)]
    knn_cutoff: f32,
    /// Output folder: NAME.label per scan, or sequences/SS/predictions/NNNNNN.label for sequences.
    #[arg(long, default_value = "fidnet-out")]
    out: PathBuf,
    /// Also write pictures beside each .label: NAME.png (range image by class), NAME_bev.png, and
    /// NAME_compare.png (prediction / ground truth / disagreement) when ground truth is found.
    #[arg(long)]
    png: bool,
    /// Also write NAME.ply, the labelled cloud coloured by class.
    #[arg(long)]
    ply: bool,
    /// Also write the logits as .npy (float32, [20, H, W]): to FILE for a single scan, otherwise as
    /// NAME_logits.npy beside each .label.
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "")]
    save_logits: Option<PathBuf>,
    /// Do not evaluate against ground truth found beside the scans.
    #[arg(long)]
    no_eval: bool,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    adapter: Option<String>,
    #[command(flatten)]
    sensor: SensorArgs,
}

#[derive(Args)]
struct BenchArgs {
    /// The scan (default: the bundled sample).
    scan: Option<PathBuf>,
    /// Weights: a safetensors file, or `random` (the released shapes, seeded).
    #[arg(long, default_value = "random")]
    weights: String,
    /// Activation storage precision on the GPU.
    #[arg(long, value_enum, default_value_t = PrecisionArg::F32)]
    precision: PrecisionArg,
    /// Post-processing: nla, knn, none.
    #[arg(long, default_value = "nla")]
    post: String,
    /// Measured iterations.
    #[arg(long, default_value_t = 20)]
    iters: usize,
    /// Warm-up iterations.
    #[arg(long, default_value_t = 3)]
    warmup: usize,
    /// GPU adapter whose name contains this.
    #[arg(long)]
    adapter: Option<String>,
    /// List the adapters wgpu finds and exit.
    #[arg(long)]
    list_adapters: bool,
    /// Benchmark the CPU instead.
    #[arg(long)]
    cpu: bool,
    /// CPU executor for --cpu: fast (default) or reference.
    #[arg(long, value_enum, default_value_t = CpuExecutorArg::Fast)]
    cpu_executor: CpuExecutorArg,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    #[command(flatten)]
    sensor: SensorArgs,
}

#[derive(Args)]
struct EvalArgs {
    /// Ground truth: a .label file, a labels folder, a sequence folder or a dataset root.
    #[arg(long)]
    gt: PathBuf,
    /// Predictions, in the same layout.
    #[arg(long)]
    pred: PathBuf,
    /// The scans (for IoU by distance), in the same layout.
    #[arg(long)]
    scans: Option<PathBuf>,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Sensor settings shared by every subcommand.
#[derive(Args, Clone)]
struct SensorArgs {
    /// Sensor preset: hdl64 (default, SemanticKITTI), hdl32e, vlp32c, os1-64.
    #[arg(long, default_value = "hdl64")]
    sensor: String,
    /// Image rows (overrides the preset).
    #[arg(long)]
    height: Option<u32>,
    /// Image columns (overrides the preset).
    #[arg(long)]
    width: Option<u32>,
    /// Upper edge of the vertical FOV in degrees (overrides the preset).
    #[arg(long, allow_hyphen_values = true)]
    fov_up: Option<f32>,
    /// Lower edge of the vertical FOV in degrees, e.g. -25 (overrides the preset).
    #[arg(long, allow_hyphen_values = true)]
    fov_down: Option<f32>,
    /// Factor bringing the file's intensity to 0..1 (overrides the preset).
    #[arg(long)]
    remission_scale: Option<f32>,
    /// Row assignment: auto (ring indices or organized layout when present), spherical, ring.
    #[arg(long, value_enum, default_value_t = ProjectionArg::Auto)]
    projection: ProjectionArg,
    /// Scan format, instead of guessing from the extension: bin, nuscenes, pcd, ply.
    #[arg(long)]
    format: Option<String>,
}

#[derive(Clone, Copy, ValueEnum)]
enum ProjectionArg {
    Auto,
    Spherical,
    Ring,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum DeviceArg {
    Cpu,
    Gpu,
}

impl SensorArgs {
    fn sensor(&self) -> Result<Sensor> {
        let mut s = Sensor::preset(&self.sensor).map_err(|_| {
            Error::InvalidSetting(format!(
                "unknown sensor '{}' (presets: {})",
                self.sensor,
                PRESET_NAMES.join(", ")
            ))
        })?;
        let custom = self.height.is_some() || self.fov_up.is_some() || self.fov_down.is_some();
        if let Some(h) = self.height {
            s.height = h;
        }
        if let Some(w) = self.width {
            s.width = w;
        }
        if let Some(v) = self.fov_up {
            s.fov_up_deg = v;
        }
        if let Some(v) = self.fov_down {
            s.fov_down_deg = v;
        }
        if let Some(v) = self.remission_scale {
            s.remission_scale = v;
        }
        if custom {
            // A beam table or organized layout belongs to the preset's geometry; a custom one is spherical.
            if let fidnet::sensor::RowMode::BeamTable(t) = &s.rows {
                if t.len() != s.height as usize {
                    s.rows = fidnet::sensor::RowMode::Spherical;
                }
            }
            s.name = format!("{} (custom)", s.name);
        }
        s.projection = match self.projection {
            ProjectionArg::Auto => ProjectionChoice::Auto,
            ProjectionArg::Spherical => ProjectionChoice::Spherical,
            ProjectionArg::Ring => ProjectionChoice::Ring,
        };
        s.validate()?;
        Ok(s)
    }

    fn read(&self, path: &Path) -> Result<Scan> {
        let format = self
            .format
            .as_deref()
            .map(ScanFormat::from_name)
            .transpose()?;
        read_scan(path, format)
    }
}

#[derive(Args)]
struct ProjectArgs {
    /// The scan (.bin, .pcd.bin, .pcd, .ply).
    scan: PathBuf,
    /// Write the input tensor as .npy (float32, C order, shape [C, H, W]).
    #[arg(long)]
    save_input: Option<PathBuf>,
    /// Write a PNG of the range image.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Where to compute it.
    #[arg(long, value_enum, default_value_t = DeviceArg::Cpu)]
    device: DeviceArg,
    /// Build the 5-channel input (no normals).
    #[arg(long)]
    no_normals: bool,
    #[command(flatten)]
    sensor: SensorArgs,
}

/// The bundled demo weights (the default of `segment`).
const DEMO_WEIGHTS: &str = "data/demo_w4.safetensors";

/// A bundled file: relative to the working directory when it is there (a checkout), otherwise in the
/// source tree the binary was built from.
fn bundled(rel: &str) -> PathBuf {
    let p = PathBuf::from(rel);
    if p.exists() {
        p
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn warn_not_projected(path: &Path, stats: &fidnet::projection::ProjectionStats) {
    if stats.not_projected > 0 {
        eprintln!(
            "warning: {}: {} of {} points left out of the image (NaN/infinite coordinates, at the origin, \
             or ring outside the image); they get label 0",
            path.display(),
            stats.not_projected,
            stats.points
        );
    }
}

fn cmd_project(a: &ProjectArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let t = Instant::now();
    let scan = a.sensor.read(&a.scan)?;
    let t_read = ms(t);
    let (stats, input, range, times): (
        _,
        fidnet::projection::InputTensor,
        Vec<f32>,
        Vec<(&str, f64)>,
    ) = match a.device {
        DeviceArg::Cpu => {
            let t = Instant::now();
            let p = fidnet::projection::project(&scan, &sensor)?;
            let t_proj = ms(t);
            let t = Instant::now();
            let input = fidnet::projection::build_input(&p, &sensor, !a.no_normals);
            let t_input = ms(t);
            (
                p.stats,
                input,
                p.range,
                vec![("projection", t_proj), ("fill + normals + input", t_input)],
            )
        }
        DeviceArg::Gpu => gpu_project(&scan, &sensor, !a.no_normals)?,
    };
    warn_not_projected(&a.scan, &stats);
    println!("scan       {}", a.scan.display());
    println!(
        "sensor     {} ({}×{}, fov {:+}°/{:+}°)",
        sensor.name, sensor.height, sensor.width, sensor.fov_up_deg, sensor.fov_down_deg
    );
    println!("points     {}", stats.points);
    println!(
        "filled     {} pixels ({:.1}%)",
        stats.filled_pixels,
        100.0 * stats.filled_pixels as f64 / (sensor.height as f64 * sensor.width as f64)
    );
    println!(
        "shared     {} points share a pixel with a closer point",
        stats.shared
    );
    if stats.not_projected > 0 {
        println!("left out   {} points", stats.not_projected);
    }
    println!("time       read {t_read:.2} ms");
    for (name, t) in &times {
        println!("           {name} {t:.2} ms");
    }
    if let Some(path) = &a.save_input {
        fidnet::npy::write_f32(
            path,
            &[input.channels, input.height, input.width],
            &input.data,
        )?;
        println!(
            "wrote      {} (float32 [{}, {}, {}])",
            path.display(),
            input.channels,
            input.height,
            input.width
        );
    }
    if let Some(path) = &a.png {
        let (h, w) = (input.height, input.width);
        let s = fidnet::viz::row_scale_for(h);
        fidnet::viz::write_png_rgb(
            path,
            w,
            h * s,
            &fidnet::viz::range_image_rgb(&range, h, w, s),
        )?;
        println!("wrote      {}", path.display());
    }
    Ok(())
}

type GpuProjectResult = (
    fidnet::projection::ProjectionStats,
    fidnet::projection::InputTensor,
    Vec<f32>,
    Vec<(&'static str, f64)>,
);

fn gpu_project(scan: &Scan, sensor: &Sensor, normals: bool) -> Result<GpuProjectResult> {
    let t = Instant::now();
    let ctx = fidnet::gpu::GpuContext::new(None)?;
    let t_dev = ms(t);
    eprintln!("GPU: {}", ctx.describe());
    let t = Instant::now();
    let projector = fidnet::gpu::projection::GpuProjector::new(
        &ctx,
        sensor,
        scan.points.len().max(1) as u32,
        normals,
    )?;
    let t_make = ms(t);
    let t = Instant::now();
    let out = projector.run(scan)?;
    let t_run = ms(t);
    Ok((
        out.stats,
        out.input,
        out.range,
        vec![
            ("device setup", t_dev),
            ("pipelines + buffers", t_make),
            (
                "GPU projection + fill + normals (incl. upload, read-back)",
                t_run,
            ),
        ],
    ))
}

fn cmd_info(a: &InfoArgs) -> Result<()> {
    let m = fidnet::model::Model::load_spec(&a.weights, 0)?;
    println!("weights     {}", a.weights);
    println!("dtype       {}", m.dtype);
    println!("parameters  {} trainable", m.net.trainable_params);
    println!("network     {}", m.net.summary());
    let macs = m.net.macs(64, 2048);
    println!(
        "cost        {:.1} GMAC ({:.1} GFLOP) per 64×2048 frame",
        macs as f64 / 1e9,
        2.0 * macs as f64 / 1e9
    );
    Ok(())
}

/// Documented tolerances of `fidnet verify`: a stage passes when max |gpu − cpu| ≤ tol · (1 + max |cpu|).
fn verify_tolerance(p: PrecisionArg) -> f32 {
    match p {
        PrecisionArg::F32 => 1e-4,
        PrecisionArg::F16 => 5e-2,
    }
}

fn cmd_verify(a: &VerifyArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let scan_path = a
        .scan
        .clone()
        .unwrap_or_else(|| bundled("data/sample/000000.bin"));
    let scan = a.sensor.read(&scan_path)?;
    let model = fidnet::model::Model::load_spec(&a.weights, a.seed)?;
    let ctx = fidnet::gpu::GpuContext::new(a.adapter.as_deref())?;
    println!("GPU         {}", ctx.describe());
    println!(
        "model       {} ({} parameters, {})",
        a.weights, model.net.trainable_params, model.dtype
    );
    println!(
        "input       {} ({}×{})",
        scan_path.display(),
        sensor.height,
        sensor.width
    );
    let tol = verify_tolerance(a.precision);
    println!("tolerance   max|gpu−cpu| ≤ {tol:e}·(1 + max|cpu|) per stage; labels must agree wherever the CPU's top-2 logit margin exceeds 4× that");
    let t = Instant::now();
    let proj = fidnet::projection::project(&scan, &sensor)?;
    warn_not_projected(&scan_path, &proj.stats);
    let input = fidnet::projection::build_input(&proj, &sensor, model.net.in_channels == 8);
    let mut failed = false;
    let mut row = |name: &str, gpu: &[f32], cpu: &[f32], tol: f32| {
        let (mut e, mut m, mut rel) = (0.0f32, 0.0f32, 0.0f32);
        for (g, c) in gpu.iter().zip(cpu) {
            let d = (g - c).abs();
            e = e.max(d);
            m = m.max(c.abs());
            rel = rel.max(d / c.abs().max(1e-3));
        }
        let ok = e <= tol * (1.0 + m);
        failed |= !ok;
        println!(
            "{name:<10} max abs {e:<10.3e} max rel {rel:<10.3e} (max |cpu| {m:<9.3}) {}",
            if ok { "ok" } else { "FAIL" }
        );
    };
    println!("stage      comparison");
    // Input: the GPU projection against the CPU reference (channels 0–4 and the normals).
    let projector = fidnet::gpu::projection::GpuProjector::new(
        &ctx,
        &sensor,
        scan.points.len().max(1) as u32,
        model.net.in_channels == 8,
    )?;
    let gpu_in = projector.run(&scan)?;
    row("input", &gpu_in.input.data, &input.data, 1e-4);
    let cpu_t = Instant::now();
    let cpu = fidnet::cpu::forward(&model, &input, true)?;
    let cpu_ms = cpu_t.elapsed().as_secs_f64() * 1e3;
    let opts = fidnet::gpu::network::PlanOptions {
        precision: a.precision.get(),
        keep_stages: true,
        ..Default::default()
    };
    let gpu_t = Instant::now();
    let net = fidnet::gpu::network::GpuNetwork::new(
        &ctx,
        &model,
        input.height,
        input.width,
        &opts,
        None,
    )?;
    net.upload_input(&input)?;
    let (labels, _) = net.run(false)?;
    let gpu_ms = gpu_t.elapsed().as_secs_f64() * 1e3;
    for (name, fm) in &cpu.stages {
        let g = net.read_stage(name)?;
        row(name, &g.data, &fm.data, tol);
    }
    let lg = &cpu.logits;
    let npix = lg.height * lg.width;
    let lmax = lg.data.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let (mut agree, mut decisive, mut decisive_agree) = (0usize, 0usize, 0usize);
    for (p, &label) in labels.iter().enumerate().take(npix) {
        let (mut b1, mut b2) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
        for c in 0..lg.channels {
            let v = lg.data[c * npix + p];
            if v > b1 {
                b2 = b1;
                b1 = v;
            } else if v > b2 {
                b2 = v;
            }
        }
        let same = label == cpu.labels[p];
        agree += same as usize;
        if b1 - b2 > 4.0 * tol * (1.0 + lmax) {
            decisive += 1;
            decisive_agree += same as usize;
        }
    }
    let ok = decisive == decisive_agree;
    failed |= !ok;
    println!(
        "{:<10} {agree}/{npix} agree ({:.4}%); {decisive_agree}/{decisive} where the margin is decisive {}",
        "labels",
        100.0 * agree as f64 / npix as f64,
        if ok { "ok" } else { "FAIL" }
    );
    println!("time        CPU reference {cpu_ms:.0} ms, GPU (plan + run + read-back) {gpu_ms:.0} ms, total {:.1} s", t.elapsed().as_secs_f64());
    if failed {
        return Err(Error::InvalidSetting(
            "verification failed: a stage is outside the tolerance".into(),
        ));
    }
    Ok(())
}

fn open_pipeline(
    model: fidnet::model::Model,
    sensor: Sensor,
    post: fidnet::postprocess::PostProcess,
    a: &SegmentArgs,
    capacity: u32,
) -> Result<fidnet::pipeline::Pipeline> {
    use fidnet::pipeline::Pipeline;
    let gpu = |ctx: &fidnet::gpu::GpuContext, model, sensor| {
        Pipeline::gpu(ctx, model, sensor, post, a.precision.get(), capacity)
    };
    match a.device {
        AutoDeviceArg::Cpu => Pipeline::cpu(model, sensor, post),
        AutoDeviceArg::Gpu => gpu(
            &fidnet::gpu::GpuContext::new(a.adapter.as_deref())?,
            model,
            sensor,
        ),
        AutoDeviceArg::Auto => match fidnet::gpu::GpuContext::new(a.adapter.as_deref()) {
            Ok(ctx) if !ctx.is_cpu_adapter() => gpu(&ctx, model, sensor),
            _ => Pipeline::cpu(model, sensor, post),
        },
    }
}

fn post_from(a: &SegmentArgs) -> Result<fidnet::postprocess::PostProcess> {
    use fidnet::postprocess::{KnnParams, PostProcess};
    let mut p: PostProcess = a.post.parse()?;
    if let PostProcess::Knn(_) = p {
        p = PostProcess::Knn(KnnParams {
            k: a.knn_k,
            search: a.knn_search,
            sigma: a.knn_sigma,
            cutoff: a.knn_cutoff,
        });
    }
    p.validate()?;
    Ok(p)
}

fn with_suffix(label_path: &Path, suffix: &str) -> PathBuf {
    let stem = label_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    label_path.with_file_name(format!("{stem}{suffix}"))
}

fn cmd_segment(a: &SegmentArgs) -> Result<()> {
    use std::io::IsTerminal;
    let sensor = a.sensor.sensor()?;
    let post = post_from(a)?;
    let mut scans = vec![];
    for s in &a.scans {
        scans.extend(fidnet::output::list_scans(s)?);
    }
    let weights = if a.weights == DEMO_WEIGHTS {
        bundled(DEMO_WEIGHTS).to_string_lossy().into_owned()
    } else {
        a.weights.clone()
    };
    let model = fidnet::model::Model::load_spec(&weights, a.seed)?;
    // Capacity: the largest scan by file size (16 bytes per point is the densest format), at least 200k.
    let capacity = scans
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| (m.len() / 12 + 1) as u32)
        .max()
        .unwrap_or(0)
        .max(200_000);
    let pipe = open_pipeline(model, sensor.clone(), post, a, capacity)?;
    match pipe.gpu_context() {
        Some(ctx) => println!("device     GPU: {}", ctx.describe()),
        None => println!("device     CPU reference"),
    }
    println!(
        "model      {} ({} parameters, {}), post-processing {}",
        a.weights,
        pipe.model().net.trainable_params,
        pipe.model().dtype,
        post
    );
    let many = scans.len() > 1;
    let progress = many && std::io::stderr().is_terminal();
    let mut confusion = fidnet::eval::Confusion::new();
    let mut evaluated = 0usize;
    let mut class_totals = [0usize; fidnet::classes::NUM_CLASSES];
    let t_all = Instant::now();
    for (i, scan_path) in scans.iter().enumerate() {
        let t = Instant::now();
        let scan = a.sensor.read(scan_path)?;
        let t_read = ms(t);
        let seg = pipe.segment(&scan, a.save_logits.is_some())?;
        warn_not_projected(scan_path, &seg.projection.stats);
        let label_path = fidnet::output::label_path(scan_path, &a.out);
        let gt = if a.no_eval {
            None
        } else {
            fidnet::output::gt_label_for(scan_path)
        };
        if let Some(g) = fidnet::output::gt_label_for(scan_path) {
            let same = |p: &Path| std::fs::canonicalize(p).ok();
            if same(&g).is_some() && same(&g) == same(&label_path) {
                return Err(Error::InvalidSetting(format!(
                    "{}: writing predictions there would replace the ground truth; choose another --out",
                    label_path.display()
                )));
            }
        }
        fidnet::output::write_predictions(&label_path, &seg.point_labels)?;
        let mut counts = [0usize; fidnet::classes::NUM_CLASSES];
        for &l in &seg.point_labels {
            if let Some(c) = counts.get_mut(l as usize) {
                *c += 1;
            }
        }
        for (t, c) in class_totals.iter_mut().zip(counts) {
            *t += c;
        }
        let gt_labels = match &gt {
            Some(g) => {
                let raw = fidnet::scan::read_labels(g)?;
                if raw.len() != scan.points.len() {
                    return Err(Error::format(
                        g,
                        format!(
                            "has {} labels but {} has {} points",
                            raw.len(),
                            scan_path.display(),
                            scan.points.len()
                        ),
                    ));
                }
                let pred_raw = fidnet::output::to_original_ids(&seg.point_labels)?;
                confusion.add(&raw, &pred_raw)?;
                evaluated += 1;
                Some(raw)
            }
            None => None,
        };
        if a.png {
            let p = &seg.projection;
            let (h, w) = (p.height, p.width);
            let rs = fidnet::viz::row_scale_for(h);
            let filled: Vec<bool> = p.range.iter().map(|&r| r > 0.0).collect();
            let png = with_suffix(&label_path, ".png");
            fidnet::viz::write_png_rgb(
                &png,
                w,
                h * rs,
                &fidnet::viz::label_image_rgb(&seg.pixel_labels, &filled, h, w, rs),
            )?;
            let bev = fidnet::viz::bev_rgb(&scan.points, &seg.point_labels, 800, 100.0);
            fidnet::viz::write_png_rgb(&with_suffix(&label_path, "_bev.png"), 800, 800, &bev)?;
            if let Some(raw) = &gt_labels {
                let gt_learning: Vec<u32> = raw
                    .iter()
                    .map(|&v| fidnet::eval::learning_class(v))
                    .collect();
                let gt_img = fidnet::viz::labels_to_image(&gt_learning, &p.idx);
                let pred_img = fidnet::viz::labels_to_image(&seg.point_labels, &p.idx);
                let (rgb, cw, ch) =
                    fidnet::viz::comparison_rgb(&pred_img, &gt_img, &filled, h, w, rs);
                fidnet::viz::write_png_rgb(
                    &with_suffix(&label_path, "_compare.png"),
                    cw,
                    ch,
                    &rgb,
                )?;
            }
        }
        if a.ply {
            fidnet::viz::write_ply(
                &with_suffix(&label_path, ".ply"),
                &scan.points,
                &seg.point_labels,
            )?;
        }
        if let (Some(l), Some(target)) = (&seg.logits, &a.save_logits) {
            let path = if target.as_os_str().is_empty() || many {
                with_suffix(&label_path, "_logits.npy")
            } else {
                target.clone()
            };
            fidnet::npy::write_f32(&path, &[l.channels, l.height, l.width], &l.data)?;
            if !many {
                println!(
                    "wrote      {} (float32 [{}, {}, {}])",
                    path.display(),
                    l.channels,
                    l.height,
                    l.width
                );
            }
        }
        let total = ms(t);
        if progress {
            eprint!(
                "\r[{}/{}] {} {:.0} ms   ",
                i + 1,
                scans.len(),
                scan_path.display(),
                total
            );
        }
        if !many {
            println!(
                "scan       {} ({} points, {} filled pixels, {} share a pixel)",
                scan_path.display(),
                scan.points.len(),
                seg.projection.stats.filled_pixels,
                seg.projection.stats.shared
            );
            println!("wrote      {}", label_path.display());
            println!("classes    points per predicted class:");
            for (c, n) in counts.iter().enumerate().filter(|(_, n)| **n > 0) {
                println!("           {:>2} {:<14} {n}", c, fidnet::classes::NAMES[c]);
            }
            println!("time       read {t_read:.2} ms");
            for (name, t) in &seg.times {
                println!("           {name} {t:.2} ms");
            }
            println!("           total {total:.2} ms");
        } else if !progress {
            println!(
                "[{}/{}] {} → {} ({} points, {total:.0} ms)",
                i + 1,
                scans.len(),
                scan_path.display(),
                label_path.display(),
                scan.points.len()
            );
        }
    }
    if progress {
        eprintln!();
    }
    if many {
        println!(
            "{} scans in {:.1} s; points per class:",
            scans.len(),
            t_all.elapsed().as_secs_f64()
        );
        for (c, n) in class_totals.iter().enumerate().filter(|(_, n)| **n > 0) {
            println!("           {:>2} {:<14} {n}", c, fidnet::classes::NAMES[c]);
        }
    }
    if evaluated > 0 {
        println!("evaluation against the ground truth beside {evaluated} scan(s) (semantic-kitti-api protocol):");
        print!("{}", confusion.table());
    }
    Ok(())
}

fn cmd_bench(a: &BenchArgs) -> Result<()> {
    if a.list_adapters {
        for i in fidnet::gpu::list_adapters() {
            println!(
                "{} ({:?}, {:?}, driver {} {})",
                i.name, i.device_type, i.backend, i.driver, i.driver_info
            );
        }
        return Ok(());
    }
    let sensor = a.sensor.sensor()?;
    let post: fidnet::postprocess::PostProcess = a.post.parse()?;
    let scan_path = a
        .scan
        .clone()
        .unwrap_or_else(|| bundled("data/sample/000000.bin"));
    let scan = a.sensor.read(&scan_path)?;
    let model = fidnet::model::Model::load_spec(&a.weights, 0)?;
    let report = if a.cpu {
        let ex = a.cpu_executor.get();
        fidnet::bench::bench_cpu_with(&model, &sensor, &scan, post, a.iters, a.warmup, ex)?
    } else {
        let ctx = fidnet::gpu::GpuContext::new(a.adapter.as_deref())?;
        let opts = fidnet::gpu::segmenter::SegmenterOptions {
            precision: a.precision.get(),
            post,
            capacity: scan.points.len().max(1) as u32,
        };
        fidnet::bench::bench_gpu(&ctx, &model, &sensor, &scan, &opts, a.iters, a.warmup)?
    };
    println!("scan       {} · weights {}", scan_path.display(), a.weights);
    print!("{}", report.table());
    if let Some(path) = &a.json {
        fidnet::fsutil::write_atomic(path, report.to_json().as_bytes())?;
        println!("wrote      {}", path.display());
    }
    Ok(())
}

fn cmd_eval(a: &EvalArgs) -> Result<()> {
    let report = fidnet::eval::evaluate(&a.gt, &a.pred, a.scans.as_deref())?;
    print!("{}", report.table());
    if let Some(path) = &a.json {
        fidnet::fsutil::write_atomic(path, report.to_json().as_bytes())?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Mesa's Vulkan drivers print "error: XDG_RUNTIME_DIR is invalid or not set" on headless machines
/// although compute needs no display; give them a private runtime directory when there is none, so
/// that fidnet's own errors are the only ones a user sees.
fn quiet_headless_vulkan() -> Option<PathBuf> {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return None;
    }
    let dir = std::env::temp_dir().join(format!("fidnet-runtime-{}", std::process::id()));
    if std::fs::create_dir_all(&dir).is_ok() {
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
        }
        // Single-threaded here: no other thread reads the environment yet.
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
        return Some(dir);
    }
    None
}

fn main() -> ExitCode {
    // Parse first: --help and usage errors exit here, before anything is created.
    let cli = Cli::parse();
    let runtime_dir = quiet_headless_vulkan();
    let code = run(cli);
    if let Some(dir) = runtime_dir {
        let _ = std::fs::remove_dir_all(dir);
    }
    code
}

fn run(cli: Cli) -> ExitCode {
    let result = match &cli.command {
        Command::Project(a) => cmd_project(a),
        Command::Info(a) => cmd_info(a),
        Command::Verify(a) => cmd_verify(a),
        Command::Segment(a) => cmd_segment(a),
        Command::Eval(a) => cmd_eval(a),
        Command::Bench(a) => cmd_bench(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
