//! Opening the library's pipeline from the command line's flags: the one place the binary turns
//! device, precision, executor and tuning flags into [`fidnet::pipeline::OpenOptions`] and opens
//! the pipeline through the library's front door.

use fidnet::error::Result;
#[cfg(feature = "bag")]
use fidnet::pipeline::Pipeline;
#[cfg(feature = "bag")]
use fidnet::stages::postprocess::KnnParams;

#[cfg(feature = "bag")]
use crate::args::StreamPipelineArgs;
use crate::args::{AutoDeviceArg, CpuExecutorArg, PrecisionArg, TuneFlags};

/// The library's [`fidnet::pipeline::OpenOptions`] for these flags (tune source: the hook of
/// [`crate::tune::apply`], see [`open_pipeline`]).
pub fn open_options(
    device: AutoDeviceArg,
    adapter: &Option<String>,
    precision: PrecisionArg,
    cpu_executor: CpuExecutorArg,
    post: fidnet::stages::postprocess::PostProcess,
    capacity: u32,
) -> fidnet::pipeline::OpenOptions {
    use fidnet::pipeline::DeviceChoice;
    fidnet::pipeline::OpenOptions {
        device: match device {
            AutoDeviceArg::Auto => DeviceChoice::Auto,
            AutoDeviceArg::Gpu => DeviceChoice::Gpu,
            AutoDeviceArg::Cpu => DeviceChoice::Cpu,
        },
        adapter: adapter.clone(),
        precision: precision.choice(),
        cpu_executor: cpu_executor.get(),
        post,
        tune: fidnet::pipeline::TuneSource::Defaults,
        capacity,
    }
}

/// Opens the pipeline through the library's front door, with `--tune-cache` / `--tune` applied by
/// [`crate::tune::apply`] (which can measure and reports untuned shapes).
pub fn open_pipeline(
    model: fidnet::model::Model,
    sensor: fidnet::sensor::Sensor,
    options: &fidnet::pipeline::OpenOptions,
    tuning: &TuneFlags,
) -> Result<fidnet::pipeline::Pipeline> {
    let mut tune = |ctx: &mut fidnet::gpu::GpuContext,
                    model: &fidnet::model::Model,
                    sensor: &fidnet::sensor::Sensor,
                    precision| {
        let size = (sensor.height as usize, sensor.width as usize);
        crate::tune::apply(ctx, model, size, precision, tuning)
    };
    // The GPU's choices come through the hook; the CPU's from the cache the flags name, measured
    // first with --tune when the command runs on the CPU.
    let mut options = options.clone();
    options.tune = crate::tune_cpu::source(tuning);
    // The pipeline reads the cache itself when it opens on the CPU: only the measuring is here.
    if options.device == fidnet::pipeline::DeviceChoice::Cpu {
        crate::tune_cpu::tune_if_asked(tuning, &model, &sensor, options.precision.cpu()?)?;
    }
    let pipeline = fidnet::pipeline::Pipeline::open_with(model, sensor, &options, &mut tune)?;
    for n in pipeline.notes() {
        eprintln!("note: {n}");
    }
    Ok(pipeline)
}

/// The pipeline of the streaming commands (`fidnet bag`, `fidnet node`).
#[cfg(feature = "bag")]
pub fn open_stream_pipeline(p: &StreamPipelineArgs) -> Result<Pipeline> {
    let precision = p.precision;
    let sensor = p.sensor.sensor()?;
    let post = p.post.get(KnnParams::default());
    let model = fidnet::model::Model::load_spec(&p.weights, p.seed)?;
    let options = open_options(
        p.device,
        &p.adapter,
        precision,
        p.cpu_executor,
        post,
        fidnet::pipeline::DEFAULT_GPU_CAPACITY,
    );
    open_pipeline(model, sensor, &options, &p.tuning)
}

/// The device a streaming command runs on, for its first lines.
#[cfg(feature = "bag")]
pub fn describe(pipe: &Pipeline) -> String {
    match pipe.gpu_context() {
        Some(ctx) => format!("GPU: {}", ctx.describe()),
        None => "CPU (fast executor)".into(),
    }
}
