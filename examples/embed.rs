//! Embedding fidnet in a GPU application.
//!
//! The application owns the wgpu device and queue, keeps its points in its own GPU buffer, records its
//! own compute pass, and records fidnet's whole pipeline (projection → network → NLA) into the same
//! command encoder. fidnet writes a label per point into a buffer the application gave it; nothing goes
//! through the CPU in between.
//!
//! ```sh
//! cargo run --release --example embed -- data/sample/000000.bin data/demo_w4.safetensors out.label
//! ```

use std::path::Path;

use fidnet::gpu::frame::segmenter::{Segmenter, SegmenterOptions};
use fidnet::gpu::GpuContext;
use wgpu::util::DeviceExt;

/// The application's own kernel: counts the points above the sensor (z > 0), standing in for whatever
/// the application does with its point cloud in the same frame.
const APP_KERNEL: &str = r#"
@group(0) @binding(0) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> above: atomic<u32>;
@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) n: vec3<u32>) {
    let i = gid.y * n.x * 256u + gid.x;
    if i < arrayLength(&points) && points[i].z > 0.0 {
        atomicAdd(&above, 1u);
    }
}
"#;

/// Runs the example on `scan` with `weights` and returns (labels as learning classes, points above z = 0).
pub fn run(scan_path: &Path, weights: &Path) -> fidnet::Result<(Vec<u32>, u32)> {
    // 1. The application's device: its own instance, adapter and limits.
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        ..Default::default()
    }))
    .map_err(|e| fidnet::Error::NoAdapter(e.to_string()))?;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("application device"),
        required_features: adapter.features() & fidnet::gpu::wanted_features(),
        required_limits: adapter.limits(),
        experimental_features: wgpu::ExperimentalFeatures::disabled(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: wgpu::Trace::Off,
    }))
    .map_err(|e| fidnet::Error::NoAdapter(e.to_string()))?;

    // 2. fidnet on the application's device, made once.
    let ctx = GpuContext::from_device(device.clone(), queue.clone());
    let model = fidnet::model::Model::load(weights)?;
    let sensor = fidnet::sensor::Sensor::default();
    let segmenter = Segmenter::new(
        &ctx,
        &model,
        &sensor,
        &SegmenterOptions {
            capacity: 200_000,
            ..Default::default()
        },
    )?;

    // 3. The application's buffers: its points (already on the GPU) and where it wants the labels.
    let scan = fidnet::io::scan::read_scan(scan_path, None)?;
    let n = scan.points.len() as u32;
    let points = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("application points"),
        contents: bytemuck::cast_slice(&scan.points),
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
    });
    let labels = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("application labels"),
        size: n as u64 * 4,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let above = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("application counter"),
        contents: &[0u8; 4],
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
    });
    let readback = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("application readback"),
        size: n as u64 * 4 + 4,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("application kernel"),
        source: wgpu::ShaderSource::Wgsl(APP_KERNEL.into()),
    });
    let app_pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("application kernel"),
        layout: None,
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    let app_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &app_pipeline.get_bind_group_layout(0),
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: points.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: above.as_entire_binding(),
            },
        ],
    });

    // 4. One frame: the application's pass and fidnet's passes in one encoder, one submit.
    let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
        label: Some("application frame"),
    });
    {
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("application pass"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&app_pipeline);
        pass.set_bind_group(0, &app_bind, &[]);
        let groups = n.div_ceil(256);
        pass.dispatch_workgroups(groups.min(65535), groups.div_ceil(65535), 1);
    }
    segmenter.encode(&mut encoder, &points, None, n, &labels)?;
    encoder.copy_buffer_to_buffer(&labels, 0, &readback, 0, n as u64 * 4);
    encoder.copy_buffer_to_buffer(&above, 0, &readback, n as u64 * 4, 4);
    queue.submit(Some(encoder.finish()));

    // 5. Read the labels back (an application that keeps them on the GPU would skip this).
    let out: Vec<u32> = ctx.map_and_read(&readback, n as u64 * 4 + 4)?;
    Ok((out[..n as usize].to_vec(), out[n as usize]))
}

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        eprintln!("usage: embed SCAN.bin WEIGHTS.safetensors OUT.label");
        return std::process::ExitCode::FAILURE;
    }
    match run(Path::new(&args[1]), Path::new(&args[2])).and_then(|(labels, above)| {
        fidnet::io::output::write_predictions(Path::new(&args[3]), &labels)?;
        Ok((labels.len(), above))
    }) {
        Ok((n, above)) => {
            println!(
                "{n} labels written to {} ({above} points above the sensor)",
                args[3]
            );
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
