//! The whole network on the GPU against the CPU reference: random full-topology weights (narrow width,
//! written to safetensors and read back) on a crop of the real sample frame.

mod common;

use fidnet::gpu::conv::tune::TuneTable;
use fidnet::gpu::conv::Precision;
use fidnet::gpu::network::{layer_shapes, GpuNetwork, PlanOptions};
use fidnet::gpu::GpuContext;
use fidnet::model::random::{random_state_dict, Topology};
use fidnet::model::weights::{encode_safetensors, WeightFile};
use fidnet::model::Model;
use fidnet::sensor::Sensor;
use fidnet::stages::projection::{build_input, project, InputTensor};

/// Rows r0.. and columns c0.. of the sample's input tensor.
fn sample_crop(r0: usize, h: usize, c0: usize, w: usize) -> InputTensor {
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let sensor = Sensor::default();
    let full = build_input(&project(&scan, &sensor).unwrap(), &sensor, true);
    let mut data = Vec::with_capacity(8 * h * w);
    for c in 0..8 {
        for y in r0..r0 + h {
            let row = &full.channel(c)[y * full.width + c0..y * full.width + c0 + w];
            data.extend_from_slice(row);
        }
    }
    InputTensor {
        channels: 8,
        height: h,
        width: w,
        data,
    }
}

fn model(topo: &Topology, seed: u64, dtype: &str) -> Model {
    let bytes = encode_safetensors(&random_state_dict(topo, seed), dtype).unwrap();
    let wf = WeightFile::from_bytes(&bytes, std::path::Path::new("random.safetensors")).unwrap();
    Model::from_weight_file(&wf).unwrap()
}

/// max |gpu − cpu| and max |cpu| over a tensor.
fn errors(gpu: &[f32], cpu: &[f32]) -> (f32, f32) {
    assert_eq!(gpu.len(), cpu.len(), "tensor lengths");
    let mut e = 0.0f32;
    let mut m = 0.0f32;
    for (a, b) in gpu.iter().zip(cpu) {
        e = e.max((a - b).abs());
        m = m.max(b.abs());
    }
    (e, m)
}

fn check_on(ctx: &GpuContext, input: &InputTensor, m: &Model, opts: &PlanOptions, tol: f32) {
    let _g = common::gpu_lock();
    let cpu = fidnet::cpu::forward(m, input, true).unwrap();
    let gpu = GpuNetwork::new(ctx, m, input.height, input.width, opts, None).unwrap();
    gpu.upload_input(input).unwrap();
    let (labels, _) = gpu.run(false).unwrap();
    for (name, fm) in &cpu.stages {
        let g = gpu.read_stage(name).unwrap();
        assert_eq!(
            (g.channels, g.height, g.width),
            (fm.channels, fm.height, fm.width),
            "{name} shape"
        );
        let (e, mx) = errors(&g.data, &fm.data);
        eprintln!("{name:>7}: max abs err {e:.3e} (max |ref| {mx:.3})");
        assert!(
            e <= tol * (1.0 + mx),
            "{name}: error {e} > {tol}·(1 + {mx})"
        );
    }
    // Labels: identical wherever the CPU's top-2 margin exceeds 4× the logit tolerance. The GPU's
    // logits are within the tolerance of the CPU's (asserted here), so such a margin is more than
    // twice their largest error and no GPU logit can overtake the CPU's top one.
    let logits = &cpu.logits;
    let npix = logits.height * logits.width;
    let (mut agree, mut decisive, mut decisive_agree) = (0, 0, 0);
    let gpu_logits = gpu.read_logits().unwrap();
    let (lerr, lmax) = errors(&gpu_logits.data, &logits.data);
    assert!(
        lerr <= tol * (1.0 + lmax),
        "logits: error {lerr} > {tol}·(1 + {lmax})"
    );
    for (p, &label) in labels.iter().enumerate().take(npix) {
        let mut v: Vec<f32> = (0..logits.channels)
            .map(|c| logits.data[c * npix + p])
            .collect();
        v.sort_by(|a, b| b.partial_cmp(a).unwrap());
        let same = label == cpu.labels[p];
        agree += same as usize;
        if v[0] - v[1] > 4.0 * tol * (1.0 + lmax) {
            decisive += 1;
            decisive_agree += same as usize;
        }
    }
    eprintln!(
        "labels: {agree}/{npix} agree; {decisive_agree}/{decisive} where the margin is decisive"
    );
    assert!(
        decisive > 0,
        "no pixel has a decisive margin: the label check checked nothing"
    );
    assert_eq!(decisive, decisive_agree);
}

fn whole_network_matches_cpu_on_a_sample_crop(ctx: &GpuContext) {
    let input = sample_crop(24, 16, 960, 128);
    let m = model(&Topology::narrow(8), 7, "F32");
    check_on(
        ctx,
        &input,
        &m,
        &PlanOptions {
            keep_stages: true,
            ..Default::default()
        },
        2e-4,
    );
}

fn whole_network_matches_cpu_with_tensors_split_into_chunks(ctx: &GpuContext) {
    // An 8 KiB binding limit splits every feature map into several buffers, as lavapipe's 128 MiB does
    // at 64×2048: exercises accumulating input chunks, output chunks and chunked residuals.
    let input = sample_crop(30, 8, 100, 24);
    let m = model(&Topology::narrow(8), 11, "F32");
    let opts = PlanOptions {
        keep_stages: true,
        max_binding_bytes: Some(8192),
        ..Default::default()
    };
    check_on(ctx, &input, &m, &opts, 2e-4);
}

fn whole_network_in_f16_is_close_to_cpu(ctx: &GpuContext) {
    let input = sample_crop(24, 16, 960, 128);
    let m = model(&Topology::narrow(8), 7, "F16");
    check_on(
        ctx,
        &input,
        &m,
        &PlanOptions {
            keep_stages: true,
            precision: Precision::F16,
            ..Default::default()
        },
        3e-2,
    );
}

/// A context whose tuning gives layer i the (i + offset)-th variant that computes it: every variant
/// runs somewhere in the network (Winograd on 3×3 stride-1 layers, every direct tile elsewhere).
fn tuned_context(
    ctx: &GpuContext,
    m: &Model,
    input: &InputTensor,
    opts: &PlanOptions,
    offset: usize,
) -> GpuContext {
    let layers = layer_shapes(ctx, m, input.height, input.width, opts).unwrap();
    let mut table = TuneTable::default();
    for (i, l) in layers.iter().enumerate() {
        let vs: Vec<_> = (l.shape.variants().into_iter())
            .filter(|v| v.available_on(ctx, l.shape.precision))
            .collect();
        table.insert(&l.shape, vs[(i + offset) % vs.len()]);
    }
    let mut tuned = ctx.clone();
    tuned.tuning = Some(std::sync::Arc::new(table));
    tuned
}

fn whole_network_with_every_variant_matches_cpu(ctx: &GpuContext) {
    let input = sample_crop(24, 16, 960, 128);
    let m = model(&Topology::narrow(8), 7, "F32");
    let opts = PlanOptions {
        keep_stages: true,
        ..Default::default()
    };
    let mut seen = std::collections::HashSet::new();
    for offset in 0..4 {
        let tuned = tuned_context(ctx, &m, &input, &opts, offset);
        {
            let net = GpuNetwork::new(&tuned, &m, input.height, input.width, &opts, None).unwrap();
            let used: Vec<&str> = net
                .layer_variants()
                .iter()
                .map(|v| v.variant.name())
                .collect();
            eprintln!("variants (offset {offset}): {used:?}");
            assert!(net.layer_variants().iter().all(|v| v.tuned));
            seen.extend(used);
        }
        check_on(&tuned, &input, &m, &opts, 2e-4);
    }
    // The 3×3 stride-1 layers' variants, the F(4×4) one included, each ran somewhere.
    for v in ["winograd-f2", "winograd-f2-reg", "winograd-f4-gemm"] {
        assert!(seen.contains(v), "{v} not used: {seen:?}");
    }
}

fn whole_network_in_f16_with_every_variant_is_close_to_cpu(ctx: &GpuContext) {
    let input = sample_crop(24, 16, 960, 128);
    let m = model(&Topology::narrow(8), 7, "F16");
    let opts = PlanOptions {
        keep_stages: true,
        precision: Precision::F16,
        ..Default::default()
    };
    for offset in [1, 2] {
        let tuned = tuned_context(ctx, &m, &input, &opts, offset);
        check_on(&tuned, &input, &m, &opts, 3e-2);
    }
}

/// The adapter has f16 and cooperative matrices are not usable on it (the case the next test is
/// about).
fn coop_unusable_and_f16(ctx: &fidnet::gpu::GpuContext) -> Result<(), String> {
    common::needs_f16(ctx)?;
    match fidnet::gpu::conv::ConvVariant::Coop.available_on(ctx, Precision::F16) {
        true => Err(format!(
            "cooperative matrices are usable on {}",
            ctx.describe()
        )),
        false => Ok(()),
    }
}

/// A tuning that names the cooperative-matrix variant on an adapter where it is not usable (no
/// cooperative matrices, or a failed self-check) is not followed: every layer gets the default
/// rule's choice, and the logits still match the CPU.
fn a_tuned_coop_choice_is_not_followed_where_coop_is_unusable(ctx: &GpuContext) {
    use fidnet::gpu::conv::ConvVariant;
    assert!(!ConvVariant::Coop.available_on(ctx, Precision::F16));
    let input = sample_crop(24, 16, 960, 128);
    let m = model(&Topology::narrow(8), 7, "F16");
    let opts = PlanOptions {
        keep_stages: true,
        precision: Precision::F16,
        ..Default::default()
    };
    let mut table = TuneTable::default();
    for l in layer_shapes(ctx, &m, input.height, input.width, &opts).unwrap() {
        table.insert(&l.shape, ConvVariant::Coop);
    }
    let mut tuned = ctx.clone();
    tuned.tuning = Some(std::sync::Arc::new(table));
    let net = GpuNetwork::new(&tuned, &m, input.height, input.width, &opts, None).unwrap();
    let traits = fidnet::gpu::AdapterTraits::of(&tuned);
    let rule = |v: &fidnet::gpu::network::LayerVariant| {
        fidnet::gpu::default_variant(&traits, &v.shape.conv, Precision::F16)
    };
    assert!(net
        .layer_variants()
        .iter()
        .all(|v| v.variant == rule(v) && v.variant != ConvVariant::Coop && !v.tuned));
    drop(net);
    check_on(&tuned, &input, &m, &opts, 3e-2);
}

fn copy_rows_matches_its_cpu_twin(ctx: &GpuContext) {
    use fidnet::gpu::conv::{from_blocked, read_blocked, to_blocked, upload_blocked};
    use fidnet::gpu::network::layers::{copy_rows_cpu, LayerKernels, PlanarRows, RowWindow};
    let _g = common::gpu_lock();
    // Source 12 channels × 7 rows × 5 columns; copy channels 4..12 (blocks 1..3), rows 2..5 into a
    // 8-channel × 4-row destination at row 1.
    let (c, h, w) = (12, 7, 5);
    let src: Vec<f32> = (0..c * h * w).map(|i| i as f32 * 0.5 - 3.0).collect();
    let (dc, dh) = (8, 4);
    let dst0: Vec<f32> = vec![-7.0; dc * dh * w];
    let sb = upload_blocked(ctx, "src", Precision::F32, &to_blocked(&src, c, h, w));
    let db = upload_blocked(ctx, "dst", Precision::F32, &to_blocked(&dst0, dc, dh, w));
    let layers = LayerKernels::new(ctx, Precision::F32).unwrap();
    let call = layers
        .copy_rows(
            ctx,
            RowWindow {
                buffer: &sb,
                block0: 1,
                height: h,
                row0: 2,
            },
            RowWindow {
                buffer: &db,
                block0: 0,
                height: dh,
                row0: 1,
            },
            2,
            3,
            w,
        )
        .unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        call.encode(&mut pass, 0);
    }
    ctx.queue.submit(Some(enc.finish()));
    let got = from_blocked(
        &read_blocked(ctx, Precision::F32, &db, dc * dh * w).unwrap(),
        dc,
        dh,
        w,
    );
    let mut want = dst0.clone();
    let from = PlanarRows {
        data: &src[..],
        height: h,
        c0: 4,
        row0: 2,
    };
    let to = PlanarRows {
        data: &mut want[..],
        height: dh,
        c0: 0,
        row0: 1,
    };
    copy_rows_cpu(from, to, 8, 3, w);
    assert_eq!(got, want);
}

fn segmenter_returns_the_cpu_projection_and_the_cpu_labels(ctx: &GpuContext) {
    use fidnet::gpu::frame::segmenter::{Segmenter, SegmenterOptions};
    let _g = common::gpu_lock();
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let sensor = Sensor {
        width: 256,
        ..Sensor::default()
    };
    let m = model(&Topology::narrow(8), 21, "F32");
    let seg = Segmenter::new(
        ctx,
        &m,
        &sensor,
        &SegmenterOptions {
            capacity: scan.points.len() as u32,
            ..Default::default()
        },
    )
    .unwrap();
    let frame = seg.segment(&scan).unwrap();
    // The projection read back from the GPU is the CPU's, field for field.
    let cpu = project(&scan, &sensor).unwrap();
    assert_eq!(frame.projection, cpu);
    // Pixel labels are the CPU network's wherever its top-2 margin is decisive, and the point labels
    // are NLA (the default) of the GPU's pixel labels over that projection.
    let out = fidnet::cpu::forward(&m, &build_input(&cpu, &sensor, true), false).unwrap();
    let lg = &out.logits;
    let npix = lg.height * lg.width;
    let lmax = lg.data.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    for p in 0..npix {
        let mut v: Vec<f32> = (0..lg.channels).map(|c| lg.data[c * npix + p]).collect();
        v.sort_by(|a, b| b.partial_cmp(a).unwrap());
        if v[0] - v[1] > 1e-3 * (1.0 + lmax) {
            assert_eq!(frame.pixel_labels[p], out.labels[p], "pixel {p}");
        }
    }
    let post = fidnet::stages::postprocess::assign(
        &Default::default(),
        &(&cpu).into(),
        &frame.pixel_labels,
        20,
    );
    assert_eq!(frame.point_labels.len(), post.len(), "point label counts");
    let differ = frame
        .point_labels
        .iter()
        .zip(&post)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(differ, 0, "{differ} point labels differ");
}

fn pack_input_and_argmax_match_their_cpu_twins(ctx: &GpuContext) {
    use fidnet::gpu::conv::{read_blocked, to_blocked, upload_blocked};
    use fidnet::gpu::network::layers::LayerKernels;
    let _g = common::gpu_lock();
    let layers = LayerKernels::new(ctx, Precision::F32).unwrap();
    // pack_input: 5 planar channels (padded to 8 with zeros) of 3×7 pixels.
    let (c, hw) = (5, 21);
    let planar: Vec<f32> = (0..c * hw).map(|i| i as f32 - 40.5).collect();
    let src = upload_blocked(ctx, "planar", Precision::F32, &planar);
    let dst = ctx.storage_buffer("blocked", (2 * hw * 16) as u64, wgpu::BufferUsages::empty());
    let pack = layers.pack_input(ctx, &src, &dst, c, hw).unwrap();
    // argmax over 20 classes with ties: pixel p has its maximum 3.0 at classes p % 20 and (p + 7) % 20
    // (the lower index must win), everything else below.
    let classes = 20;
    let mut logits = vec![0.0f32; classes * hw];
    for p in 0..hw {
        for k in 0..classes {
            logits[k * hw + p] = -(((k * 7 + p) % 11) as f32);
        }
        logits[(p % 20) * hw + p] = 3.0;
        logits[((p + 7) % 20) * hw + p] = 3.0;
    }
    let lbuf = upload_blocked(
        ctx,
        "logits",
        Precision::F32,
        &to_blocked(&logits, classes, 1, hw),
    );
    let labels = ctx.storage_buffer("labels", (hw * 4) as u64, wgpu::BufferUsages::empty());
    let argmax = layers.argmax(ctx, &lbuf, &labels, classes, hw).unwrap();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pack.encode(&mut pass, 0);
        argmax.encode(&mut pass, 0);
    }
    ctx.queue.submit(Some(enc.finish()));
    assert_eq!(
        read_blocked(ctx, Precision::F32, &dst, 2 * hw * 4).unwrap(),
        to_blocked(&planar, c, 1, hw)
    );
    let got: Vec<u32> = ctx.read_buffer(&labels, 0, (hw * 4) as u64).unwrap();
    let want = fidnet::cpu::conv::argmax_channels(&logits, classes, hw);
    assert_eq!(got, want);
    assert!(want
        .iter()
        .enumerate()
        .all(|(p, &l)| l as usize == (p % 20).min((p + 7) % 20)));
}

test_main!(
    cpu: [
    ],
    gpu: [
        whole_network_with_every_variant_matches_cpu,
        copy_rows_matches_its_cpu_twin,
        segmenter_returns_the_cpu_projection_and_the_cpu_labels,
        pack_input_and_argmax_match_their_cpu_twins,
        whole_network_matches_cpu_on_a_sample_crop,
        whole_network_matches_cpu_with_tensors_split_into_chunks,
    ],
    gpu_if: [
        whole_network_in_f16_with_every_variant_is_close_to_cpu if common::needs_f16,
        a_tuned_coop_choice_is_not_followed_where_coop_is_unusable if coop_unusable_and_f16,
        whole_network_in_f16_is_close_to_cpu if common::needs_f16,
    ],
);
