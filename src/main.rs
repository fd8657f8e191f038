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

fn gpu_project(_scan: &Scan, _sensor: &Sensor, _normals: bool) -> Result<GpuProjectResult> {
    Err(Error::NoAdapter("TODO".into()))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Project(a) => cmd_project(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
