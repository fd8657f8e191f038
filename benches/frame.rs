//! `cargo bench --bench frame`: the whole pipeline on the bundled sample frame (64×2048, released shapes
//! with random weights), on the best GPU adapter and on the CPU reference, with the per-stage table of
//! `fidnet bench`. `FIDNET_BENCH_ITERS` (default 10) and `FIDNET_BENCH_WIDTH` (default 2048) adjust it;
//! `FIDNET_BENCH_CPU=0` skips the CPU run.

use fidnet::gpu::frame::segmenter::SegmenterOptions;
use fidnet::model::random::Topology;

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> fidnet::Result<()> {
    let iters = env("FIDNET_BENCH_ITERS", 10);
    let sensor = fidnet::sensor::Sensor {
        width: env("FIDNET_BENCH_WIDTH", 2048) as u32,
        ..Default::default()
    };
    let scan = fidnet::io::scan::read_scan(std::path::Path::new("data/sample/000000.bin"), None)?;
    let model = fidnet::model::Model::random(&Topology::released(), 0)?;
    match fidnet::gpu::GpuContext::new(None) {
        Ok(ctx) => {
            for precision in [
                fidnet::gpu::conv::Precision::F32,
                fidnet::gpu::conv::Precision::F16,
            ] {
                if precision == fidnet::gpu::conv::Precision::F16
                    && !ctx.features.contains(wgpu::Features::SHADER_F16)
                {
                    continue;
                }
                let opts = SegmenterOptions {
                    precision,
                    capacity: scan.points.len() as u32,
                    ..Default::default()
                };
                let r =
                    fidnet::tools::bench::bench_gpu(&ctx, &model, &sensor, &scan, &opts, iters, 2)?;
                println!("{}", r.table());
            }
        }
        Err(e) => eprintln!("no GPU: {e}"),
    }
    if env("FIDNET_BENCH_CPU", 1) == 1 {
        let r = fidnet::tools::bench::bench_cpu(
            &model,
            &sensor,
            &scan,
            Default::default(),
            iters.min(3),
            1,
        )?;
        print!("{}", r.table());
    }
    Ok(())
}
