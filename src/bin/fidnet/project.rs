//! `fidnet project`: the network's input tensor of one scan, on the CPU or a GPU.

use std::time::Instant;

use fidnet::error::Result;
use fidnet::io::scan::Scan;
use fidnet::sensor::Sensor;

use crate::args::{DeviceArg, ProjectArgs};
use crate::{ms, warn_bad_intensities, warn_not_projected};

pub fn cmd_project(a: &ProjectArgs) -> Result<()> {
    let sensor = a.sensor.sensor()?;
    for out in a.save_input.iter().chain(&a.png) {
        fidnet::io::batch::check_single_output(out, std::slice::from_ref(&a.scan))?;
    }
    let t = Instant::now();
    let scan = a.sensor.read(&a.scan)?;
    let t_read = ms(t);
    warn_bad_intensities(&scan);
    let (stats, input, range, times): (
        _,
        fidnet::stages::projection::InputTensor,
        Vec<f32>,
        Vec<(&str, f64)>,
    ) = match a.device {
        DeviceArg::Cpu => {
            let t = Instant::now();
            let p = fidnet::stages::projection::project(&scan, &sensor)?;
            let t_proj = ms(t);
            let t = Instant::now();
            let input = fidnet::stages::projection::build_input(&p, &sensor, !a.no_normals);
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
        fidnet::io::npy::write_f32(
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
        let s = fidnet::tools::viz::row_scale_for(h);
        fidnet::tools::viz::write_png_rgb(
            path,
            w,
            h * s,
            &fidnet::tools::viz::range_image_rgb(&range, h, w, s),
        )?;
        println!("wrote      {}", path.display());
    }
    Ok(())
}

type GpuProjectResult = (
    fidnet::stages::projection::ProjectionStats,
    fidnet::stages::projection::InputTensor,
    Vec<f32>,
    Vec<(&'static str, f64)>,
);

fn gpu_project(scan: &Scan, sensor: &Sensor, normals: bool) -> Result<GpuProjectResult> {
    let t = Instant::now();
    let ctx = fidnet::gpu::GpuContext::new(None)?;
    let t_dev = ms(t);
    eprintln!("GPU: {}", ctx.describe());
    let t = Instant::now();
    let projector = fidnet::gpu::frame::projection::GpuProjector::new(
        &ctx,
        sensor,
        scan.points.len().max(1) as u32,
        normals,
    )?;
    let t_make = ms(t);
    let t = Instant::now();
    let out = projector.run(scan)?;
    let t_run = ms(t);
    Ok((
        out.stats,
        out.input,
        out.range,
        vec![
            ("device setup", t_dev),
            ("pipelines + buffers", t_make),
            (
                "GPU projection + fill + normals (incl. upload, read-back)",
                t_run,
            ),
        ],
    ))
}
