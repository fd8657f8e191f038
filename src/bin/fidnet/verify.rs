//! `fidnet verify`: the CPU reference and a GPU on the same input, compared stage by stage.

use std::time::Instant;

use fidnet::error::{Error, Result};
use fidnet::postprocess::PostProcess;

use crate::args::{PrecisionArg, VerifyArgs};
use crate::{scan_or_sample, warn_bad_intensities, warn_not_projected};

/// Documented tolerances of `fidnet verify`: a stage passes when max |gpu − cpu| ≤ tol · (1 + max |cpu|).
fn verify_tolerance(p: PrecisionArg) -> f32 {
    match p {
        // bf16 is refused before (verify compares the GPU with the reference).
        PrecisionArg::F32 | PrecisionArg::Bf16 => 1e-4,
        // Shared with the cooperative-matrix conv's self-check.
        PrecisionArg::F16 => fidnet::gpu::coop::F16_TOLERANCE,
    }
}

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
    let tol = verify_tolerance(a.precision);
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
    let mut row = |name: &str, gpu: &[f32], cpu: &[f32], tol: f32| {
        let (mut e, mut m, mut rel) = (0.0f32, 0.0f32, 0.0f32);
        for (g, c) in gpu.iter().zip(cpu) {
            let d = (g - c).abs();
            e = e.max(d);
            m = m.max(c.abs());
            rel = rel.max(d / c.abs().max(1e-3));
        }
        let ok = e <= tol * (1.0 + m);
        failed |= !ok;
        println!(
            "{name:<10} max abs {e:<10.3e} max rel {rel:<10.3e} (max |cpu| {m:<9.3}) {}",
            if ok { "ok" } else { "FAIL" }
        );
    };
    println!("stage      comparison");
    // Input: the GPU projection against the CPU reference (channels 0–4 and the normals).
    let projector = fidnet::gpu::projection::GpuProjector::new(
        &ctx,
        &sensor,
        scan.points.len().max(1) as u32,
        model.net.wants_normals(),
    )?;
    let gpu_in = projector.run(&scan)?;
    row("input", &gpu_in.input.data, &input.data, 1e-4);
    let opts = fidnet::gpu::network::PlanOptions {
        precision: a.precision.gpu()?,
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
        fidnet::bench::variant_table(&fidnet::bench::variant_rows(&net))
    );
    for (name, fm) in &cpu.stages {
        let g = net.read_stage(name)?;
        row(name, &g.data, &fm.data, tol);
    }
    let lg = &cpu.logits;
    let npix = lg.height * lg.width;
    let lmax = lg.data.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let (mut agree, mut decisive, mut decisive_agree) = (0usize, 0usize, 0usize);
    for (p, &label) in labels.iter().enumerate().take(npix) {
        let (mut b1, mut b2) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
        for c in 0..lg.channels {
            let v = lg.data[c * npix + p];
            if v > b1 {
                b2 = b1;
                b1 = v;
            } else if v > b2 {
                b2 = v;
            }
        }
        let same = label == cpu.labels[p];
        agree += same as usize;
        if b1 - b2 > 4.0 * tol * (1.0 + lmax) {
            decisive += 1;
            decisive_agree += same as usize;
        }
    }
    let ok = decisive == decisive_agree;
    failed |= !ok;
    println!(
        "{:<10} {agree}/{npix} agree ({:.4}%); {decisive_agree}/{decisive} where the margin is decisive {}",
        "labels",
        100.0 * agree as f64 / npix as f64,
        if ok { "ok" } else { "FAIL" }
    );
    println!("time        CPU reference {cpu_ms:.0} ms, GPU (plan + run + read-back) {gpu_ms:.0} ms, total {:.1} s", t.elapsed().as_secs_f64());
    if failed {
        return Err(Error::InvalidSetting(
            "verification failed: a stage is outside the tolerance".into(),
        ));
    }
    Ok(())
}
