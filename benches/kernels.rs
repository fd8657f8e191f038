//! `cargo bench --bench kernels`: single kernels on the best GPU adapter — 1×1 GEMM and 3×3 conv at the
//! network's shapes (GFLOP/s), NLA, KNN and projection on the bundled sample frame (points/s).
//! `FIDNET_BENCH_ITERS` (default 10) and `FIDNET_BENCH_WIDTH` (image width, default 2048).

use std::time::Instant;

use fidnet::gpu::conv::{ConvArgs, ConvKernel, ConvPipelines, ConvWeights, Precision};
use fidnet::gpu::GpuContext;

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Median milliseconds of `iters` runs of `f` (each submitted and waited for).
fn time(ctx: &GpuContext, iters: usize, mut f: impl FnMut(&mut wgpu::CommandEncoder)) -> f64 {
    let mut v = vec![];
    for i in 0..iters + 1 {
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        f(&mut enc);
        let t = Instant::now();
        ctx.queue.submit(Some(enc.finish()));
        ctx.device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("poll");
        if i > 0 {
            v.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

#[allow(clippy::too_many_arguments)]
fn conv_bench(
    ctx: &GpuContext,
    iters: usize,
    h: usize,
    w: usize,
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
) -> fidnet::Result<()> {
    let convs = ConvPipelines::new(ctx, Precision::F32)?;
    let weight = vec![0.01f32; cout * cin * k * k];
    let wts = ConvWeights::upload(
        ctx,
        Precision::F32,
        &weight,
        Some(&vec![0.0; cout]),
        cout,
        cin,
        k,
    )?;
    let input = ctx.storage_buffer(
        "bench in",
        (cin.div_ceil(4) * h * w * 16) as u64,
        wgpu::BufferUsages::empty(),
    );
    let (oh, ow) = (
        fidnet::cpu::conv::conv_out_size(h, k, stride),
        fidnet::cpu::conv::conv_out_size(w, k, stride),
    );
    let output = ctx.storage_buffer(
        "bench out",
        (cout.div_ceil(4) * oh * ow * 16) as u64,
        wgpu::BufferUsages::empty(),
    );
    let args = ConvArgs {
        input: &input,
        in_channels: (0, cin),
        in_h: h,
        in_w: w,
        output: &output,
        out_channels: (0, cout),
        residual: None,
        stride,
        leaky: true,
        accumulate: false,
        epilogue: true,
    };
    let call = convs.prepare(ctx, &wts, &args)?;
    let ms = time(ctx, iters, |enc| {
        let mut pass = enc.begin_compute_pass(&Default::default());
        call.encode(&mut pass);
    });
    println!(
        "conv {k}×{k}/{stride} {cin}→{cout} at {h}×{w}: {ms:.3} ms, {:.1} GFLOP/s",
        call.flops() as f64 / ms / 1e6
    );
    Ok(())
}

fn main() -> fidnet::Result<()> {
    let iters = env("FIDNET_BENCH_ITERS", 10);
    let w = env("FIDNET_BENCH_WIDTH", 2048);
    let ctx = match GpuContext::new(None) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("no GPU: {e}");
            return Ok(());
        }
    };
    println!("device {}", ctx.describe());
    // The layers that carry the cost (docs/reference.md §3.3): head 1×1s, stem 1×1, layer1 3×3s.
    conv_bench(&ctx, iters, 64, w, 1024, 512, 1, 1)?;
    conv_bench(&ctx, iters, 64, w, 512, 128, 1, 1)?;
    conv_bench(&ctx, iters, 64, w, 512, 128, 3, 1)?;
    conv_bench(&ctx, iters, 64, w, 128, 128, 3, 1)?;
    conv_bench(&ctx, iters, 64, w, 128, 128, 3, 2)?;

    let scan = fidnet::io::scan::read_scan(std::path::Path::new("data/sample/000000.bin"), None)?;
    let sensor = fidnet::sensor::Sensor {
        width: w as u32,
        ..Default::default()
    };
    let n = scan.points.len();
    let projector =
        fidnet::gpu::frame::projection::GpuProjector::new(&ctx, &sensor, n as u32, true)?;
    ctx.queue.write_buffer(
        projector.points_buffer(),
        0,
        bytemuck::cast_slice(&scan.points),
    );
    let ms = time(&ctx, iters, |enc| {
        projector
            .encode(enc, projector.points_buffer(), None, n as u32)
            .expect("encode")
    });
    println!(
        "projection + fill + normals: {ms:.3} ms, {:.1} Mpoints/s",
        n as f64 / ms / 1e3
    );

    let proj = fidnet::stages::projection::project(&scan, &sensor)?;
    let pred: Vec<u32> = (0..proj.height * proj.width)
        .map(|p| (p % 19 + 1) as u32)
        .collect();
    for post in [
        fidnet::stages::postprocess::PostProcess::Nla,
        "knn".parse()?,
    ] {
        let t = Instant::now();
        for _ in 0..iters {
            fidnet::gpu::frame::postprocess::run_on_gpu(&ctx, &post, &proj, &pred, 20)?;
        }
        let ms = t.elapsed().as_secs_f64() * 1e3 / iters as f64;
        println!(
            "{post} (incl. upload + read-back): {ms:.3} ms, {:.1} Mpoints/s",
            n as f64 / ms / 1e3
        );
    }
    Ok(())
}
