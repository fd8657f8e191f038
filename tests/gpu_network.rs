//! The whole network on the GPU against the CPU reference: random full-topology weights (narrow width,
//! written to safetensors and read back) on a crop of the real sample frame.

mod common;

use fidnet::gpu::conv::Precision;
use fidnet::gpu::network::{GpuNetwork, PlanOptions};
use fidnet::model::random::{random_state_dict, Topology};
use fidnet::model::weights::{encode_safetensors, WeightFile};
use fidnet::model::Model;
use fidnet::projection::{build_input, project, InputTensor};
use fidnet::sensor::Sensor;

/// Rows r0.. and columns c0.. of the sample's input tensor.
fn sample_crop(r0: usize, h: usize, c0: usize, w: usize) -> InputTensor {
    let scan = fidnet::scan::read_scan(&common::sample_scan(), None).unwrap();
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
    let mut e = 0.0f32;
    let mut m = 0.0f32;
    for (a, b) in gpu.iter().zip(cpu) {
        e = e.max((a - b).abs());
        m = m.max(b.abs());
    }
    (e, m)
}

fn check(input: &InputTensor, m: &Model, opts: &PlanOptions, tol: f32) {
    let Some(ctx) = common::gpu() else { return };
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
    // Labels: identical wherever the CPU's top-2 margin exceeds the logit tolerance.
    let logits = &cpu.logits;
    let npix = logits.height * logits.width;
    let (mut agree, mut decisive, mut decisive_agree) = (0, 0, 0);
    let (_, lmax) = errors(&logits.data, &logits.data);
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
    assert_eq!(decisive, decisive_agree);
}

#[test]
fn whole_network_matches_cpu_on_a_sample_crop() {
    let input = sample_crop(24, 16, 960, 128);
    let m = model(&Topology::narrow(8), 7, "F32");
    check(
        &input,
        &m,
        &PlanOptions {
            keep_stages: true,
            ..Default::default()
        },
        2e-4,
    );
}

#[test]
fn whole_network_matches_cpu_with_tensors_split_into_chunks() {
    // An 8 KiB binding limit splits every feature map into several buffers, as lavapipe's 128 MiB does
    // at 64×2048: exercises accumulating input chunks, output chunks and chunked residuals.
    let input = sample_crop(30, 8, 100, 24);
    let m = model(&Topology::narrow(8), 11, "F32");
    let opts = PlanOptions {
        keep_stages: true,
        max_binding_bytes: Some(8192),
        ..Default::default()
    };
    check(&input, &m, &opts, 2e-4);
}

#[test]
fn whole_network_in_f16_is_close_to_cpu() {
    let Some(ctx) = common::gpu() else { return };
    if !ctx.features.contains(wgpu::Features::SHADER_F16) {
        eprintln!("skipping: no SHADER_F16");
        return;
    }
    let input = sample_crop(24, 16, 960, 128);
    let m = model(&Topology::narrow(8), 7, "F16");
    check(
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

#[test]
fn copy_rows_matches_its_cpu_twin() {
    use fidnet::gpu::conv::{from_blocked, read_blocked, to_blocked, upload_blocked};
    use fidnet::gpu::layers::{copy_rows_cpu, LayerPipelines, RowWindow};
    let Some(ctx) = common::gpu() else { return };
    let _g = common::gpu_lock();
    // Source 12 channels × 7 rows × 5 columns; copy channels 4..12 (blocks 1..3), rows 2..5 into a
    // 8-channel × 4-row destination at row 1.
    let (c, h, w) = (12, 7, 5);
    let src: Vec<f32> = (0..c * h * w).map(|i| i as f32 * 0.5 - 3.0).collect();
    let (dc, dh) = (8, 4);
    let dst0: Vec<f32> = vec![-7.0; dc * dh * w];
    let sb = upload_blocked(ctx, "src", Precision::F32, &to_blocked(&src, c, h, w));
    let db = upload_blocked(ctx, "dst", Precision::F32, &to_blocked(&dst0, dc, dh, w));
    let layers = LayerPipelines::new(ctx, Precision::F32).unwrap();
    let call = layers.copy_rows(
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
    );
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        call.encode(&mut pass);
    }
    ctx.queue.submit(Some(enc.finish()));
    let got = from_blocked(
        &read_blocked(ctx, Precision::F32, &db, dc * dh * w).unwrap(),
        dc,
        dh,
        w,
    );
    let mut want = dst0.clone();
    copy_rows_cpu(&src, h, 2, 4, &mut want, dh, 1, 0, 8, 3, w);
    assert_eq!(got, want);
}
