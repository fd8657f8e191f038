//! Whole training steps of fidnet's f32 trainer (the default, fast kernels) against the PyTorch
//! twin (`weights_tools/make_train_fixtures.py`, the authors' loss):
//! - 20 AdamW steps of a narrow model on one fixed batch, the loss before each update within 1 %
//!   of PyTorch float64's (committed fixture `tests/data/train/adamw_curve.safetensors`);
//! - the released architecture at 64×512, batch 2 (opt-in: its 110 MB fixture is generated into
//!   `target/train-fixtures/` by `python3 weights_tools/make_train_fixtures.py --released
//!   target/train-fixtures`, which needs torch): one step's loss, every gradient and the BatchNorm
//!   running statistics against float64, and the 20-step AdamW loss curve against PyTorch float32;
//! - the same step from a trained state on real data (opt-in: the demo model on two windows of the
//!   bundled frame, `--trained` in `make_train_fixtures.py`), where the gradient goal of 1e-3 holds.
//!
//! `cargo test --release --test train_twin -- --include-ignored --nocapture` runs all and prints
//! the figures.

use fidnet::model::weights::{RawTensor, WeightFile};
use fidnet::model::Network;
use fidnet::train::batchnorm::BN_MOMENTUM;
use fidnet::train::loss::LossRecipe;
use fidnet::train::network::{
    backward, forward_train, loss_and_gradients, update_all_running_stats, Batch,
};
use fidnet::train::optim::{AdamState, AdamW};
use fidnet::train::params::{read_params, tensor_names, LayerParams};
use fidnet::train::Dims;
use safetensors::{Dtype, SafeTensors};

/// Largest relative difference of a step's loss on the 20-step curve.
const CURVE_TOLERANCE: f64 = 0.01;

const RELEASED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/target/train-fixtures/released_step.safetensors"
);

const TRAINED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/target/train-fixtures/trained_step.safetensors"
);

/// A fixture file of the twin.
struct Fixture {
    path: String,
    bytes: Vec<u8>,
}

impl Fixture {
    fn open(path: &str) -> Fixture {
        Fixture {
            path: path.into(),
            bytes: std::fs::read(path).unwrap_or_else(|e| {
                panic!("{path}: {e} (python3 weights_tools/make_train_fixtures.py writes it)")
            }),
        }
    }

    fn tensors(&self) -> SafeTensors<'_> {
        SafeTensors::deserialize(&self.bytes).expect("fixture parses")
    }

    /// A float tensor's values as f64 (stored as f32 or f64).
    fn f64(&self, key: &str) -> Vec<f64> {
        let st = self.tensors();
        let v = st
            .tensor(key)
            .unwrap_or_else(|_| panic!("{}: no tensor {key}", self.path));
        match v.dtype() {
            Dtype::F64 => v
                .data()
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                .collect(),
            Dtype::F32 => v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()) as f64)
                .collect(),
            other => panic!("{key}: {other:?}"),
        }
    }

    fn f32(&self, key: &str) -> Vec<f32> {
        self.f64(key).iter().map(|&v| v as f32).collect()
    }

    fn shape(&self, key: &str) -> Vec<usize> {
        self.tensors().tensor(key).unwrap().shape().to_vec()
    }

    fn labels(&self) -> Vec<u32> {
        let st = self.tensors();
        let v = st.tensor("labels").expect("labels");
        v.data()
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap()) as u32)
            .collect()
    }

    /// The network its `param.*` tensors describe, and their values.
    fn model(&self) -> (Network, Vec<LayerParams<f32>>) {
        let st = self.tensors();
        let tensors = st
            .names()
            .into_iter()
            .filter_map(|k| k.strip_prefix("param.").map(|name| (k, name.to_string())))
            .map(|(key, name)| {
                let t = RawTensor {
                    shape: self.shape(key),
                    data: self.f32(key),
                    dtype: "F32".into(),
                };
                (name, t)
            })
            .collect();
        let wf = WeightFile {
            path: self.path.clone().into(),
            tensors,
        };
        let net = Network::from_weights(&wf).unwrap();
        let params = read_params(&net, |name, _| Ok(self.f32(&format!("param.{name}")))).unwrap();
        (net, params)
    }
}

/// The fixture's batch.
struct Data {
    input: Vec<f32>,
    dims: Dims,
    labels: Vec<u32>,
    mask: Vec<f32>,
}

impl Data {
    fn of(fx: &Fixture) -> Data {
        let s = fx.shape("input");
        Data {
            input: fx.f32("input"),
            dims: Dims::new(s[0], s[1], s[2], s[3]),
            labels: fx.labels(),
            mask: fx.f32("mask"),
        }
    }

    fn batch(&self) -> Batch<'_, f32> {
        Batch {
            input: &self.input,
            dims: self.dims,
            labels: &self.labels,
            mask: &self.mask,
        }
    }
}

/// `‖ours − reference‖₂ / ‖reference‖₂` in f64.
fn rel_l2(ours: &[f64], reference: &[f64]) -> f64 {
    let (mut diff, mut norm) = (0.0f64, 0.0f64);
    for (&a, &b) in ours.iter().zip(reference) {
        diff += (a - b).powi(2);
        norm += b * b;
    }
    if norm == 0.0 {
        diff.sqrt()
    } else {
        (diff / norm).sqrt()
    }
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// The loss before each of `steps` AdamW steps (the authors' settings at `lr`) on one batch.
fn adamw_losses(
    net: &Network,
    mut params: Vec<LayerParams<f32>>,
    batch: &Batch<'_, f32>,
    lr: f64,
    steps: usize,
) -> Vec<f64> {
    let opt = AdamW::authors(lr);
    let mut states: Vec<Vec<AdamState<f32>>> = params
        .iter_mut()
        .map(|p| {
            p.trainable_mut()
                .iter()
                .map(|t| AdamState::new(t.len()))
                .collect()
        })
        .collect();
    let recipe = LossRecipe::authors();
    let mut losses = vec![];
    for _ in 0..steps {
        let step = loss_and_gradients(net, &params, batch, &recipe).unwrap();
        update_all_running_stats(&mut params, &step.tape, BN_MOMENTUM).unwrap();
        for ((p, g), s) in params.iter_mut().zip(&step.grads.layers).zip(&mut states) {
            for ((t, g), s) in p.trainable_mut().into_iter().zip(g.tensors()).zip(s) {
                opt.step(t, g, s).unwrap();
            }
        }
        losses.push(step.loss.total as f64);
    }
    losses
}

/// Prints both curves and returns the largest relative difference of a step.
fn compare_curves(ours: &[f64], theirs: &[f64]) -> f64 {
    println!(
        "{:>4} {:>14} {:>14} {:>10}",
        "step", "fidnet", "pytorch", "rel diff"
    );
    let mut worst = 0.0f64;
    for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
        let d = ((a - b) / b).abs();
        println!("{:>4} {a:>14.6} {b:>14.6} {d:>10.2e}", i + 1);
        worst = worst.max(d);
    }
    println!("worst relative difference {worst:.2e}");
    worst
}

#[test]
fn adamw_curve_matches_the_pytorch_twin() {
    let fx = Fixture::open(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/train/adamw_curve.safetensors"
    ));
    let (net, params) = fx.model();
    let data = Data::of(&fx);
    let theirs = fx.f64("losses");
    println!("\nnarrow model, 20 AdamW steps: fidnet f32 vs PyTorch f64");
    let ours = adamw_losses(&net, params, &data.batch(), fx.f64("lr")[0], theirs.len());
    let worst = compare_curves(&ours, &theirs);
    assert!(worst <= CURVE_TOLERANCE, "{worst:.3e}");
}

/// Every trainable tensor's name, by layer, in [`LayerParams::trainable_mut`] order.
fn trainable_names(net: &Network) -> Vec<Vec<String>> {
    net.convs
        .iter()
        .map(|c| {
            tensor_names(c)
                .into_iter()
                .map(|(n, _)| n)
                .filter(|n| !n.ends_with("running_mean") && !n.ends_with("running_var"))
                .collect()
        })
        .collect()
}

/// Whether `name` is a conv bias before a train-mode BatchNorm, whose gradient is zero in exact
/// arithmetic (the batch mean removes it), so that only its size, not a relative error, means
/// anything.
fn zero_in_exact_arithmetic(net: &Network, name: &str) -> bool {
    net.convs
        .iter()
        .any(|c| c.has_bias && c.bn.is_some() && name == format!("{}.bias", c.name))
}

/// A step's gradients by layer and tensor, as f64.
fn gradients<T: fidnet::train::Float>(
    grads: &fidnet::train::network::NetworkGrads<T>,
) -> Vec<Vec<Vec<f64>>> {
    grads
        .layers
        .iter()
        .map(|l| {
            l.tensors()
                .iter()
                .map(|t| t.iter().map(|v| v.to_f64()).collect())
                .collect()
        })
        .collect()
}

/// Against the fixture's `grad.*`: sorted `(relative L2, name)` of every gradient with a nonzero
/// exact value, and the largest norm of the others relative to the largest gradient norm.
fn gradient_errors(
    fx: &Fixture,
    net: &Network,
    grads: &[Vec<Vec<f64>>],
) -> (Vec<(f64, String)>, f64) {
    let names = trainable_names(net);
    let named: Vec<(&String, &Vec<f64>)> = names
        .iter()
        .zip(grads)
        .flat_map(|(names, g)| names.iter().zip(g))
        .collect();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let largest = named
        .iter()
        .map(|(n, _)| norm(&fx.f64(&format!("grad.{n}"))))
        .fold(0.0, f64::max);
    let (mut errors, mut noise) = (vec![], 0.0f64);
    for (name, g) in named {
        if zero_in_exact_arithmetic(net, name) {
            noise = noise.max(norm(g) / largest);
        } else {
            errors.push((rel_l2(g, &fx.f64(&format!("grad.{name}"))), name.clone()));
        }
    }
    errors.sort_by(|a, b| a.0.total_cmp(&b.0));
    (errors, noise)
}

/// Prints and returns (median, worst) of the errors.
fn summarise(what: &str, (errors, noise): &(Vec<(f64, String)>, f64)) -> (f64, f64) {
    let (worst, name) = errors.last().unwrap();
    let median = errors[errors.len() / 2].0;
    println!(
        "{what}: {} tensors, median {median:.2e}, worst {worst:.2e} ({name}); the biases before a \
         BatchNorm (exactly 0) at most {noise:.1e} of the largest gradient norm",
        errors.len(),
    );
    (median, *worst)
}

/// The fixture's BatchNorm running statistics after the step against `params`': the worst
/// relative L2 and its tensor.
fn running_stats_error<T: fidnet::train::Float>(
    fx: &Fixture,
    net: &Network,
    params: &[LayerParams<T>],
) -> (f64, String) {
    let mut worst = (0.0f64, String::new());
    for (c, p) in net.convs.iter().zip(params) {
        let (Some(name), Some(bn)) = (&c.bn, &p.bn) else {
            continue;
        };
        for (what, v) in [
            ("running_mean", &bn.running_mean),
            ("running_var", &bn.running_var),
        ] {
            let key = format!("{name}.{what}");
            let ours: Vec<f64> = v.iter().map(|x| x.to_f64()).collect();
            let e = rel_l2(&ours, &fx.f64(&format!("after.{key}")));
            if e > worst.0 {
                worst = (e, key);
            }
        }
    }
    worst
}

/// One step's figures against the twin's float64 step.
struct StepFigures {
    /// Relative error of the loss.
    loss: f64,
    /// Worst per-tensor relative L2 of fidnet's f32 gradients, and of PyTorch's own f32 step's.
    worst: f64,
    torch32_worst: f64,
    /// Worst relative L2 of the BatchNorm running statistics after the step.
    stats: f64,
}

/// fidnet's f32 step from the fixture's state on its batch against the twin's float64 step (and
/// PyTorch's f32 step beside it), with the figures printed.
fn step_against_the_twin(fx: &Fixture, what: &str) -> StepFigures {
    let (net, mut params) = fx.model();
    let data = Data::of(fx);
    let step = loss_and_gradients(&net, &params, &data.batch(), &LossRecipe::authors()).unwrap();
    update_all_running_stats(&mut params, &step.tape, BN_MOMENTUM).unwrap();
    let loss = fx.f64("loss")[0];
    let loss_err = ((step.loss.total as f64 - loss) / loss).abs();
    let torch32_err = ((fx.f64("f32.loss")[0] - loss) / loss).abs();
    println!("\n{what}, one step against PyTorch float64");
    println!(
        "loss {loss:.6}: fidnet f32 relative error {loss_err:.2e} (PyTorch f32 {torch32_err:.2e})"
    );
    let logits_err = rel_l2(&f64s(step.tape.logits(&net)), &fx.f64("logits"));
    let dlogits_err = rel_l2(&f64s(&step.loss.grad_logits), &fx.f64("dlogits"));
    println!("logits relative L2 {logits_err:.2e}, their gradient {dlogits_err:.2e}");
    let ours = gradient_errors(fx, &net, &gradients(&step.grads));
    let (_, worst) = summarise("gradients, fidnet f32", &ours);
    for (e, name) in ours.0.iter().rev().take(5) {
        println!("  {name:<44} {e:.2e}");
    }
    // PyTorch's own f32 step against its f64 one: the yardstick of what f32 keeps here.
    let torch32: Vec<Vec<Vec<f64>>> = trainable_names(&net)
        .iter()
        .map(|names| {
            names
                .iter()
                .map(|n| fx.f64(&format!("f32.grad.{n}")))
                .collect()
        })
        .collect();
    let (_, torch32_worst) = summarise(
        "gradients, PyTorch f32",
        &gradient_errors(fx, &net, &torch32),
    );
    // The backward alone, from PyTorch's exact logit gradient.
    let tape = forward_train(&net, &fx.model().1, &data.input, data.dims).unwrap();
    let from_torch = backward(&net, &fx.model().1, &tape, &fx.f32("dlogits")).unwrap();
    summarise(
        "gradients, fidnet f32 from PyTorch's logit gradient",
        &gradient_errors(fx, &net, &gradients(&from_torch)),
    );
    let stats = running_stats_error(fx, &net, &params);
    println!(
        "BatchNorm running statistics: worst relative L2 {:.2e} ({})",
        stats.0, stats.1
    );
    StepFigures {
        loss: loss_err,
        worst,
        torch32_worst,
        stats: stats.0,
    }
}

#[test]
#[ignore = "needs target/train-fixtures/released_step.safetensors (110 MB, not committed): \
            python3 weights_tools/make_train_fixtures.py --released target/train-fixtures (torch)"]
fn released_step_matches_the_pytorch_twin() {
    let fx = Fixture::open(RELEASED);
    let f = step_against_the_twin(&fx, "released architecture (random init), 64x512 batch 2");
    assert!(f.loss <= 1e-5, "loss {:.3e}", f.loss);
    assert!(f.stats <= 1e-5, "running statistics {:.3e}", f.stats);
    // The goal is 1e-3 per tensor; this random-init state's train-mode BatchNorms amplify f32
    // rounding beyond it in PyTorch's own f32 step too (median 5.5e-3), so the bound is PyTorch
    // f32's worst with half again as margin.
    assert!(
        f.worst <= 1e-3_f64.max(1.5 * f.torch32_worst),
        "whole step {:.3e} (PyTorch f32 {:.3e})",
        f.worst,
        f.torch32_worst
    );
}

/// From a trained state on real data — the demo model, which fidnet trained on the bundled
/// frame, on two 64×512 windows of that frame — the f32 step meets the gradient goal itself.
#[test]
#[ignore = "needs target/train-fixtures/trained_step.safetensors (not committed): cargo run \
            --release --example write_train_batch -- target/train-fixtures/trained_batch.safetensors, \
            then python3 weights_tools/make_train_fixtures.py --trained target/train-fixtures (torch)"]
fn trained_step_matches_the_pytorch_twin() {
    let fx = Fixture::open(TRAINED);
    let f = step_against_the_twin(&fx, "demo model (trained), bundled frame, 2 × 64x512");
    assert!(f.loss <= 1e-5, "loss {:.3e}", f.loss);
    assert!(f.stats <= 1e-5, "running statistics {:.3e}", f.stats);
    assert!(
        f.worst <= 1e-3,
        "whole step {:.3e} (PyTorch f32 {:.3e})",
        f.worst,
        f.torch32_worst
    );
}

#[test]
#[ignore = "needs target/train-fixtures/released_step.safetensors (python3 \
            weights_tools/make_train_fixtures.py --released target/train-fixtures) and ~10 min"]
fn released_step_in_f64_matches_the_pytorch_twin() {
    let fx = Fixture::open(RELEASED);
    let (net, _) = fx.model();
    let mut params: Vec<LayerParams<f64>> =
        read_params(&net, |name, _| Ok(fx.f64(&format!("param.{name}")))).unwrap();
    let data = Data::of(&fx);
    let (input, mask) = (f64s(&data.input), f64s(&data.mask));
    let batch = Batch {
        input: &input,
        dims: data.dims,
        labels: &data.labels,
        mask: &mask,
    };
    let step = loss_and_gradients(&net, &params, &batch, &LossRecipe::authors()).unwrap();
    update_all_running_stats(&mut params, &step.tape, BN_MOMENTUM).unwrap();
    let loss = fx.f64("loss")[0];
    let loss_err = ((step.loss.total - loss) / loss).abs();
    println!(
        "\nreleased architecture, 64x512 batch 2, fidnet's f64 reference step vs PyTorch float64"
    );
    println!("loss relative error {loss_err:.2e}");
    let (_, worst) = summarise(
        "gradients, fidnet f64",
        &gradient_errors(&fx, &net, &gradients(&step.grads)),
    );
    let stats = running_stats_error(&fx, &net, &params);
    println!(
        "BatchNorm running statistics: worst relative L2 {:.2e} ({})",
        stats.0, stats.1
    );
    assert!(
        loss_err <= 1e-9 && worst <= 1e-6 && stats.0 <= 1e-9,
        "{loss_err:.2e} {worst:.2e} {stats:?}"
    );
}

#[test]
#[ignore = "needs target/train-fixtures/released_step.safetensors (110 MB, not committed): \
            python3 weights_tools/make_train_fixtures.py --released target/train-fixtures (torch)"]
fn released_adamw_curve_matches_the_pytorch_twin() {
    let fx = Fixture::open(RELEASED);
    let (net, params) = fx.model();
    let data = Data::of(&fx);
    let theirs = fx.f64("curve.losses");
    println!("\nreleased architecture, 64x512 batch 2, 20 AdamW steps: fidnet f32 vs PyTorch f32");
    let ours = adamw_losses(&net, params, &data.batch(), fx.f64("lr")[0], theirs.len());
    let worst = compare_curves(&ours, &theirs);
    assert!(worst <= CURVE_TOLERANCE, "{worst:.3e}");
}
