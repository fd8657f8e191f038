//! `fidnet tune`, and the tune cache for the GPU subcommands (`--tune-cache`, `--tune`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use fidnet::error::{Error, Result};
use fidnet::gpu::network::{layer_shapes, LayerVariant, PlanOptions};
use fidnet::gpu::tune::{adapter_key, default_cache_path, tune, use_cache, ShapeResult, TuneCache};
use fidnet::gpu::GpuContext;
use fidnet::gpu::Precision;
use fidnet::model::Model;

use crate::args::{TuneArgs, TuneFlags};

fn cache_path(explicit: &Option<PathBuf>) -> Result<PathBuf> {
    explicit.clone().or_else(default_cache_path).ok_or_else(|| {
        Error::InvalidSetting("no cache directory (HOME unset): pass --tune-cache PATH".into())
    })
}

/// The layer shapes of `model` at `height × width` in `precision` on `ctx`.
fn shapes(
    ctx: &GpuContext,
    model: &Model,
    size: (usize, usize),
    precision: Precision,
) -> Result<Vec<LayerVariant>> {
    let opts = PlanOptions {
        precision,
        ..Default::default()
    };
    layer_shapes(ctx, model, size.0, size.1, &opts)
}

/// Tunes `layers` on `ctx`, prints a row per shape, stores the choices in the cache at `path`.
fn tune_and_store(ctx: &GpuContext, layers: &[LayerVariant], path: &Path) -> Result<()> {
    let t = Instant::now();
    let names = |r: &ShapeResult| -> String {
        let n: Vec<&str> = layers
            .iter()
            .filter(|l| l.shape == r.shape)
            .map(|l| l.name.as_str())
            .collect();
        n.join(" ")
    };
    println!(
        "{:<26} {:>9}  {:<54} {:<16} layers",
        "shape", "slice", "ms per dispatch of the slice", "chosen"
    );
    // A damaged cache is refused before minutes of measuring, not after.
    let mut cache = TuneCache::load(path)?;
    let all: Vec<_> = layers.iter().map(|l| l.shape).collect();
    let results = tune(ctx, &all, |r| {
        let times: Vec<String> = r
            .times
            .iter()
            .map(|(v, ms)| format!("{} {ms:.1}", v.name()))
            .collect();
        println!(
            "{:<26} {:>9}  {:<54} {:<16} {}",
            r.shape.key(),
            format!("{}x{}", r.rows, r.cols),
            times.join(", "),
            r.chosen.name(),
            names(r)
        );
    })?;
    let key = adapter_key(ctx);
    cache.update(&key, &results);
    cache.save(path)?;
    println!(
        "tuned      {} shapes in {:.1} s on {}",
        results.len(),
        t.elapsed().as_secs_f64(),
        ctx.describe()
    );
    println!("wrote      {}", path.display());
    Ok(())
}

pub fn cmd_tune(a: &TuneArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    let size = (sensor.height as usize, sensor.width as usize);
    let model = Model::load_spec(&a.weights, 0)?;
    let ctx = GpuContext::new(a.adapter.as_deref())?;
    let path = cache_path(&a.tune_cache)?;
    println!(
        "model      {} at {}×{} on {}",
        a.weights,
        size.0,
        size.1,
        ctx.describe()
    );
    for &p in &a.precision {
        let layers = shapes(&ctx, &model, size, p.gpu()?)?;
        tune_and_store(&ctx, &layers, &path)?;
    }
    Ok(())
}

/// Sets `ctx.tuning` from the cache (tuning first with `--tune`); says once when the adapter has no
/// choice for some of the model's layer shapes.
pub fn apply(
    ctx: &mut GpuContext,
    model: &Model,
    size: (usize, usize),
    precision: Precision,
    flags: &TuneFlags,
) -> Result<()> {
    let path = match cache_path(&flags.tune_cache) {
        Ok(p) => p,
        Err(e) if !flags.tune => {
            eprintln!("note: {e}; using the default kernels");
            return Ok(());
        }
        Err(e) => return Err(e),
    };
    if flags.tune {
        let layers = shapes(ctx, model, size, precision)?;
        tune_and_store(ctx, &layers, &path)?;
    }
    // A damaged cache is not worth failing a run for: say so and use the defaults.
    if let Err(e) = use_cache(ctx, &path) {
        eprintln!("note: ignoring the tune cache: {e}");
    }
    let layers = shapes(ctx, model, size, precision)?;
    let untuned = layers.iter().filter(|l| !l.tuned).count();
    if untuned > 0 {
        eprintln!(
            "note: {untuned} of {} layer shapes have no tuned kernel on this adapter (default kernel); \
             `fidnet tune` measures them (or pass --tune)",
            layers.len()
        );
    }
    Ok(())
}
