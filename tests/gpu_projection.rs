//! GPU projection stage (`fidnet::gpu::frame::projection`) against the CPU reference (`fidnet::stages::projection`).
//!
//! The GPU tests return early when there is no adapter (see `common::gpu`); the shader-validation and
//! column-formula tests need no GPU.

mod common;

use std::time::Instant;

use fidnet::gpu::frame::projection::{
    column_of_yaw, shader_sources, GpuProjectionOutput, GpuProjector,
};
use fidnet::gpu::GpuContext;
use fidnet::io::scan::{read_scan, Scan};
use fidnet::sensor::Sensor;
use fidnet::stages::projection::{
    build_input, column_of, fill_nearest, gaussian_blur_7, project, Projection, NOT_PROJECTED,
};

fn load(path: &std::path::Path) -> Scan {
    read_scan(path, None).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// Every kernel parses, validates and specialises with naga, and stays within the WebGPU default limits
/// (≤ 256 invocations, ≤ 8 storage buffers, ≤ 16 KiB workgroup memory).
fn shaders_validate_offline() {
    use naga::valid::{Capabilities, ValidationFlags, Validator};
    for k in shader_sources() {
        let (name, src, consts) = (k.name, k.wgsl, k.constants);
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
        let info = Validator::new(ValidationFlags::all(), Capabilities::empty())
            .validate(&module)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
        let mut pc = naga::back::PipelineConstants::default();
        for (k, v) in &consts {
            pc.insert(k.to_string(), *v);
        }
        let (m, _) = naga::back::pipeline_constants::process_overrides(
            &module,
            &info,
            Some((naga::ShaderStage::Compute, "main")),
            &pc,
        )
        .unwrap_or_else(|e| panic!("{name}: overrides: {e:?}"));
        let ep = m
            .entry_points
            .iter()
            .find(|e| e.name == "main")
            .expect("main");
        let inv: u32 = ep.workgroup_size.iter().product();
        assert!(inv <= 256, "{name}: {inv} invocations");
        let mut storage = 0;
        let mut wg_bytes = 0u32;
        for (_, g) in m.global_variables.iter() {
            match g.space {
                naga::AddressSpace::Storage { .. } => storage += 1,
                naga::AddressSpace::WorkGroup => wg_bytes += m.types[g.ty].inner.size(m.to_ctx()),
                _ => {}
            }
        }
        assert!(storage <= 8, "{name}: {storage} storage buffers");
        assert!(
            wg_bytes <= 16384,
            "{name}: {wg_bytes} bytes of workgroup memory"
        );
        assert!(!src.contains("enable subgroups"), "{name}");
    }
}

/// The column formula the GPU's step table is built from equals `projection::column_of`.
fn column_formula_matches_cpu() {
    let scan = load(&common::sample_scan());
    for w in [2048usize, 1024, 1000, 7] {
        let bad = scan
            .points
            .iter()
            .filter(|p| column_of(p[0], p[1], w) != column_of_yaw(-p[1].atan2(p[0]), w))
            .count();
        assert_eq!(bad, 0, "W = {w}");
    }
}

/// What one comparison found (printed by the tests).
#[derive(Debug, Default)]
struct Parity {
    pixel_mismatches: usize,
    unproj_mismatches: usize,
    image_mismatches: usize,
    channel_max_err: f32,
    channel_bit_mismatches: usize,
    filled: usize,
    normal_max_err: f32,
    normal_within: f64,
    masked_zero_sign_mismatches: usize,
    label_mismatches: usize,
}

/// Compares a GPU frame with the CPU reference for the same scan and sensor, asserting exact parity of
/// everything but the normals and the normals' tolerance (1e-4 on ≥ 99.9 % of filled pixels).
fn compare(
    name: &str,
    gpu: &GpuProjector,
    out: &GpuProjectionOutput,
    cpu: &Projection,
    sensor: &Sensor,
) -> Parity {
    let (h, w) = (cpu.height, cpu.width);
    let n = h * w;
    let mut r = Parity::default();
    for i in 0..cpu.px.len() {
        let want = if cpu.px[i] == NOT_PROJECTED {
            NOT_PROJECTED
        } else {
            cpu.py[i] * w as u32 + cpu.px[i]
        };
        if out.pixel[i] != want {
            if r.pixel_mismatches < 5 {
                eprintln!(
                    "{name}: point {i} {:?}: GPU pixel {} CPU {want}",
                    cpu.unproj_range[i], out.pixel[i]
                );
            }
            r.pixel_mismatches += 1;
        }
        if out.unproj_range[i].to_bits() != cpu.unproj_range[i].to_bits() {
            r.unproj_mismatches += 1;
        }
    }
    assert_same(&format!("{name}: px"), &out.px, &cpu.px);
    assert_same(&format!("{name}: py"), &out.py, &cpu.py);
    for p in 0..n {
        if out.idx[p] != cpu.idx[p] || out.range[p].to_bits() != cpu.range[p].to_bits() {
            r.image_mismatches += 1;
        }
    }
    assert_eq!(out.stats, cpu.stats, "{name}: stats");
    r.filled = cpu.stats.filled_pixels;

    let with_normals = out.input.channels == 8;
    let want = build_input(cpu, sensor, with_normals);
    assert_eq!(out.input.channels, want.channels);
    assert_eq!(
        out.input.data.len(),
        want.data.len(),
        "input tensor lengths"
    );
    for c in 0..5 {
        for (a, b) in out.input.channel(c).iter().zip(want.channel(c)) {
            r.channel_max_err = r.channel_max_err.max((a - b).abs());
            r.channel_bit_mismatches += (a.to_bits() != b.to_bits()) as usize;
        }
    }
    if with_normals {
        let mut worst = (0usize, 0usize, 0usize, 0.0f32, 0.0f32);
        let mut within = 0usize;
        for p in 0..n {
            let filled = cpu.idx[p] >= 0;
            let mut ok = true;
            for c in 5..8 {
                let (a, b) = (out.input.channel(c)[p], want.channel(c)[p]);
                let e = (a - b).abs();
                if cpu.idx[p] <= 0 {
                    // Masked: a zero carrying the sign of the normal, as in the reference.
                    assert_eq!((a, b), (0.0, 0.0), "{name}: masked pixel {p} channel {c}");
                    r.masked_zero_sign_mismatches += (a.to_bits() != b.to_bits()) as usize;
                }
                if !filled {
                    continue;
                }
                ok &= e <= 1e-4;
                if e > r.normal_max_err || e.is_nan() {
                    r.normal_max_err = e;
                    worst = (p / w, p % w, c, a, b);
                }
            }
            within += (filled && ok) as usize;
        }
        r.normal_within = within as f64 / r.filled as f64;
        eprintln!(
            "{name}: worst normal error {:.3e} at row {} col {} channel {} (GPU {} CPU {}); {:.4}% of filled pixels within 1e-4",
            r.normal_max_err, worst.0, worst.1, worst.2, worst.3, worst.4, 100.0 * r.normal_within
        );
        let fill = fill_nearest(&cpu.range, h, w);
        let g = gpu.read_fill().expect("read fill");
        assert_eq!(
            fill.labels.len(),
            g.labels.len(),
            "{name}: fill label counts"
        );
        r.label_mismatches = fill
            .labels
            .iter()
            .zip(&g.labels)
            .filter(|(a, b)| a != b)
            .count();
        assert_same(&format!("{name}: fill distances"), &g.dist, &fill.dist);
        assert_same(
            &format!("{name}: nearest fill"),
            &bits(&g.nearest),
            &bits(&fill.nearest),
        );
        let blur = gaussian_blur_7(&fill.nearest, h, w);
        assert_same(&format!("{name}: blur"), &bits(&g.blurred), &bits(&blur));
    }
    eprintln!("{name}: {r:?}");
    assert_eq!(r.pixel_mismatches, 0, "{name}: pixels");
    assert_eq!(r.unproj_mismatches, 0, "{name}: unproj_range");
    assert_eq!(r.image_mismatches, 0, "{name}: idx/range images");
    assert_eq!(
        r.channel_bit_mismatches, 0,
        "{name}: channels 0–4 (max error {})",
        r.channel_max_err
    );
    assert_eq!(r.label_mismatches, 0, "{name}: fill labels");
    if with_normals {
        assert!(
            r.normal_within >= 0.999,
            "{name}: normals within 1e-4 on {}",
            r.normal_within
        );
    }
    r
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Panics with the number of differing entries and the first one (not the whole vectors).
fn assert_same<T: PartialEq + std::fmt::Debug>(what: &str, gpu: &[T], cpu: &[T]) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: lengths");
    let bad = gpu.iter().zip(cpu).filter(|(a, b)| a != b).count();
    if bad > 0 {
        let i = gpu.iter().zip(cpu).position(|(a, b)| a != b).unwrap();
        panic!(
            "{what}: {bad} of {} differ, first at {i}: GPU {:?} CPU {:?}",
            gpu.len(),
            gpu[i],
            cpu[i]
        );
    }
}

fn sample_frame_matches_cpu(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let scan = load(&common::sample_scan());
    let sensor = Sensor::default();
    let cpu = project(&scan, &sensor).expect("cpu projection");
    let gpu = GpuProjector::new(ctx, &sensor, scan.points.len() as u32, true).expect("projector");
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let t0 = Instant::now();
    let out = gpu.run(&scan).expect("gpu run");
    let first = ms(t0);
    let mut run_ms = f64::INFINITY;
    let mut out2 = None;
    for _ in 0..3 {
        let t = Instant::now();
        out2 = Some(gpu.run(&scan).expect("gpu run"));
        run_ms = run_ms.min(ms(t));
    }
    let out2 = out2.unwrap();
    // The passes alone (points already on the device, nothing read back).
    let mut passes_ms = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        gpu.encode(
            &mut enc,
            gpu.points_buffer(),
            None,
            scan.points.len() as u32,
        )
        .expect("encode");
        ctx.queue.submit(Some(enc.finish()));
        ctx.device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("poll");
        passes_ms = passes_ms.min(ms(t));
    }
    eprintln!(
        "sample frame ({} points, 64×2048) on {}: run() (upload + passes + read-back) {first:.1} ms first, \
         {run_ms:.1} ms best of 3; passes alone {passes_ms:.1} ms best of 3",
        scan.points.len(),
        ctx.describe()
    );
    assert!(out == out2, "two runs differ");
    let r = compare("sample", &gpu, &out, &cpu, &sensor);
    assert_eq!(r.filled, 99_545);
    assert!(
        r.normal_max_err <= 1e-3,
        "worst normal error {}",
        r.normal_max_err
    );
}

fn sample_frame_without_normals(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let scan = load(&common::sample_scan());
    let sensor = Sensor::default();
    let cpu = project(&scan, &sensor).expect("cpu projection");
    let gpu = GpuProjector::new(ctx, &sensor, scan.points.len() as u32, false).expect("projector");
    assert_eq!(gpu.channels(), 5);
    assert!(gpu.labels_buffer().is_none());
    let out = gpu.run(&scan).expect("gpu run");
    compare("sample/5ch", &gpu, &out, &cpu, &sensor);
}

/// Deterministic xorshift for the synthetic images.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Hole filling and blur on hand-made images: labels, distances, nearest fill and blur equal the CPU's.
fn fill_matches_cpu_on_synthetic_images(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    // (name, H, W, image)
    let mut cases: Vec<(String, usize, usize, Vec<f32>)> = Vec::new();
    let random = |rng: &mut Rng, h: usize, w: usize, density: f32| -> Vec<f32> {
        (0..h * w)
            .map(|_| {
                let u = rng.unit();
                if u < density {
                    1.0 + 79.0 * rng.unit()
                } else if u < density * 1.1 {
                    // Valid but not a seed (0.1 < r < 0.9): shifts the depth table (the reference's quirk).
                    0.5
                } else if u < density * 1.2 {
                    0.05
                } else {
                    -1.0
                }
            })
            .collect()
    };
    for &(h, w, d) in &[
        (1usize, 300usize, 0.05f32),
        (40, 1, 0.1),
        (7, 513, 0.02),
        (9, 257, 0.01),
        (16, 256, 0.3),
        (5, 1000, 0.002),
        (3, 2049, 0.001),
        (33, 97, 0.5),
    ] {
        cases.push((
            format!("random {h}x{w} density {d}"),
            h,
            w,
            random(&mut rng, h, w, d),
        ));
    }
    // Lattice of seeds two pixels apart: every hole is equidistant from several seeds (tie rules).
    let (h, w) = (11, 300);
    cases.push((
        "lattice ties".into(),
        h,
        w,
        (0..h * w)
            .map(|p| {
                if (p / w) % 2 == 0 && (p % w) % 2 == 0 {
                    1.0 + (p % 17) as f32
                } else {
                    -1.0
                }
            })
            .collect(),
    ));
    let (h, w) = (12, 700);
    cases.push((
        "diagonal ties".into(),
        h,
        w,
        (0..h * w)
            .map(|p| {
                if ((p / w) + (p % w)) % 5 == 0 {
                    2.0 + (p % 13) as f32
                } else {
                    -1.0
                }
            })
            .collect(),
    ));
    // Rows without any seed between seeded rows, and a band of seeds at the bottom only.
    let (h, w) = (14, 333);
    let mut img = random(&mut rng, h, w, 0.05);
    for v in &mut img[2 * w..9 * w] {
        *v = -1.0;
    }
    cases.push(("seedless rows".into(), h, w, img));
    let (h, w) = (10, 64);
    cases.push((
        "bottom band".into(),
        h,
        w,
        (0..h * w)
            .map(|p| {
                if p / w == h - 1 && p % 9 == 4 {
                    5.0
                } else {
                    -1.0
                }
            })
            .collect(),
    ));
    cases.push(("single seed".into(), 6, 50, {
        let mut v = vec![-1.0f32; 300];
        v[137] = 3.0;
        v
    }));
    cases.push(("no seeds, some valid".into(), 4, 20, {
        let mut v = vec![-1.0f32; 80];
        v[10] = 0.5;
        v[70] = 0.3;
        v
    }));
    cases.push(("empty".into(), 3, 9, vec![-1.0f32; 27]));
    cases.push(("single pixel".into(), 1, 1, vec![7.0]));

    let mut by_shape: std::collections::BTreeMap<(usize, usize), GpuProjector> = Default::default();
    for (name, h, w, img) in &cases {
        let gpu = by_shape.entry((*h, *w)).or_insert_with(|| {
            let sensor = Sensor {
                name: "custom".into(),
                height: *h as u32,
                width: *w as u32,
                ..Sensor::default()
            };
            GpuProjector::new(ctx, &sensor, 1, true).expect("projector")
        });
        let g = gpu.run_fill(img).expect("gpu fill");
        let cpu = fill_nearest(img, *h, *w);
        assert_eq!(cpu.labels.len(), g.labels.len(), "fill label counts");
        let bad = cpu
            .labels
            .iter()
            .zip(&g.labels)
            .filter(|(a, b)| a != b)
            .count();
        if bad > 0 {
            let p = cpu
                .labels
                .iter()
                .zip(&g.labels)
                .position(|(a, b)| a != b)
                .unwrap();
            panic!(
                "{name}: {bad} labels differ, first at row {} col {}: GPU {} (d {}) CPU {} (d {})",
                p / w,
                p % w,
                g.labels[p],
                g.dist[p],
                cpu.labels[p],
                cpu.dist[p]
            );
        }
        assert_same(&format!("{name}: distances"), &g.dist, &cpu.dist);
        assert_same(
            &format!("{name}: nearest"),
            &bits(&g.nearest),
            &bits(&cpu.nearest),
        );
        let blur = gaussian_blur_7(&cpu.nearest, *h, *w);
        assert_same(&format!("{name}: blur"), &bits(&g.blurred), &bits(&blur));
    }
}

/// nuScenes (HDL-32E, ring rows) and RELLIS VLP-32C (beam-table rows): GPU equals CPU.
fn ring_and_beam_table_sensors_match_cpu(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    for (file, preset) in [
        (
            "nuscenes_hdl32e_LIDAR_TOP_1532402927647951.pcd.bin",
            "hdl32e",
        ),
        ("rellis3d_velodyne_vlp32c_000104.bin", "vlp32c"),
    ] {
        let scan = load(&common::test_data().join(file));
        let sensor = Sensor::preset(preset).expect("preset");
        let cpu = project(&scan, &sensor).expect("cpu projection");
        let gpu =
            GpuProjector::new(ctx, &sensor, scan.points.len() as u32, true).expect("projector");
        let out = gpu.run(&scan).expect("gpu run");
        compare(preset, &gpu, &out, &cpu, &sensor);
    }
}

/// One projector, frames of different sizes (capacity larger than n): every frame equals the CPU's, so
/// no state leaks from a larger frame into a smaller one.
fn varying_point_counts_under_one_projector(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let full = load(&common::sample_scan());
    let sensor = Sensor::default();
    let gpu =
        GpuProjector::new(ctx, &sensor, full.points.len() as u32 + 1000, true).expect("projector");
    for n in [full.points.len(), 30_000, 1, 80_000] {
        let mut scan = full.clone();
        // Take every k-th point so the smaller frames still cover the whole image sparsely.
        let k = full.points.len().div_ceil(n);
        scan.points = full.points.iter().step_by(k).take(n).copied().collect();
        let cpu = project(&scan, &sensor).expect("cpu projection");
        let out = gpu.run(&scan).expect("gpu run");
        assert_eq!(out.pixel.len(), scan.points.len());
        compare(
            &format!("{} points", scan.points.len()),
            &gpu,
            &out,
            &cpu,
            &sensor,
        );
    }
    // An application-owned point buffer recorded into the application's encoder gives what `run` gives,
    // right after a larger frame.
    let mut part = full.clone();
    part.points.truncate(50_000);
    let want = gpu.run(&part).expect("gpu run");
    gpu.run(&full).expect("gpu run");
    let buf = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("application points"),
        size: part.points.len() as u64 * 16 + 4096,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    ctx.queue
        .write_buffer(&buf, 0, bytemuck::cast_slice(&part.points));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    gpu.encode(&mut enc, &buf, None, part.points.len() as u32)
        .expect("encode");
    ctx.queue.submit(Some(enc.finish()));
    let pixel: Vec<u32> = ctx
        .read_buffer(gpu.pixel_buffer(), 0, part.points.len() as u64 * 4)
        .expect("read");
    assert_same("encode: pixel", &pixel, &want.pixel);
    let input: Vec<f32> = ctx
        .read_buffer(gpu.input_buffer(), 0, want.input.data.len() as u64 * 4)
        .expect("read");
    assert_same("encode: input", &bits(&input), &bits(&want.input.data));
    let mut too_many = full.clone();
    too_many
        .points
        .resize(full.points.len() + 1001, [1.0, 0.0, 0.0, 0.0]);
    assert!(gpu.run(&too_many).is_err());
}

/// A sensor with sizes that are no power of two and another field of view (spherical rows, normals):
/// the step tables and the fill work for any shape.
fn odd_sized_sensor_matches_cpu(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let scan = load(&common::sample_scan());
    let sensor = Sensor {
        name: "custom".into(),
        height: 45,
        width: 1000,
        fov_up_deg: 4.5,
        fov_down_deg: -26.0,
        remission_scale: 0.5,
        ..Sensor::default()
    };
    let cpu = project(&scan, &sensor).expect("cpu projection");
    let gpu = GpuProjector::new(ctx, &sensor, scan.points.len() as u32, true).expect("projector");
    let out = gpu.run(&scan).expect("gpu run");
    compare("45x1000", &gpu, &out, &cpu, &sensor);
}

/// The organized RELLIS Ouster scan (rows from the storage order; 53,364 all-zero points are left out).
fn organized_scan_matches_cpu(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let scan = load(&common::test_data().join("rellis3d_ouster_os1_64_000104.bin"));
    let sensor = Sensor::preset("os1-64").expect("preset");
    let cpu = project(&scan, &sensor).expect("cpu projection");
    assert!(cpu.stats.not_projected >= 53_364);
    let gpu = GpuProjector::new(ctx, &sensor, scan.points.len() as u32, true).expect("projector");
    let out = gpu.run(&scan).expect("gpu run");
    compare("os1-64", &gpu, &out, &cpu, &sensor);
}

/// Hand-made points for the special cases: exact duplicates (equal depths → lowest index), NaN, ±inf,
/// the origin, overflowing squares, signed zeros and the other special paths of atan2f, points straight
/// up and down, subnormal coordinates, and rings outside the image.
fn edge_case_points_match_cpu(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let sample = load(&common::sample_scan());
    let mut pts: Vec<[f32; 4]> = sample.points[..3000].to_vec();
    for i in (0..3000).step_by(7) {
        pts.push(sample.points[i]);
    }
    let specials: [[f32; 4]; 24] = [
        [f32::NAN, 1.0, 1.0, 0.5],
        [1.0, f32::INFINITY, 1.0, 0.5],
        [1.0, 1.0, f32::NEG_INFINITY, 0.5],
        [0.0, 0.0, 0.0, 0.5],
        [-0.0, 0.0, -0.0, 0.5],
        [3e19, 1.0, 1.0, 0.5],
        [5.0, 0.0, 1.0, 0.2],
        [5.0, -0.0, 1.0, 0.2],
        [-5.0, 0.0, 1.0, 0.2],
        [-5.0, -0.0, 1.0, 0.2],
        [0.0, 5.0, 1.0, 0.2],
        [-0.0, -5.0, 1.0, 0.2],
        [1.0, 0.3, -0.1, 0.2],
        [1.0, -7.0, 0.4, 0.2],
        [-5.0, 1e-30, 0.5, 0.2],
        [1e-25, 5.0, 0.5, 0.2],
        [-1e-25, -5.0, 0.5, 0.2],
        [0.0, 0.0, 4.0, 0.2],
        [0.0, 0.0, -4.0, 0.2],
        [-5.0, 1e-40, 0.5, 0.2],
        [7.0, 7.0, 7.0, 0.2],
        [-7.0, 7.0, -7.0, 0.2],
        [1e-3, 2e-3, 1e-3, 0.2],
        [0.05, 0.05, 0.02, 0.2],
    ];
    pts.extend_from_slice(&specials);
    // A near-origin point (r < 0.9, not a seed) and a duplicate of it.
    pts.push([0.3, 0.2, 0.1, 0.9]);
    pts.push([0.3, 0.2, 0.1, 0.1]);
    let scan = Scan {
        points: pts.clone(),
        ring: None,
        source: "edge cases".into(),
    };
    let sensor = Sensor::default();
    let cpu = project(&scan, &sensor).expect("cpu projection");
    let gpu = GpuProjector::new(ctx, &sensor, pts.len() as u32, true).expect("projector");
    let out = gpu.run(&scan).expect("gpu run");
    compare("edge cases", &gpu, &out, &cpu, &sensor);

    // Ring rows, including rings past the image (left out) and both ring orders.
    let rings: Vec<u16> = (0..pts.len()).map(|i| (i * 7 % 40) as u16).collect();
    for ring0_top in [false, true] {
        let sensor = Sensor {
            ring0_top,
            ..Sensor::preset("hdl32e").expect("preset")
        };
        let scan = Scan {
            points: pts.clone(),
            ring: Some(rings.clone()),
            source: "edge cases with rings".into(),
        };
        let cpu = project(&scan, &sensor).expect("cpu projection");
        assert!(cpu.stats.not_projected > pts.len() / 10);
        let gpu = GpuProjector::new(ctx, &sensor, pts.len() as u32, true).expect("projector");
        let out = gpu.run(&scan).expect("gpu run");
        compare(
            &format!("rings, ring0_top {ring0_top}"),
            &gpu,
            &out,
            &cpu,
            &sensor,
        );
    }
}

test_main!(
    cpu: [
        shaders_validate_offline,
        column_formula_matches_cpu,
    ],
    gpu: [
        sample_frame_matches_cpu,
        sample_frame_without_normals,
        fill_matches_cpu_on_synthetic_images,
        ring_and_beam_table_sensors_match_cpu,
        varying_point_counts_under_one_projector,
        odd_sized_sensor_matches_cpu,
        organized_scan_matches_cpu,
        edge_case_points_match_cpu,
    ],
);
