//! `fidnet`: the command-line front end. Thin: parsing and printing only; the work is in the library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;

use fidnet::error::{Error, Result};
use fidnet::io::scan::Scan;
use fidnet::stages::postprocess::KnnParams;

mod args;
#[cfg(feature = "bag")]
mod bag;
#[cfg(feature = "ros")]
mod node;
mod open;
mod project;
mod segment;
mod train;
mod tune;
mod tune_cpu;
mod verify;
mod web;

use args::*;

/// The bundled sample, relative to the working directory (a checkout of the repository).
const SAMPLE_SCAN: &str = "data/sample/000000.bin";

/// The scan given, or the bundled sample when the working directory is a checkout. The binary never
/// looks in the tree it was built from: an installed binary runs where that tree does not exist.
fn scan_or_sample(scan: &Option<PathBuf>) -> Result<PathBuf> {
    if let Some(p) = scan {
        return Ok(p.clone());
    }
    let p = PathBuf::from(SAMPLE_SCAN);
    if p.is_file() {
        Ok(p)
    } else {
        Err(Error::InvalidSetting(format!(
            "no scan given and the bundled sample ({SAMPLE_SCAN}) is not under the working directory; \
             name a scan"
        )))
    }
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn warn_bad_intensities(scan: &Scan) {
    let bad = scan.bad_intensities();
    if bad > 0 {
        eprintln!(
            "warning: {}: {bad} of {} points have a non-finite or out-of-range intensity (|v| > {:e}); \
             they are projected with intensity 0",
            scan.source.display(),
            scan.points.len(),
            fidnet::limits::MAX_ABS_INTENSITY
        );
    }
}

fn warn_not_projected(path: &Path, stats: &fidnet::stages::projection::ProjectionStats) {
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
    if a.self_check {
        return coop_self_check(a.adapter.as_deref());
    }
    let sensor = a.sensor.sensor()?;
    let post = a.post.get(KnnParams::default());
    let scan_path = scan_or_sample(&a.scan)?;
    if let Some(json) = &a.json {
        let weights = PathBuf::from(&a.weights);
        fidnet::io::batch::check_single_output(json, &[scan_path.clone(), weights])?;
    }
    let scan = a.sensor.read(&scan_path)?;
    let model = fidnet::model::Model::load_spec(&a.weights, 0)?;
    let report = if a.cpu {
        let precision = a.precision.cpu()?;
        let setup = fidnet::cpu::CpuSetup {
            executor: a.cpu_executor.get(),
            precision,
            tuning: tune_cpu::tuning(&a.tuning, &model, &sensor, precision)?,
        };
        fidnet::tools::bench::bench_cpu_with(
            &model, &sensor, &scan, post, a.iters, a.warmup, setup,
        )?
    } else {
        let precision = a.precision.gpu()?;
        let mut ctx = fidnet::gpu::GpuContext::new(a.adapter.as_deref())?;
        let size = (sensor.height as usize, sensor.width as usize);
        tune::apply(&mut ctx, &model, size, precision, &a.tuning)?;
        let opts = fidnet::gpu::frame::segmenter::SegmenterOptions {
            precision,
            post,
            capacity: scan.points.len().max(1) as u32,
        };
        if a.list_dispatches {
            let ctx = ctx.with_recording(true);
            let seg = fidnet::gpu::frame::segmenter::Segmenter::new(&ctx, &model, &sensor, &opts)?;
            print!("{}", fidnet::tools::bench::describe_frame(&seg, &scan)?);
            return Ok(());
        }
        fidnet::tools::bench::bench_gpu(&ctx, &model, &sensor, &scan, &opts, a.iters, a.warmup)?
    };
    println!("scan       {} · weights {}", scan_path.display(), a.weights);
    print!("{}", report.table());
    if let Some(path) = &a.json {
        fidnet::io::fsutil::write_atomic(path, report.to_json().as_bytes())?;
        println!("wrote      {}", path.display());
    }
    Ok(())
}

/// `fidnet bench --self-check`: the cooperative-matrix conv against the plain one on this adapter.
fn coop_self_check(adapter: Option<&str>) -> Result<()> {
    let ctx = fidnet::gpu::GpuContext::new(adapter)?;
    print!("{}", fidnet::tools::bench::coop_self_check(&ctx)?);
    Ok(())
}

fn cmd_eval(a: &EvalArgs) -> Result<()> {
    if let Some(json) = &a.json {
        let inputs: Vec<PathBuf> = [Some(&a.gt), Some(&a.pred), a.scans.as_ref()]
            .into_iter()
            .flatten()
            .cloned()
            .collect();
        fidnet::io::batch::check_single_output(json, &inputs)?;
    }
    let unknown: fidnet::tools::eval::UnknownIds = a.unknown_ids.parse()?;
    let report = fidnet::tools::eval::evaluate_with(&a.gt, &a.pred, a.scans.as_deref(), unknown)?;
    let (ug, up) = report.unknown_ids;
    if ug + up > 0 {
        eprintln!(
            "warning: {ug} ground-truth and {up} predicted label(s) have ids that are not \
             SemanticKITTI classes; scored as class 0 (unlabeled)"
        );
    }
    print!("{}", report.table());
    if let Some(path) = &a.json {
        fidnet::io::fsutil::write_atomic(path, report.to_json().as_bytes())?;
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
    // A closed stdout (`fidnet segment … | head`) ends the process quietly, as it ends other Unix
    // tools, instead of a panic in `println!` (Rust ignores SIGPIPE by default). Every file is
    // written atomically, so nothing half-written is left.
    #[cfg(target_os = "linux")]
    // SAFETY: restoring a signal's default disposition before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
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
        Command::Project(a) => project::cmd_project(a),
        Command::Info(a) => cmd_info(a),
        Command::Verify(a) => verify::cmd_verify(a),
        Command::Segment(a) => segment::cmd_segment(a),
        Command::Eval(a) => cmd_eval(a),
        Command::Bench(a) => cmd_bench(a),
        Command::Tune(a) if a.device == TuneDeviceArg::Cpu => tune_cpu::cmd_tune_cpu(a),
        Command::Tune(a) => tune::cmd_tune(a),
        Command::Train(a) => train::cmd_train(a),
        Command::Web(a) => web::cmd_web(a),
        #[cfg(feature = "bag")]
        Command::Bag(a) => bag::cmd_bag(a),
        #[cfg(feature = "ros")]
        Command::Node(a) => node::cmd_node(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
