//! `fidnet verify`: the CPU reference and a GPU on the same input, compared stage by stage.

use std::time::Instant;

use fidnet::error::{Error, Result};
use fidnet::stages::postprocess::PostProcess;

use crate::args::VerifyArgs;
use crate::{scan_or_sample, warn_bad_intensities, warn_not_projected};

pub fn cmd_verify(a: &VerifyArgs) -> Result<()> {
    let precision = a.precision.gpu()?;
    let sensor = a.sensor.sensor()?;
    let scan_path = scan_or_sample(&a.scan)?;
    let scan = a.sensor.read(&scan_path)?;
    warn_bad_intensities(&scan);
    let model = fidnet::model::Model::load_spec(&a.weights, a.seed)?;
    let mut ctx = fidnet::gpu::GpuContext::new(a.adapter.as_deref())?;
    let size = (sensor.height as usize, sensor.width as usize);
    crate::tune::apply(&mut ctx, &model, size, precision, &a.tuning)?;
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
    let tol = fidnet::tools::parity::tolerance(precision);
    println!("tolerance   max|gpu−cpu| ≤ {tol:e}·(1 + max|cpu|) per stage; labels must agree wherever the CPU's top-2 logit margin exceeds 4× that");
    let t = Instant::now();
    let cpu_t = Instant::now();
    // Against the reference executor: the plain direct convolution.
    let reference = fidnet::cpu::PreparedCpu::Reference;
    let frame =
        fidnet::pipeline::run_cpu(&model, &reference, &sensor, &PostProcess::None, &scan, true)?;
    let cpu_ms = cpu_t.elapsed().as_secs_f64() * 1e3;
    warn_not_projected(&scan_path, &frame.projection.stats);
    let (input, cpu) = (&frame.input, &frame.forward);
    let mut failed = false;
    let mut row = |name: &str, gpu: &[f32], cpu: &[f32], tol: f32| -> Result<()> {
        let d = fidnet::tools::parity::compare_stage(name, gpu, cpu, tol)?;
        failed |= !d.ok;
        println!(
            "{name:<10} max abs {:<10.3e} max rel {:<10.3e} (max |cpu| {:<9.3}) {}",
            d.max_abs,
            d.max_rel,
            d.max_ref,
            if d.ok { "ok" } else { "FAIL" }
        );
        Ok(())
    };
    println!("stage      comparison");
    // Input: the GPU projection against the CPU reference (channels 0–4 and the normals).
    let projector = fidnet::gpu::frame::projection::GpuProjector::new(
        &ctx,
        &sensor,
        scan.points.len().max(1) as u32,
        model.net.wants_normals(),
    )?;
    let gpu_in = projector.run(&scan)?;
    row("input", &gpu_in.input.data, &input.data, 1e-4)?;
    let opts = fidnet::gpu::network::PlanOptions {
        precision,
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
    net.upload_input(input)?;
    let (labels, _) = net.run(false)?;
    let gpu_ms = gpu_t.elapsed().as_secs_f64() * 1e3;
    print!(
        "{}",
        fidnet::tools::bench::variant_table(&net.variant_rows())
    );
    for (name, fm) in &cpu.stages {
        let g = net.read_stage(name)?;
        row(name, &g.data, &fm.data, tol)?;
    }
    let npix = cpu.logits.height * cpu.logits.width;
    let gpu_labels = labels.get(..npix).unwrap_or(&labels);
    let l = fidnet::tools::parity::compare_labels(gpu_labels, &cpu.logits, &cpu.labels, tol)?;
    failed |= !l.ok();
    println!(
        "{:<10} {}/{} agree ({:.4}%); {}/{} where the margin is decisive {}",
        "labels",
        l.agree,
        l.total,
        100.0 * l.agree as f64 / l.total as f64,
        l.decisive_agree,
        l.decisive,
        if l.ok() { "ok" } else { "FAIL" }
    );
    println!("time        CPU reference {cpu_ms:.0} ms, GPU (plan + run + read-back) {gpu_ms:.0} ms, total {:.1} s", t.elapsed().as_secs_f64());
    if failed {
        return Err(Error::InvalidSetting(
            "verification failed: a stage is outside the tolerance".into(),
        ));
    }
    Ok(())
}
