//! The fast CPU executor against the reference: every layer of the released model alone at a small
//! size (with a relative error bound per algorithm), whole networks (released shapes with random
//! weights, the golden fixture), and labels.
//!
//! Bounds, as max |fast − ref| / max |ref| over a layer's output: GEMM layers 1e-5 (only the
//! summation order differs), Winograd F(2×2) 1e-5, F(4×4) 1e-4, F(6×6) 3e-4. Measured on the
//! released shapes (12×22, K up to 512): GEMM ≤ 1.1e-6, F2 ≤ 9.4e-7, F4 ≤ 9.3e-6, F6 ≤ 2.1e-5 —
//! F(6×6)'s constants (21/4, 1/90) amplify rounding about 2× over F(4×4).
//!
//! Every test runs once per vector path (`portable`, `avx2`, `avx512`: `simd::force_level`, one
//! path at a time for the whole binary); the paths this CPU cannot run are reported as ignored and
//! the binary prints SKIPPED with the reason. The AVX2 and AVX-512 kernels sum the same products in
//! the same order (one FMA each, K ascending; the transforms are the same operations on 8 or 16
//! lanes), so where both run their outputs must be equal bit for bit.

mod common;
use common::noise;
use fidnet::cpu::conv::{add_inplace, conv2d, leaky_relu_inplace, upsample_bilinear_align_corners};
use fidnet::cpu::fast::layers::WinoKind;
use fidnet::cpu::fast::simd::{force_level, Level};
use fidnet::cpu::fast::{run_conv, FastCpuNetwork, FastOptions};
use fidnet::cpu::FeatureMap;
use fidnet::model::random::Topology;
use fidnet::model::{Activation, Model};
use fidnet::stages::projection::InputTensor;
use libtest_mimic::{Arguments, Trial};
use std::sync::Mutex;

fn released() -> Model {
    Model::random(&Topology::released(), 7).expect("random model")
}

fn map(c: usize, h: usize, w: usize, seed: u64) -> FeatureMap {
    FeatureMap {
        channels: c,
        height: h,
        width: w,
        data: noise(c * h * w, seed),
    }
}

/// The reference's computation of one layer (as `cpu::forward` does it).
fn reference_layer(
    model: &Model,
    i: usize,
    inputs: &[&FeatureMap],
    res: Option<&FeatureMap>,
) -> Vec<f32> {
    let (c, p) = (&model.net.convs[i], &model.params[i]);
    let (oh, ow) = (inputs[0].height, inputs[0].width);
    let mut x = vec![];
    for f in inputs {
        if (f.height, f.width) == (oh, ow) {
            x.extend_from_slice(&f.data);
        } else {
            x.extend(upsample_bilinear_align_corners(
                &f.data, f.channels, f.height, f.width, oh, ow,
            ));
        }
    }
    let (mut y, _, _) = conv2d(&x, &c.shape(c.cin, oh, ow), &p.weight, Some(&p.bias));
    if let Some(r) = res {
        add_inplace(&mut y, &r.data);
    }
    if c.activation == Activation::LeakyRelu {
        leaky_relu_inplace(&mut y);
    }
    y
}

fn rel_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let m = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f32, |e, (x, y)| e.max((x - y).abs()))
        / m.max(1e-30)
}

/// Runs every distinct layer shape of the released model at 12×20 (odd tile edges on purpose:
/// 12×20 is not a multiple of 6-pixel tiles) with `wino`, checking `bound(algorithm)`.
fn every_layer(wino: Option<WinoKind>, bound_3x3: f32) {
    let model = released();
    let net = &model.net;
    let opts = FastOptions {
        winograd: wino,
        ..FastOptions::default()
    };
    let (h, w) = (12usize, 22usize);
    let mut seen = std::collections::BTreeSet::new();
    let scale = |t: usize| -> usize {
        // Inputs of the head come at 1/1, 1/2, 1/4, 1/8 (layer2–4); everything else at the layer's size.
        net.tensors[t]
            .name
            .strip_prefix("layer")
            .and_then(|r| r.split('.').next()?.parse::<usize>().ok())
            .map(|l| 1 << (l - 1))
            .unwrap_or(1)
    };
    for (i, c) in net.convs.iter().enumerate() {
        let key = (
            c.cin,
            c.cout,
            c.kernel,
            c.stride,
            c.residual.is_some(),
            c.inputs.len(),
        );
        if !seen.insert(key) {
            continue;
        }
        let multi = c.inputs.len() > 1;
        let inputs: Vec<FeatureMap> = c
            .inputs
            .iter()
            .enumerate()
            .map(|(k, &t)| {
                let s = if multi { scale(t) } else { 1 };
                map(
                    net.tensors[t].channels,
                    h.div_ceil(s),
                    w.div_ceil(s),
                    100 * i as u64 + k as u64,
                )
            })
            .collect();
        let refs: Vec<&FeatureMap> = inputs.iter().collect();
        let k = fidnet::cpu::conv::conv_out_size;
        let res = c.residual.map(|_| {
            map(
                c.cout,
                k(h, c.kernel, c.stride),
                k(w, c.kernel, c.stride),
                999,
            )
        });
        let fast = run_conv(&model, i, &refs, res.as_ref(), opts).expect("fast layer");
        let want = reference_layer(&model, i, &refs, res.as_ref());
        let e = rel_err(&fast.data, &want);
        let winograd = c.kernel == 3 && c.stride == 1 && wino.is_some();
        let bound = if winograd { bound_3x3 } else { 1e-5 };
        println!("{:<32} {key:?} rel err {e:.2e} (bound {bound:.0e})", c.name);
        assert!(e <= bound, "{}: relative error {e} > {bound}", c.name);
    }
}

fn every_layer_shape_winograd_f4() {
    every_layer(Some(WinoKind::F4), 1e-4);
}

fn every_layer_shape_winograd_f2() {
    every_layer(Some(WinoKind::F2), 1e-5);
}

fn every_layer_shape_winograd_f6() {
    every_layer(Some(WinoKind::F6), 3e-4);
}

fn every_layer_shape_im2col() {
    every_layer(None, 1e-5);
}

/// The whole released network (random weights) at 24×80: stage outputs close, labels equal wherever
/// the reference's top-2 margin is not within rounding.
fn released_network_matches_reference() {
    let model = released();
    let (h, w) = (24, 80);
    let input = InputTensor {
        channels: 8,
        height: h,
        width: w,
        data: noise(8 * h * w, 3),
    };
    let reference = fidnet::cpu::forward(&model, &input, true).unwrap();
    let fast = FastCpuNetwork::new(&model)
        .unwrap()
        .forward(&input, true)
        .unwrap();
    assert_eq!(fast.stages.len(), reference.stages.len());
    for ((n, a), (_, b)) in fast.stages.iter().zip(&reference.stages) {
        let e = rel_err(&a.data, &b.data);
        println!("{n:<8} rel err {e:.2e}");
        assert!(e < 1e-4, "{n}: {e}");
    }
    let same = fast
        .labels
        .iter()
        .zip(&reference.labels)
        .filter(|(a, b)| a == b)
        .count();
    println!("labels {same}/{} equal", fast.labels.len());
    assert!(same as f64 >= 0.999 * fast.labels.len() as f64);
}

/// The golden fixture: the fast executor's labels equal the reference's.
fn golden_labels_equal() {
    let (model, input) = common::golden_model_and_input();
    let reference = fidnet::cpu::forward(&model, &input, false).unwrap();
    for wino in [WinoKind::F4, WinoKind::F2, WinoKind::F6] {
        let opts = FastOptions {
            winograd: Some(wino),
            ..FastOptions::default()
        };
        let fast = FastCpuNetwork::with_options(&model, opts)
            .unwrap()
            .forward(&input, false)
            .unwrap();
        let e = rel_err(&fast.logits.data, &reference.logits.data);
        println!("{wino:?}: logits rel err {e:.2e}");
        assert!(e < 1e-4);
        assert_eq!(fast.labels, reference.labels, "{wino:?} labels");
    }
}

/// The bundled sample frame at 64×2048 with random weights of the released shapes and with the demo
/// weights: max relative logit error and label agreement, fast vs reference (slow: the reference
/// takes seconds; opt-in: `cargo test --release --test cpu_fast -- --ignored --nocapture`).
fn sample_frame_fast_vs_reference() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let scan = fidnet::io::scan::read_scan(&root.join("data/sample/000000.bin"), None).unwrap();
    let sensor = fidnet::sensor::Sensor::default();
    let input = fidnet::stages::projection::build_input(
        &fidnet::stages::projection::project(&scan, &sensor).unwrap(),
        &sensor,
        true,
    );
    let demo = Model::load(&root.join("data/demo_w4.safetensors")).unwrap();
    for (what, model) in [("random (released shapes)", released()), ("demo_w4", demo)] {
        let reference = fidnet::cpu::forward(&model, &input, false).unwrap();
        let fast = FastCpuNetwork::new(&model)
            .unwrap()
            .forward(&input, false)
            .unwrap();
        let e = rel_err(&fast.logits.data, &reference.logits.data);
        let same = fast
            .labels
            .iter()
            .zip(&reference.labels)
            .filter(|(a, b)| a == b)
            .count();
        let n = fast.labels.len();
        println!(
            "{what}: max |Δlogit| / max |logit| = {e:.2e}; labels {same}/{n} equal ({:.4} %)",
            100.0 * same as f64 / n as f64
        );
        assert!(e < 1e-4, "{what}: {e}");
        assert!(same as f64 >= 0.999 * n as f64, "{what}: {same}/{n}");
    }
}

/// The AVX2 and AVX-512 paths on the released network (random weights) at 24×80: logits and stage
/// outputs equal bit for bit (the same FMAs in the same order; see the module's comment).
fn avx2_equals_avx512() {
    let model = released();
    let (h, w) = (24, 80);
    let input = InputTensor {
        channels: 8,
        height: h,
        width: w,
        data: noise(8 * h * w, 5),
    };
    let net = FastCpuNetwork::new(&model).unwrap();
    let run = |l: Level| {
        force_level(Some(l)).expect("a level this CPU runs");
        net.forward(&input, true).unwrap()
    };
    let (a, b) = (run(Level::Avx2), run(Level::Avx512));
    for ((n, x), (_, y)) in a.stages.iter().zip(&b.stages) {
        assert!(x.data == y.data, "{n}: the AVX2 and AVX-512 outputs differ");
    }
    assert!(a.logits.data == b.logits.data, "logits differ");
    assert_eq!(a.labels, b.labels);
}

/// One path at a time: `force_level` is the whole process's.
static PATH: Mutex<()> = Mutex::new(());

/// Runs `f` with the kernels forced onto `level` (a panic fails the trial, which names the path).
fn on_level(level: Level, f: fn()) -> Result<(), libtest_mimic::Failed> {
    let _one = PATH.lock().unwrap_or_else(|e| e.into_inner());
    force_level(Some(level)).map_err(|e| e.to_string())?;
    f();
    Ok(())
}

fn main() -> std::process::ExitCode {
    let args = Arguments::from_args();
    let tests: [(&str, fn(), bool); 7] = [
        (
            "every_layer_shape_winograd_f4",
            every_layer_shape_winograd_f4,
            false,
        ),
        (
            "every_layer_shape_winograd_f2",
            every_layer_shape_winograd_f2,
            false,
        ),
        (
            "every_layer_shape_winograd_f6",
            every_layer_shape_winograd_f6,
            false,
        ),
        ("every_layer_shape_im2col", every_layer_shape_im2col, false),
        (
            "released_network_matches_reference",
            released_network_matches_reference,
            false,
        ),
        ("golden_labels_equal", golden_labels_equal, false),
        (
            "sample_frame_fast_vs_reference",
            sample_frame_fast_vs_reference,
            true,
        ),
    ];
    let mut trials = vec![];
    for level in Level::ALL {
        let lacks = level.lacks();
        if let Some(f) = lacks {
            eprintln!(
                "SKIPPED the {} tests, reported as ignored: this CPU lacks {f}",
                level.name()
            );
        }
        for (name, f, opt_in) in tests {
            let trial = Trial::test(format!("{}::{name}", level.name()), move || {
                on_level(level, f)
            });
            trials.push(trial.with_ignored_flag(opt_in || lacks.is_some()));
        }
    }
    let both = Level::Avx512.lacks().or(Level::Avx2.lacks());
    if let Some(f) = both {
        eprintln!("SKIPPED avx2_equals_avx512, reported as ignored: this CPU lacks {f}");
    }
    let cross = Trial::test("avx2_equals_avx512", || {
        on_level(Level::Avx512, avx2_equals_avx512)
    });
    trials.push(cross.with_ignored_flag(both.is_some()));
    libtest_mimic::run(&args, trials).exit_code()
}
