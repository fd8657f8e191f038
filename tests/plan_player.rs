//! The native player of an exported plan (`fidnet::gpu::export::player`) reads the plan's files as the
//! browser does and labels the bundled sample as `fidnet segment` does on the same adapter (64×512,
//! the demo model, NLA), for every variant the adapter runs; a plan with a field removed or an
//! index out of range is refused, the error naming the field.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use fidnet::gpu::export::player::PlanPlayer;
use fidnet::gpu::GpuContext;
use serde_json::Value;

const HEIGHT: u32 = 64;
const WIDTH: u32 = 512;

/// The plan of the demo model at HEIGHT×WIDTH, exported on the default adapter, as `fidnet web`
/// writes it: `plan.json` and `plan.bin` in `dir`.
fn export(dir: &Path, max_points: u32) -> (PathBuf, PathBuf) {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter =
        pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
            .expect("an adapter");
    let model = fidnet::model::Model::load_spec("demo", 0).expect("demo model");
    let sensor = fidnet::sensor::Sensor::preset("hdl64")
        .unwrap()
        .with_overrides(&fidnet::sensor::SensorOverrides {
            height: Some(HEIGHT),
            width: Some(WIDTH),
            ..Default::default()
        });
    let post = fidnet::stages::postprocess::PostProcess::Nla;
    let plan = fidnet::gpu::export::export_plan(&adapter, &model, &sensor, post, max_points)
        .expect("export");
    let (json, bin) = (dir.join("plan.json"), dir.join("plan.bin"));
    std::fs::write(&json, &plan.json).unwrap();
    std::fs::write(&bin, &plan.data).unwrap();
    (json, bin)
}

/// A tune cache that pins `direct-128x128` on every layer shape of the demo model at `precision` on
/// `ctx`'s adapter: the kernels an exported plan carries (its WebGPU context describes no adapter,
/// so the default rule gives the direct tile), which `segment` would otherwise replace by the
/// rule's choice for this adapter (other variants, other rounding: a near-tie may flip a label).
fn direct_cache(ctx: &GpuContext, dir: &Path, precision: &str) -> PathBuf {
    use fidnet::gpu::tune::{adapter_key, ShapeResult, TuneCache};
    use fidnet::gpu::{ConvVariant, Precision};
    let model = fidnet::model::Model::load_spec("demo", 0).expect("demo model");
    let opts = fidnet::gpu::network::PlanOptions {
        precision: match precision {
            "f16" => Precision::F16,
            _ => Precision::F32,
        },
        ..Default::default()
    };
    let layers =
        fidnet::gpu::network::layer_shapes(ctx, &model, HEIGHT as usize, WIDTH as usize, &opts)
            .expect("layer shapes");
    let direct: Vec<ShapeResult> = layers
        .iter()
        .map(|l| ShapeResult {
            shape: l.shape,
            rows: 1,
            cols: 1,
            times: vec![(ConvVariant::Direct, 1.0)],
            chosen: ConvVariant::Direct,
        })
        .collect();
    let mut cache = TuneCache::default();
    cache.update(&adapter_key(ctx), &direct);
    let path = dir.join(format!("direct-{precision}.tsv"));
    cache.save(&path).expect("save the tune cache");
    path
}

/// The learning classes `fidnet segment` writes for the sample on the GPU at `precision` (its
/// `.label` file holds raw SemanticKITTI ids, mapped back here), with the plan's kernels.
fn segment_classes(ctx: &GpuContext, dir: &Path, precision: &str) -> Vec<u32> {
    let cache = direct_cache(ctx, dir, precision);
    let out = dir.join(format!("segment-{precision}"));
    let status = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .arg("segment")
        .arg(common::sample_scan())
        .args(["--device", "gpu", "--precision", precision, "--post", "nla"])
        .args([
            "--height",
            &HEIGHT.to_string(),
            "--width",
            &WIDTH.to_string(),
        ])
        .arg("--out")
        .arg(&out)
        .arg("--tune-cache")
        .arg(&cache)
        .status()
        .expect("run fidnet segment");
    assert!(status.success(), "fidnet segment failed");
    let raw = fidnet::io::scan::label::read_labels(&out.join("000000.label")).unwrap();
    raw.iter()
        .map(|&l| fidnet::classes::learning_map(fidnet::io::scan::label::semantic(l)))
        .collect()
}

/// Every variant of the plan this adapter runs labels the sample as `segment` does at its precision.
fn the_played_plan_labels_the_sample_as_segment_does(ctx: &'static GpuContext) {
    let _g = common::gpu_lock();
    let dir = common::temp_dir("plan-player");
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let (plan, data) = export(&dir, scan.points.len() as u32);
    let names: Vec<String> = {
        let v: Value = serde_json::from_slice(&std::fs::read(&plan).unwrap()).unwrap();
        let names = v["variants"].as_array().unwrap().iter();
        names
            .map(|v| v["name"].as_str().unwrap().to_string())
            .collect()
    };
    assert!(
        names.iter().any(|n| n == "f32"),
        "no f32 variant: {names:?}"
    );
    let mut played = 0;
    for name in &names {
        let player = match PlanPlayer::open(ctx, &plan, &data, Some(name)) {
            Ok(p) => p,
            Err(e) if name != "f32" && e.to_string().contains("lacks") => {
                eprintln!("variant {name}: not on this adapter ({e})");
                continue;
            }
            Err(e) => panic!("opening variant {name}: {e}"),
        };
        let labels = player.segment(&scan.points).expect("a played frame");
        let expected = segment_classes(ctx, &dir, name);
        assert_eq!(labels.len(), expected.len());
        let differ = labels.iter().zip(&expected).filter(|(a, b)| a != b).count();
        let classes: std::collections::BTreeSet<_> = expected.iter().collect();
        eprintln!(
            "{} ({name}): {} points, {differ} labels differ from `fidnet segment`, {} classes",
            ctx.describe(),
            labels.len(),
            classes.len()
        );
        assert!(
            classes.len() > 3,
            "segment labelled too few classes to compare: {classes:?}"
        );
        assert_eq!(
            differ, 0,
            "variant {name}: labels differ from `fidnet segment`"
        );
        played += 1;
    }
    assert!(played > 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `plan` with `spoil` applied, written beside it; the player's error opening it.
fn open_spoiled(ctx: &GpuContext, plan: &Path, data: &Path, spoil: impl Fn(&mut Value)) -> String {
    let mut v: Value = serde_json::from_slice(&std::fs::read(plan).unwrap()).unwrap();
    spoil(&mut v);
    let spoiled = plan.with_file_name("spoiled.json");
    std::fs::write(&spoiled, serde_json::to_vec(&v).unwrap()).unwrap();
    let err = PlanPlayer::open(ctx, &spoiled, data, None).expect_err("a spoiled plan opened");
    let msg = err.to_string();
    assert!(
        msg.contains("spoiled.json"),
        "the error names no file: {msg}"
    );
    msg
}

/// A removed field, an index out of range, a range past its buffer and a data file of the wrong
/// length are refused, naming the field.
fn a_spoiled_plan_is_refused_naming_the_field(ctx: &'static GpuContext) {
    let _g = common::gpu_lock();
    let dir = common::temp_dir("plan-player-spoiled");
    let (plan, data) = export(&dir, 1000);
    let v: Value = serde_json::from_slice(&std::fs::read(&plan).unwrap()).unwrap();
    let frame = v["variants"][0]["frame"].as_array().unwrap();
    let pass = frame.iter().position(|s| s["op"] == "pass").unwrap();
    let clear = frame.iter().position(|s| s["op"] == "clear").unwrap();

    let msg = open_spoiled(ctx, &plan, &data, |v| {
        v["variants"][0].as_object_mut().unwrap().remove("frame");
    });
    assert!(msg.contains("missing field `frame`"), "{msg}");

    let msg = open_spoiled(ctx, &plan, &data, |v| {
        v["variants"][0]["frame"][pass]["dispatches"][0]["bindGroup"] = 99_999.into();
    });
    let field = format!("variants[0].frame[{pass}].dispatches[0].bindGroup: 99999 is not one of");
    assert!(msg.contains(&field), "{msg}");

    let msg = open_spoiled(ctx, &plan, &data, |v| {
        v["variants"][0]["frame"][clear]["size"] = (1u64 << 40).into();
    });
    assert!(
        msg.contains(&format!("variants[0].frame[{clear}].buffer: bytes")),
        "{msg}"
    );

    let msg = open_spoiled(ctx, &plan, &data, |v| v["dataBytes"] = 3.into());
    assert!(msg.contains("dataBytes: 3 but"), "{msg}");
    let _ = std::fs::remove_dir_all(&dir);
}

test_main!(
    cpu: [],
    gpu: [
        the_played_plan_labels_the_sample_as_segment_does,
        a_spoiled_plan_is_refused_naming_the_field,
    ],
);
