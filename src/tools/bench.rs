//! `fidnet bench`: times the whole pipeline, scan in → labels out, on a GPU (per-stage timestamps) or
//! on the CPU reference, and reports median / min / max per stage, GFLOP/s from the known operation
//! counts, and the GPU memory the pipeline allocated.

use std::time::Instant;

use serde::Serialize;

use crate::cpu::fast::{FastCpuNetwork, LayerStat};
use crate::cpu::{CpuExecutor, CpuPrecision, CpuSetup, PreparedCpu};
use crate::error::Result;
use crate::gpu::frame::segmenter::{Segmenter, SegmenterOptions};
use crate::gpu::network::VariantRow;
use crate::gpu::GpuContext;
use crate::io::scan::Scan;
use crate::model::Model;
use crate::sensor::Sensor;
use crate::stages::postprocess::PostProcess;

/// Timing of one stage over the measured iterations.
#[derive(Clone, Debug, PartialEq)]
pub struct StageStat {
    /// Stage name.
    pub name: String,
    /// Median milliseconds.
    pub median_ms: f64,
    /// Fastest.
    pub min_ms: f64,
    /// Slowest.
    pub max_ms: f64,
    /// Floating-point operations of the stage per frame (convolutions; 0 for the others).
    pub flops: u64,
}

/// A benchmark result.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchReport {
    /// `gpu` or `cpu`.
    pub kind: String,
    /// Adapter name (or the CPU), driver and backend.
    pub device: String,
    /// `f32` / `f16` (GPU activations), or `f32` / `bf16 (… kernel, f32 sums)` (CPU).
    pub precision: String,
    /// Post-processing method.
    pub post: String,
    /// Image size.
    pub height: usize,
    /// Image size.
    pub width: usize,
    /// Points in the scan.
    pub points: usize,
    /// Measured iterations.
    pub iters: usize,
    /// Warm-up iterations (not measured).
    pub warmup: usize,
    /// Per-stage timing (GPU timestamps, or CPU wall clock per stage).
    pub stages: Vec<StageStat>,
    /// Whole frame by wall clock, scan in → labels out: (median, min, max) ms.
    pub frame_ms: (f64, f64, f64),
    /// FLOPs of one frame (convolutions).
    pub frame_flops: u64,
    /// Bytes of every buffer the pipeline created on the GPU, at their allocated sizes (its buffer
    /// registry).
    pub gpu_memory_bytes: Option<u64>,
    /// [`BenchReport::gpu_memory_bytes`] per category (activations, weights as packed, scratch,
    /// projector, post-processing, staging, uniforms, queries); empty on the CPU.
    pub gpu_memory: Vec<(String, u64)>,
    /// Bytes the driver allocator reports in use after the run (all of the device), when available.
    pub allocator_bytes: Option<u64>,
    /// Per-layer times of the fast CPU executor for 1 and 2 threads (empty otherwise).
    pub layers: Vec<LayerRow>,
    /// Peak resident memory of the process (`VmHWM`), when known.
    pub peak_rss_bytes: Option<u64>,
    /// GPU: the convolution kernel variant of every layer (head input slice), in execution order.
    pub variants: Vec<VariantRow>,
}

fn stats(v: &mut [f64]) -> (f64, f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    let n = v.len();
    let med = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    (med, v[0], v[n - 1])
}

fn collect(
    names: &[String],
    samples: &[Vec<(String, f64)>],
    flops: &[(String, u64)],
) -> Vec<StageStat> {
    names
        .iter()
        .map(|name| {
            let mut v: Vec<f64> = samples
                .iter()
                .filter_map(|s| s.iter().find(|(n, _)| n == name).map(|x| x.1))
                .collect();
            let (median_ms, min_ms, max_ms) = stats(&mut v);
            let flops = flops
                .iter()
                .find(|(n, _)| n == name)
                .map(|x| x.1)
                .unwrap_or(0);
            StageStat {
                name: name.clone(),
                median_ms,
                min_ms,
                max_ms,
                flops,
            }
        })
        .collect()
}

/// Benchmarks the GPU pipeline (projection to post-processing) on `ctx`.
pub fn bench_gpu(
    ctx: &GpuContext,
    model: &Model,
    sensor: &Sensor,
    scan: &Scan,
    options: &SegmenterOptions,
    iters: usize,
    warmup: usize,
) -> Result<BenchReport> {
    let seg = Segmenter::new(ctx, model, sensor, options)?;
    let mut samples = vec![];
    let mut walls = vec![];
    for i in 0..warmup + iters.max(1) {
        let t = Instant::now();
        let (_, times) = seg.timed_frame(scan)?;
        let wall = t.elapsed().as_secs_f64() * 1e3;
        if i >= warmup {
            samples.push(times);
            walls.push(wall);
        }
    }
    let names: Vec<String> = samples
        .first()
        .map(|s| s.iter().map(|x| x.0.clone()).collect())
        .unwrap_or_default();
    let flops = seg.network().stage_flops().to_vec();
    let frame_flops = flops.iter().map(|x| x.1).sum();
    let info = ctx.describe();
    Ok(BenchReport {
        kind: "gpu".into(),
        device: info,
        precision: format!("{:?}", options.precision).to_lowercase(),
        post: options.post.to_string(),
        height: sensor.height as usize,
        width: sensor.width as usize,
        points: scan.points.len(),
        iters: iters.max(1),
        warmup,
        stages: collect(&names, &samples, &flops),
        frame_ms: stats(&mut walls),
        frame_flops,
        gpu_memory_bytes: Some(seg.memory_bytes()),
        gpu_memory: seg
            .memory()
            .into_iter()
            .map(|(c, b)| (c.name().to_string(), b))
            .collect(),
        allocator_bytes: ctx
            .device
            .generate_allocator_report()
            .map(|r| r.total_allocated_bytes),
        layers: vec![],
        peak_rss_bytes: peak_rss_bytes(),
        variants: seg.network().variant_rows(),
    })
}

/// `fidnet bench --list-dispatches`: the frame listing of `seg` for `scan` (rings when it has
/// them), then the buffer table (id, category, bytes, usage, label).
pub fn describe_frame(seg: &Segmenter, scan: &Scan) -> Result<String> {
    let listing = seg.frame_listing(scan.ring.is_some())?;
    let mut s = listing.describe();
    s.push_str("buffers:\n");
    for b in &listing.buffers {
        s.push_str(&format!(
            "  #{:<4} {:<16} {:>12} {:?} {}\n",
            b.id.0,
            b.category.name(),
            b.size,
            b.usage,
            b.label
        ));
    }
    s.push_str(&format!(
        "GPU memory {:.1} MiB in the frame's buffers, at their allocated sizes\n",
        mib(seg.memory_bytes())
    ));
    for (c, bytes) in seg.memory() {
        s.push_str(&format!("  {:<16} {:>10.1} MiB\n", c.name(), mib(bytes)));
    }
    Ok(s)
}

/// Per stage, how many layers run with each kernel variant: `kernels  STAGE  N× VARIANT, …` lines.
pub fn variant_table(variants: &[VariantRow]) -> String {
    let mut rows: Vec<(String, Vec<(String, usize)>)> = vec![];
    for v in variants {
        let name = format!("{}{}", v.variant, if v.tuned { "" } else { " (default)" });
        // One row per stage, in first-run order (the head's input slices run between stages).
        let at = match rows.iter().position(|r| r.0 == v.stage) {
            Some(i) => i,
            None => {
                rows.push((v.stage.clone(), vec![]));
                rows.len() - 1
            }
        };
        let counts = &mut rows[at].1;
        match counts.iter_mut().find(|c| c.0 == name) {
            Some(c) => c.1 += 1,
            None => counts.push((name, 1)),
        }
    }
    rows.iter()
        .map(|(stage, counts)| {
            let c: Vec<String> = counts.iter().map(|(n, k)| format!("{k}× {n}")).collect();
            format!("kernels    {stage:<8} {}\n", c.join(", "))
        })
        .collect()
}

/// Benchmarks the fast CPU executor (the default of `bench --cpu`); see [`bench_cpu_with`].
pub fn bench_cpu(
    model: &Model,
    sensor: &Sensor,
    scan: &Scan,
    post: PostProcess,
    iters: usize,
    warmup: usize,
) -> Result<BenchReport> {
    bench_cpu_with(
        model,
        sensor,
        scan,
        post,
        iters,
        warmup,
        CpuSetup::default(),
    )
}

/// Benchmarks a CPU executor (in the precision of `setup`) the same way as the GPU (wall clock per stage), then, for the fast one,
/// times every layer with 1 and 2 threads; reports the process's peak resident memory.
pub fn bench_cpu_with(
    model: &Model,
    sensor: &Sensor,
    scan: &Scan,
    post: PostProcess,
    iters: usize,
    warmup: usize,
    setup: CpuSetup,
) -> Result<BenchReport> {
    let t = Instant::now();
    let cpu = PreparedCpu::with_setup(setup.clone(), model)?;
    let prepare_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut samples = vec![];
    let mut walls = vec![];
    let mut last_input = None;
    for i in 0..warmup + iters.max(1) {
        let t0 = Instant::now();
        let frame = crate::pipeline::run_cpu(model, &cpu, sensor, &post, scan, false)?;
        if i >= warmup {
            samples.push(frame.times);
            walls.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        last_input = Some(frame.input);
    }
    let names: Vec<String> = samples
        .first()
        .map(|s| s.iter().map(|x| x.0.clone()).collect())
        .unwrap_or_default();
    let flops: Vec<(String, u64)> = model
        .net
        .stage_macs(sensor.height as usize, sensor.width as usize)
        .into_iter()
        .map(|(s, m)| (s, 2 * m))
        .collect();
    let frame_flops = flops.iter().map(|x| x.1).sum();
    let layers = match (&cpu, &last_input) {
        (PreparedCpu::Fast(f), Some(input)) => layer_profile(f, input, &[1, 2], iters.clamp(1, 3))?,
        _ => vec![],
    };
    let name = match setup.executor {
        CpuExecutor::Fast => "CPU fast executor",
        CpuExecutor::Reference => "CPU reference",
    };
    Ok(BenchReport {
        kind: "cpu".into(),
        device: format!(
            "{name}, {} threads, {} (weights prepared in {prepare_ms:.0} ms)",
            rayon::current_num_threads(),
            kernels_of(cpu.precision())
        ),
        precision: cpu.precision().describe(),
        post: post.to_string(),
        height: sensor.height as usize,
        width: sensor.width as usize,
        points: scan.points.len(),
        iters: iters.max(1),
        warmup,
        stages: collect(&names, &samples, &flops),
        frame_ms: stats(&mut walls),
        frame_flops,
        gpu_memory_bytes: None,
        gpu_memory: vec![],
        allocator_bytes: None,
        layers,
        peak_rss_bytes: peak_rss_bytes(),
        variants: vec![],
    })
}

/// Which kernels run the network's GEMMs, for the report's device line.
fn kernels_of(precision: CpuPrecision) -> String {
    let simd = crate::cpu::fast::simd::level().describe();
    match precision {
        CpuPrecision::F32 => format!("{simd} kernels"),
        CpuPrecision::Bf16(k) => format!("{} bf16 GEMMs, {simd} transforms", k.name()),
    }
}

/// Per-layer time of the fast executor, best of `iters` runs, for each thread count.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerRow {
    /// Threads of the rayon pool.
    pub threads: usize,
    /// The step's statistics (time = the fastest run).
    pub stat: LayerStat,
}

fn layer_profile(
    net: &FastCpuNetwork,
    input: &crate::stages::projection::InputTensor,
    threads: &[usize],
    iters: usize,
) -> Result<Vec<LayerRow>> {
    let mut rows = vec![];
    for &n in threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| crate::error::Error::InvalidSetting(format!("thread pool: {e}")))?;
        let mut best: Vec<LayerStat> = vec![];
        for _ in 0..iters {
            let (_, stats) = pool.install(|| net.forward_profiled(input, false))?;
            if best.is_empty() {
                best = stats;
            } else {
                for (b, s) in best.iter_mut().zip(stats) {
                    b.ms = b.ms.min(s.ms);
                }
            }
        }
        rows.extend(best.into_iter().map(|stat| LayerRow { threads: n, stat }));
    }
    Ok(rows)
}

/// The cooperative-matrix conv against the plain one on `ctx`'s adapter (`fidnet bench
/// --self-check`): one line per precision and shape, then the verdict.
pub fn coop_self_check(ctx: &GpuContext) -> Result<String> {
    use crate::gpu::conv::algo::coop;
    use crate::gpu::conv::{ConvPipelines, Precision};
    use std::fmt::Write as _;
    let (name, driver) = coop::adapter_and_driver(ctx);
    let config = match coop::availability(ctx) {
        Ok(c) => c,
        Err(why) => {
            return Ok(format!(
                "cooperative matrices not available on {name} (driver {driver}): {why}\n"
            ))
        }
    };
    let mut out = format!(
        "cooperative matrices on {name} (driver {driver}), subgroup size {}\n",
        config.subgroup
    );
    for p in [Precision::F32, Precision::F16] {
        let candidate = coop::ConvCoop::new(ctx, p)?;
        let plain = ConvPipelines::new(ctx, p)?;
        let check = coop::self_check(ctx, &candidate, &plain, coop::SelfCheckOptions::default())?;
        for s in &check.shapes {
            let verdict = if s.passed() { "pass" } else { "FAIL" };
            let _ = writeln!(
                out,
                "self-check {p:?} {:<7} max|err| {:.3e} tolerance {:.3e} {verdict}",
                s.shape, s.max_err, s.tolerance
            );
        }
        let _ = match check.warning() {
            Some(w) => writeln!(out, "{w}"),
            None => writeln!(
                out,
                "self-check {p:?}: conv_coop agrees with the plain kernel"
            ),
        };
    }
    Ok(out)
}

/// The process's peak resident set (`VmHWM` in `/proc/self/status`), where the system reports it.
pub fn peak_rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

fn mib(b: u64) -> f64 {
    b as f64 / (1024.0 * 1024.0)
}

impl BenchReport {
    /// A table for people.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!("device     {}\n", self.device));
        s.push_str(&format!(
            "frame      {}×{}, {} points, {} precision, post-processing {}, {} iterations after {} warm-up\n",
            self.height, self.width, self.points, self.precision, self.post, self.iters, self.warmup
        ));
        s.push_str(&format!(
            "{:<18} {:>10} {:>10} {:>10} {:>10}\n",
            "stage", "median ms", "min ms", "max ms", "GFLOP/s"
        ));
        for st in &self.stages {
            let g = if st.flops > 0 && st.median_ms > 0.0 {
                format!("{:.1}", st.flops as f64 / st.median_ms / 1e6)
            } else {
                "-".into()
            };
            s.push_str(&format!(
                "{:<18} {:>10.3} {:>10.3} {:>10.3} {:>10}\n",
                st.name, st.median_ms, st.min_ms, st.max_ms, g
            ));
        }
        let sum: f64 = self.stages.iter().map(|x| x.median_ms).sum();
        s.push_str(&format!("{:<18} {:>10.3}\n", "sum of stages", sum));
        let (m, lo, hi) = self.frame_ms;
        s.push_str(&format!(
            "{:<18} {:>10.3} {:>10.3} {:>10.3} {:>10.1}   ({:.1} frames/s, {:.1} GFLOP per frame)\n",
            "frame (wall)",
            m,
            lo,
            hi,
            self.frame_flops as f64 / m / 1e6,
            1e3 / m,
            self.frame_flops as f64 / 1e9
        ));
        if let Some(b) = self.gpu_memory_bytes {
            s.push_str(&format!(
                "GPU memory {:.1} MiB in the frame's buffers, at their allocated sizes",
                mib(b)
            ));
            if let Some(a) = self.allocator_bytes {
                s.push_str(&format!(
                    " ({:.1} MiB in use on the device per its allocator)",
                    mib(a)
                ));
            }
            s.push('\n');
            for (name, bytes) in &self.gpu_memory {
                s.push_str(&format!("  {name:<16} {:>10.1} MiB\n", mib(*bytes)));
            }
        }
        if let Some(b) = self.peak_rss_bytes {
            s.push_str(&format!(
                "peak RSS   {:.1} MiB (VmHWM of the process)\n",
                mib(b)
            ));
        }
        s.push_str(&variant_table(&self.variants));
        s.push_str(&self.layer_table());
        s
    }

    /// The per-layer table (fast CPU executor): time, effective GFLOP/s counted with the direct
    /// convolution's FLOPs, and the multiplications the kernels actually do.
    fn layer_table(&self) -> String {
        let mut s = String::new();
        for threads in [1, 2] {
            let rows: Vec<&LayerStat> = self
                .layers
                .iter()
                .filter(|r| r.threads == threads)
                .map(|r| &r.stat)
                .collect();
            if rows.is_empty() {
                continue;
            }
            s.push_str(&format!(
                "\nper layer, {threads} thread(s), best of runs\n{:<58} {:<14} {:>9} {:>9} {:>10} {:>10}\n",
                "layer", "algorithm", "ms", "GFLOP/s", "GMAC dir.", "GMAC done"
            ));
            for r in &rows {
                s.push_str(&format!(
                    "{:<58} {:<14} {:>9.2} {:>9.1} {:>10.3} {:>10.3}\n",
                    r.name,
                    r.algo,
                    r.ms,
                    2.0 * r.direct_macs as f64 / r.ms / 1e6,
                    r.direct_macs as f64 / 1e9,
                    r.done_macs as f64 / 1e9
                ));
            }
            let ms: f64 = rows.iter().map(|r| r.ms).sum();
            let dir: u64 = rows.iter().map(|r| r.direct_macs).sum();
            let done: u64 = rows.iter().map(|r| r.done_macs).sum();
            s.push_str(&format!(
                "{:<58} {:<14} {:>9.2} {:>9.1} {:>10.3} {:>10.3}\n",
                "all layers",
                "",
                ms,
                2.0 * dir as f64 / ms / 1e6,
                dir as f64 / 1e9,
                done as f64 / 1e9
            ));
        }
        s
    }

    /// JSON for machines (pretty-printed, one trailing newline): the report's fields, `frame_ms` as
    /// `{median, min, max}`, `gpu_memory` as category → bytes, each stage with its `gflops` (null
    /// where it has no FLOPs or took no time) and each layer row as `{threads, name, algo, ms,
    /// direct_macs, done_macs}`.
    pub fn to_json(&self) -> String {
        let json = BenchJson {
            kind: &self.kind,
            device: &self.device,
            precision: &self.precision,
            post: &self.post,
            height: self.height,
            width: self.width,
            points: self.points,
            iters: self.iters,
            warmup: self.warmup,
            frame_ms: FrameJson {
                median: self.frame_ms.0,
                min: self.frame_ms.1,
                max: self.frame_ms.2,
            },
            frame_flops: self.frame_flops,
            gpu_memory_bytes: self.gpu_memory_bytes,
            gpu_memory: NamedMap(&self.gpu_memory),
            allocator_bytes: self.allocator_bytes,
            peak_rss_bytes: self.peak_rss_bytes,
            layers: self
                .layers
                .iter()
                .map(|r| LayerJson {
                    threads: r.threads,
                    name: &r.stat.name,
                    algo: &r.stat.algo,
                    ms: r.stat.ms,
                    direct_macs: r.stat.direct_macs,
                    done_macs: r.stat.done_macs,
                })
                .collect(),
            variants: &self.variants,
            stages: self
                .stages
                .iter()
                .map(|st| StageJson {
                    name: &st.name,
                    median_ms: st.median_ms,
                    min_ms: st.min_ms,
                    max_ms: st.max_ms,
                    flops: st.flops,
                    gflops: (st.flops > 0 && st.median_ms > 0.0)
                        .then(|| st.flops as f64 / st.median_ms / 1e6),
                })
                .collect(),
        };
        // Strings, numbers, options, sequences and string-keyed maps: serde_json always serialises them.
        let mut s = serde_json::to_string_pretty(&json).expect("a bench report serialises");
        s.push('\n');
        s
    }
}

/// [`BenchReport::to_json`]'s object, in its key order.
#[derive(Serialize)]
struct BenchJson<'a> {
    kind: &'a str,
    device: &'a str,
    precision: &'a str,
    post: &'a str,
    height: usize,
    width: usize,
    points: usize,
    iters: usize,
    warmup: usize,
    frame_ms: FrameJson,
    frame_flops: u64,
    gpu_memory_bytes: Option<u64>,
    gpu_memory: NamedMap<'a>,
    allocator_bytes: Option<u64>,
    peak_rss_bytes: Option<u64>,
    layers: Vec<LayerJson<'a>>,
    variants: &'a [VariantRow],
    stages: Vec<StageJson<'a>>,
}

#[derive(Serialize)]
struct FrameJson {
    median: f64,
    min: f64,
    max: f64,
}

#[derive(Serialize)]
struct LayerJson<'a> {
    threads: usize,
    name: &'a str,
    algo: &'a str,
    ms: f64,
    direct_macs: u64,
    done_macs: u64,
}

#[derive(Serialize)]
struct StageJson<'a> {
    name: &'a str,
    median_ms: f64,
    min_ms: f64,
    max_ms: f64,
    flops: u64,
    gflops: Option<f64>,
}

/// (name, bytes) pairs as a JSON object, in their order.
struct NamedMap<'a>(&'a [(String, u64)]);

impl Serialize for NamedMap<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (name, bytes) in self.0 {
            m.serialize_entry(name, bytes)?;
        }
        m.end()
    }
}
