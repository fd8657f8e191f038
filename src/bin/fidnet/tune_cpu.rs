//! `fidnet tune --device cpu`, and the CPU tune cache for the commands that run on the CPU.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use fidnet::cpu::fast::tune::{cpu_key, record, tune, CpuShapeResult, CpuTuning};
use fidnet::cpu::CpuPrecision;
use fidnet::error::{Error, Result};
use fidnet::io::tune_file::TuneFile;
use fidnet::model::Model;
use fidnet::pipeline::{cpu_cache_path, cpu_tuning, TuneSource};
use fidnet::sensor::Sensor;

use crate::args::{TuneArgs, TuneFlags};

/// Timed runs of each candidate (the best is kept).
const REPS: usize = 3;

/// The CPU tune cache `flags` name (`--tune-cache`, else the default file).
fn cache_path(flags: &Option<PathBuf>) -> Result<PathBuf> {
    flags.clone().or_else(cpu_cache_path).ok_or_else(|| {
        Error::InvalidSetting("no cache directory (HOME unset): pass --tune-cache PATH".into())
    })
}

/// Times the candidates of every 3×3 stride-1 shape of `model` at `frame`, prints a row per
/// shape, stores the choices in the cache at `path`.
fn tune_and_store(
    model: &Model,
    frame: (usize, usize),
    precision: CpuPrecision,
    path: &Path,
) -> Result<()> {
    let t = Instant::now();
    // A damaged cache is refused before the measuring, not after.
    let mut file = TuneFile::load(path)?;
    let options = precision.fast_options();
    let key = cpu_key(&options);
    println!(
        "{:<26} {:<66} chosen",
        "shape", "ms per layer alone (best of 3)"
    );
    let row = |r: &CpuShapeResult| {
        let times: Vec<String> = r
            .times
            .iter()
            .map(|(c, ms)| format!("{} {ms:.1}", c.name()))
            .collect();
        println!(
            "{:<26} {:<66} {}",
            r.shape,
            times.join(", "),
            r.chosen.name()
        );
    };
    let results = tune(model, frame, options, REPS, row)?;
    record(&mut file, &key, &results);
    file.save(path, "fidnet tune cache: device, layer shape, choice, ms")?;
    println!(
        "tuned      {} shapes in {:.1} s for {key}",
        results.len(),
        t.elapsed().as_secs_f64()
    );
    println!("wrote      {}", path.display());
    Ok(())
}

/// `fidnet tune --device cpu`: each precision asked (f32, bf16) on the vector path this process
/// runs (`FIDNET_CPU_PATH` may ask a narrower one).
pub fn cmd_tune_cpu(a: &TuneArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let frame = (sensor.height as usize, sensor.width as usize);
    let model = Model::load_spec(&a.weights, 0)?;
    let path = cache_path(&a.tune_cache)?;
    println!(
        "model      {} at {}×{} on the CPU",
        a.weights, frame.0, frame.1
    );
    for &p in &a.precision {
        tune_and_store(&model, frame, p.cpu()?, &path)?;
    }
    Ok(())
}

/// Where the CPU's choices come from for `flags`.
pub fn source(flags: &TuneFlags) -> TuneSource {
    flags
        .tune_cache
        .clone()
        .map_or(TuneSource::DefaultCache, TuneSource::Cache)
}

/// With `--tune`, measures `model`'s 3×3 shapes at the sensor's size and stores the choices.
pub fn tune_if_asked(
    flags: &TuneFlags,
    model: &Model,
    sensor: &Sensor,
    precision: CpuPrecision,
) -> Result<()> {
    if flags.tune {
        let frame = (sensor.height as usize, sensor.width as usize);
        tune_and_store(model, frame, precision, &cache_path(&flags.tune_cache)?)?;
    }
    Ok(())
}

/// Measures first with `--tune`, then the CPU's stored choices for `model` (a damaged cache is
/// a note: the default kernels run).
pub fn tuning(
    flags: &TuneFlags,
    model: &Model,
    sensor: &Sensor,
    precision: CpuPrecision,
) -> Result<Option<Arc<CpuTuning>>> {
    tune_if_asked(flags, model, sensor, precision)?;
    match cpu_tuning(&source(flags), sensor, precision) {
        Ok(t) => Ok(t.map(Arc::new)),
        Err(e) => {
            eprintln!("note: ignoring the CPU tune cache: {e}; using the default kernels");
            Ok(None)
        }
    }
}
