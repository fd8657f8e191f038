//! `fidnet tune`, and the tune cache for the GPU subcommands (`--tune-cache`, `--tune`).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fidnet::error::{Error, Result};
use fidnet::gpu::network::{layer_shapes, LayerVariant, PlanOptions};
use fidnet::gpu::tune::{
    adapter_key, default_cache_path, tune, tune_within, use_cache, ShapeResult, TuneCache,
};
use fidnet::gpu::GpuContext;
use fidnet::gpu::Precision;
use fidnet::gpu::TuneKey;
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

/// The distinct untuned shapes of `layers`, the most floating-point work per frame first (where a
/// better kernel saves the most).
fn untuned_by_work(layers: &[LayerVariant]) -> Vec<TuneKey> {
    let mut work: Vec<(TuneKey, u64)> = vec![];
    for l in layers.iter().filter(|l| !l.tuned) {
        match work.iter_mut().find(|(k, _)| *k == l.shape) {
            Some((_, w)) => *w += l.shape.conv.flops(),
            None => work.push((l.shape, l.shape.conv.flops())),
        }
    }
    work.sort_by_key(|w| std::cmp::Reverse(w.1));
    work.into_iter().map(|(k, _)| k).collect()
}

/// `--tune-budget`: tunes the untuned shapes of `layers` within `budget`, adds the choices to the
/// cache at `path` and makes `ctx` follow it; says what it did. A damaged cache is left as it is
/// (nothing tuned: the run goes on with the default rule).
fn tune_first_use(
    ctx: &mut GpuContext,
    layers: &[LayerVariant],
    path: &Path,
    budget: Duration,
) -> Result<()> {
    let mut cache = match TuneCache::load(path) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("note: not tuning on first use, the tune cache is damaged: {e}");
            return Ok(());
        }
    };
    let todo = untuned_by_work(layers);
    let t = Instant::now();
    let results = tune_within(ctx, &todo, budget, |r| {
        eprintln!(
            "tuning   {:<26} {} ({:.1} ms per dispatch of the slice)",
            r.shape.key(),
            r.chosen.name(),
            r.chosen_ms()
        )
    })?;
    cache.update(&adapter_key(ctx), &results);
    cache.save(path)?;
    eprintln!(
        "tuned    {} of {} untuned layer shapes in {:.1} s (budget {} s), stored in {}{}",
        results.len(),
        todo.len(),
        t.elapsed().as_secs_f64(),
        budget.as_secs(),
        path.display(),
        match todo.len() - results.len() {
            0 => String::new(),
            left => format!("; {left} left for the next run"),
        }
    );
    use_cache(ctx, path)
}

/// Sets `ctx.tuning` from the cache (tuning first with `--tune`, or the untuned shapes within
/// `--tune-budget`); says once when the adapter has no choice for some of the model's layer shapes.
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
    let mut layers = shapes(ctx, model, size, precision)?;
    if flags.tune_budget > 0 && layers.iter().any(|l| !l.tuned) {
        tune_first_use(ctx, &layers, &path, Duration::from_secs(flags.tune_budget))?;
        layers = shapes(ctx, model, size, precision)?;
    }
    let untuned = layers.iter().filter(|l| !l.tuned).count();
    if untuned > 0 {
        eprintln!(
            "note: {untuned} of {} layer shapes have no tuned kernel on this adapter (the default \
             rule's kernel); `fidnet tune` measures them (or pass --tune, or --tune-budget SECONDS)",
            layers.len()
        );
    }
    Ok(())
}
