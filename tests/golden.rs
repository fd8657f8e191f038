//! Golden tests against PyTorch: the fixtures in `tests/fixtures/` (made by
//! `weights_tools/make_golden.py`) hold a narrow FIDNet (width ÷ 8, full topology, seeded random weights
//! with non-trivial BatchNorm statistics), a 15×250 crop of the bundled scan's input from the authors'
//! NumPy/OpenCV pipeline, and the logits PyTorch computed for it in eval mode (float32 and float64).
//! Both executors must reproduce them: |Δ| ≤ 1e-4·(1 + max|ref|), and the same label wherever the
//! reference's top-2 margin exceeds ten times that.
//!
//! The converter test runs `weights_tools/convert.py` (Python + NumPy only) on the committed
//! `torch.save` checkpoints and checks that the Rust loader reads the result as the fixture's tensors.
//! It is skipped when `python3` with NumPy is missing, unless `FIDNET_REQUIRE_PYTHON=1`.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use fidnet::gpu::network::{GpuNetwork, PlanOptions};
use fidnet::gpu::GpuContext;
use fidnet::model::weights::WeightFile;
use fidnet::model::Model;
use fidnet::stages::projection::InputTensor;

/// Relative logit tolerance for f32 executors.
const TOL: f32 = 1e-4;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fixture(name: &str) -> PathBuf {
    repo().join("tests/fixtures").join(name)
}

fn golden_model() -> Model {
    Model::load(&fixture("golden_w8.safetensors")).expect("load the golden weights")
}

/// The `[8, h, w]` input crop.
fn golden_input() -> InputTensor {
    let (shape, data) = fidnet::io::npy::read_f32(&fixture("golden_input.npy")).unwrap();
    assert_eq!(shape.len(), 3, "input shape {shape:?}");
    InputTensor {
        channels: shape[0],
        height: shape[1],
        width: shape[2],
        data,
    }
}

/// PyTorch's `[20, h, w]` logits (`golden_logits.npy` in f32, `golden_logits_f64.npy` in f64).
fn reference_logits(name: &str, input: &InputTensor) -> Vec<f32> {
    let (shape, data) = fidnet::io::npy::read_f32(&fixture(name)).unwrap();
    assert_eq!(shape, [20, input.height, input.width], "{name} shape");
    data
}

/// Argmax over classes with the lowest index winning ties, and the top-2 margin, per pixel.
fn argmax_margin(logits: &[f32], classes: usize, npix: usize) -> Vec<(u32, f32)> {
    (0..npix)
        .map(|p| {
            let (mut best, mut first, mut second) = (0u32, f32::NEG_INFINITY, f32::NEG_INFINITY);
            for c in 0..classes {
                let v = logits[c * npix + p];
                if v > first {
                    second = first;
                    first = v;
                    best = c as u32;
                } else if v > second {
                    second = v;
                }
            }
            (best, first - second)
        })
        .collect()
}

/// Compares an executor's logits and labels with a reference; prints and asserts the tolerances.
fn check(what: &str, logits: &[f32], labels: &[u32], reference: &[f32], npix: usize) {
    assert_eq!(logits.len(), reference.len(), "{what}: logits size");
    let max_ref = reference.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let (mut max_err, mut worst) = (0.0f32, 0usize);
    for (i, (a, b)) in logits.iter().zip(reference).enumerate() {
        let e = (a - b).abs();
        // NaN-safe: a NaN logit makes the error NaN, which must fail below.
        if e > max_err || e.is_nan() {
            max_err = e;
            worst = i;
        }
    }
    let tol = TOL * (1.0 + max_ref);
    let refs = argmax_margin(reference, 20, npix);
    let (mut agree, mut decisive, mut decisive_agree) = (0, 0, 0);
    let mut first_bad = None;
    for (p, (&label, &(want, margin))) in labels.iter().zip(&refs).enumerate() {
        agree += (label == want) as usize;
        if margin > 10.0 * tol {
            decisive += 1;
            if label == want {
                decisive_agree += 1;
            } else if first_bad.is_none() {
                first_bad = Some((p, label, want, margin));
            }
        }
    }
    eprintln!(
        "{what}: max |Δ| {max_err:.3e} (at {worst}, tolerance {tol:.3e}, max |ref| {max_ref:.3}); \
         labels {agree}/{npix} agree, {decisive_agree}/{decisive} where the top-2 margin > {:.3e}",
        10.0 * tol
    );
    assert!(
        max_err <= tol,
        "{what}: max |Δ| {max_err} at flat index {worst} exceeds {tol}"
    );
    assert_eq!(
        decisive, decisive_agree,
        "{what}: label differs at a decisive pixel (pixel, got, want, margin) {first_bad:?}"
    );
    assert_eq!(labels.len(), npix, "{what}: label count");
}

fn fixtures_are_consistent() {
    let m = golden_model();
    let input = golden_input();
    assert_eq!(m.net.in_channels, 8);
    assert_eq!(m.net.classes, 20);
    assert_eq!(m.net.trainable_params, 96_492);
    assert_eq!(m.dtype, "F32");
    assert_eq!((input.channels, input.height, input.width), (8, 15, 250));
    // Odd sizes: stride-2 layers round up (15×250 → 8×125 → 4×63 → 2×32).
    let shapes = m.net.shapes(input.height, input.width);
    let layer = |l: usize| {
        let s = m
            .net
            .stages
            .iter()
            .find(|s| s.name == format!("layer{l}"))
            .unwrap();
        shapes[s.tensor]
    };
    assert_eq!(
        [layer(1), layer(2), layer(3), layer(4)],
        [(15, 250), (8, 125), (4, 63), (2, 32)]
    );
}

fn cpu_forward_matches_pytorch() {
    let m = golden_model();
    let input = golden_input();
    let npix = input.height * input.width;
    let cpu = fidnet::cpu::forward(&m, &input, false).unwrap();
    assert_eq!(
        (cpu.logits.channels, cpu.logits.height, cpu.logits.width),
        (20, input.height, input.width)
    );
    let f32_ref = reference_logits("golden_logits.npy", &input);
    check(
        "CPU vs PyTorch f32",
        &cpu.logits.data,
        &cpu.labels,
        &f32_ref,
        npix,
    );
    let f64_ref = reference_logits("golden_logits_f64.npy", &input);
    check(
        "CPU vs PyTorch f64",
        &cpu.logits.data,
        &cpu.labels,
        &f64_ref,
        npix,
    );
}

fn gpu_forward_matches_pytorch(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let m = golden_model();
    let input = golden_input();
    let npix = input.height * input.width;
    let gpu = GpuNetwork::new(
        ctx,
        &m,
        input.height,
        input.width,
        &PlanOptions::default(),
        None,
    )
    .unwrap();
    gpu.upload_input(&input).unwrap();
    let (labels, _) = gpu.run(false).unwrap();
    let logits = gpu.read_logits().unwrap();
    assert_eq!(
        (logits.channels, logits.height, logits.width),
        (20, input.height, input.width)
    );
    let f32_ref = reference_logits("golden_logits.npy", &input);
    check(
        "GPU f32 vs PyTorch f32",
        &logits.data,
        &labels[..npix],
        &f32_ref,
        npix,
    );
    let f64_ref = reference_logits("golden_logits_f64.npy", &input);
    check(
        "GPU f32 vs PyTorch f64",
        &logits.data,
        &labels[..npix],
        &f64_ref,
        npix,
    );
}

/// `python3` when it runs and imports NumPy (all `convert.py` needs); `None` (skip) otherwise, unless
/// `FIDNET_REQUIRE_PYTHON=1` makes that a failure.
fn python() -> Option<&'static str> {
    let ok = Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return Some("python3");
    }
    if std::env::var("FIDNET_REQUIRE_PYTHON").as_deref() == Ok("1") {
        panic!("FIDNET_REQUIRE_PYTHON=1 but python3 with numpy is not available");
    }
    eprintln!("skipping the converter test: python3 with numpy is not available");
    None
}

/// Runs `convert.py SRC OUT [extra]`; returns (success, stdout, stderr).
fn run_convert(py: &str, src: &Path, out: &Path, extra: &[&str]) -> (bool, String, String) {
    let o = Command::new(py)
        .arg(repo().join("weights_tools/convert.py"))
        .arg(src)
        .arg(out)
        .args(extra)
        .output()
        .expect("run convert.py");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Asserts two weight files hold the same tensors, bit for bit.
fn assert_same_tensors(a: &WeightFile, b: &WeightFile) {
    assert_eq!(
        a.tensors.keys().collect::<Vec<_>>(),
        b.tensors.keys().collect::<Vec<_>>(),
        "tensor names"
    );
    for (k, t) in &a.tensors {
        let u = &b.tensors[k];
        assert_eq!(t.shape, u.shape, "{k} shape");
        assert!(
            t.data
                .iter()
                .zip(&u.data)
                .all(|(x, y)| x.to_bits() == y.to_bits()),
            "{k} values differ"
        );
    }
}

fn converted_torch_checkpoint_loads_as_the_fixture() {
    let Some(py) = python() else { return };
    let dir = common::temp_dir("golden-convert");

    // The narrow copy of the authors' file `25` (bare state_dict, num_batches_tracked included).
    let out = dir.join("golden.safetensors");
    let (ok, stdout, stderr) = run_convert(py, &fixture("golden_torch/25"), &out, &[]);
    assert!(ok, "convert.py failed: {stderr}");
    eprint!("{stdout}");
    assert!(stdout.contains("218 tensors (F32)"), "{stdout}");
    let converted = WeightFile::load(&out).unwrap();
    let fixture_wf = WeightFile::load(&fixture("golden_w8.safetensors")).unwrap();
    assert_same_tensors(&converted, &fixture_wf);
    let m = Model::load(&out).unwrap();
    let reference = golden_model();
    assert_eq!(m.net, reference.net);
    assert_eq!(m.params, reference.params, "folded parameters");
    let input = golden_input();
    let a = fidnet::cpu::forward(&m, &input, false).unwrap();
    let b = fidnet::cpu::forward(&reference, &input, false).unwrap();
    assert_eq!(
        a.logits.data, b.logits.data,
        "logits of the converted model"
    );

    // A 5-channel model wrapped as {'state_dict': {'module.' + k: v}, 'epoch': 3, ...}.
    let tiny = dir.join("tiny.safetensors");
    let (ok, stdout, stderr) = run_convert(py, &fixture("tiny_wrapped.pth"), &tiny, &[]);
    assert!(ok, "convert.py failed on the wrapped checkpoint: {stderr}");
    assert!(stdout.contains("stripped the 'module.' prefix"), "{stdout}");
    assert_same_tensors(
        &WeightFile::load(&tiny).unwrap(),
        &WeightFile::load(&fixture("tiny_reference.safetensors")).unwrap(),
    );
    let t = Model::load(&tiny).unwrap();
    assert_eq!((t.net.in_channels, t.net.classes), (5, 20));

    // f16 output: the loader reads F16 and the values are the f32 ones rounded to half.
    let half_out = dir.join("golden_f16.safetensors");
    let (ok, _, stderr) = run_convert(
        py,
        &fixture("golden_torch/25"),
        &half_out,
        &["--dtype", "f16"],
    );
    assert!(ok, "convert.py --dtype f16 failed: {stderr}");
    let h = WeightFile::load(&half_out).unwrap();
    assert_eq!(h.dtype_summary(), "F16");
    for (k, t) in &fixture_wf.tensors {
        let want: Vec<f32> = t
            .data
            .iter()
            .map(|&v| half::f16::from_f32(v).to_f32())
            .collect();
        assert_eq!(h.tensors[k].data, want, "{k} in f16");
    }
    Model::load(&half_out).unwrap();

    // Something else is refused by name, with nothing written.
    let bad = dir.join("bad.safetensors");
    let src = fixture("golden_w8.safetensors");
    let (ok, _, stderr) = run_convert(py, &src, &bad, &[]);
    assert!(!ok, "a safetensors file was accepted as a checkpoint");
    assert!(stderr.contains(&*src.to_string_lossy()), "{stderr}");
    assert!(!bad.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

test_main!(
    cpu: [
        fixtures_are_consistent,
        cpu_forward_matches_pytorch,
        converted_torch_checkpoint_loads_as_the_fixture,
    ],
    gpu: [
        gpu_forward_matches_pytorch,
    ],
);
