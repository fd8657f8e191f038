//! The whole network's train-mode forward and backward (`fidnet::train::network`) on a tiny
//! architecture of the released topology: every parameter's gradient of the authors' loss against
//! f64 central differences, and (when the fixture is there) the loss, every gradient and the
//! running statistics against the PyTorch twin (`weights_tools/make_train_fixtures.py`).
//! `cargo test --release --test train_network -- --nocapture` prints the per-tensor errors.

use fidnet::model::random::{random_state_dict, Rng, Topology};
use fidnet::model::weights::{RawTensor, WeightFile};
use fidnet::model::Network;
use fidnet::train::batchnorm::BN_MOMENTUM;
use fidnet::train::loss::LossRecipe;
use fidnet::train::network::{loss_and_gradients, update_all_running_stats, Batch};
use fidnet::train::params::{params_from_weights, read_params, tensor_names, LayerParams};
use fidnet::train::Dims;
use safetensors::{Dtype, SafeTensors};

/// Central-difference step.
const FD_STEP: f64 = 1e-6;
/// Largest relative error of a parameter tensor's gradient against central differences.
const FD_TOLERANCE: f64 = 1e-5;
/// Largest relative error against PyTorch float64 (loss, gradients, running statistics).
const TORCH_TOLERANCE: f64 = 1e-9;

/// The released topology with one block per layer and every width 4: 5 input channels, 20 classes.
fn tiny() -> Topology {
    Topology {
        in_channels: 5,
        stem: [4, 4, 6, 8],
        widths: [4; 4],
        blocks: [1, 1, 1, 1],
        head: [6, 4],
        classes: 20,
    }
}

fn weight_file(tensors: Vec<(String, Vec<usize>, Vec<f32>)>) -> WeightFile {
    WeightFile {
        path: "tiny test model".into(),
        tensors: tensors
            .into_iter()
            .map(|(name, shape, data)| {
                let t = RawTensor {
                    shape,
                    data,
                    dtype: "F32".into(),
                };
                (name, t)
            })
            .collect(),
    }
}

/// Largest magnitude.
fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// `max |ours − ref| / max(max |ref|, floor)`.
fn rel_err(ours: &[f64], reference: &[f64], floor: f64) -> f64 {
    let scale = max_abs(reference).max(floor);
    let diff = ours
        .iter()
        .zip(reference)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    if scale == 0.0 {
        diff
    } else {
        diff / scale
    }
}

struct Data {
    input: Vec<f64>,
    dims: Dims,
    labels: Vec<u32>,
    mask: Vec<f64>,
}

impl Data {
    fn batch(&self) -> Batch<'_, f64> {
        Batch {
            input: &self.input,
            dims: self.dims,
            labels: &self.labels,
            mask: &self.mask,
        }
    }
}

fn random_data(rng: &mut Rng, dims: Dims) -> Data {
    let uniform = |rng: &mut Rng, lo: f32, hi: f32| rng.uniform(lo, hi) as f64;
    let input = (0..dims.len()).map(|_| uniform(rng, -1.0, 1.0)).collect();
    let labels = (0..dims.pixels())
        .map(|_| (rng.next_f32() * 20.0) as u32 % 20)
        .collect();
    let mask = (0..dims.pixels()).map(|_| uniform(rng, 0.0, 0.8)).collect();
    Data {
        input,
        dims,
        labels,
        mask,
    }
}

/// Every trainable tensor's state_dict name with its layer and index in
/// [`LayerParams::trainable_mut`].
fn trainable_names(net: &Network) -> Vec<(String, usize, usize)> {
    net.convs
        .iter()
        .enumerate()
        .flat_map(|(i, c)| {
            tensor_names(c)
                .into_iter()
                .filter(|(n, _)| !n.ends_with("running_mean") && !n.ends_with("running_var"))
                .enumerate()
                .map(move |(j, (n, _))| (n, i, j))
        })
        .collect()
}

#[test]
fn every_parameter_gradient_matches_finite_differences() {
    let topo = tiny();
    let wf = weight_file(random_state_dict(&topo, 11));
    let net = Network::from_weights(&wf).unwrap();
    let params: Vec<LayerParams<f64>> = params_from_weights(&net, &wf).unwrap();
    let data = random_data(&mut Rng::new(12), Dims::new(2, 5, 6, 10));
    let recipe = LossRecipe::authors();
    let step = loss_and_gradients(&net, &params, &data.batch(), &recipe).unwrap();
    let loss_at = |p: &[LayerParams<f64>]| {
        loss_and_gradients(&net, p, &data.batch(), &recipe)
            .unwrap()
            .loss
            .total
    };
    // A tensor whose true gradient is zero (a conv bias before a train-mode BatchNorm: the batch
    // mean removes it) is measured against a floor of 1e-3 of the largest gradient of the model.
    let floor = 1e-3
        * step
            .grads
            .layers
            .iter()
            .flat_map(|l| l.tensors())
            .map(|t| max_abs(t))
            .fold(0.0, f64::max);
    println!(
        "\ntiny network (loss {:.6}): max relative error of each parameter's gradient against \
         central differences (floor {floor:.2e})",
        step.loss.total
    );
    println!("{:<40} {:>10} {:>10}", "tensor", "max |grad|", "error");
    let mut worst = (String::new(), 0.0f64);
    let mut probe = params.clone();
    for (name, layer, j) in trainable_names(&net) {
        let analytic = step.grads.layers[layer].tensors()[j].clone();
        let numeric: Vec<f64> = (0..analytic.len())
            .map(|k| {
                let v = probe[layer].trainable_mut()[j][k];
                probe[layer].trainable_mut()[j][k] = v + FD_STEP;
                let up = loss_at(&probe);
                probe[layer].trainable_mut()[j][k] = v - FD_STEP;
                let down = loss_at(&probe);
                probe[layer].trainable_mut()[j][k] = v;
                (up - down) / (2.0 * FD_STEP)
            })
            .collect();
        let e = rel_err(&analytic, &numeric, floor);
        println!("{name:<40} {:>10.3e} {e:>10.3e}", max_abs(&analytic));
        if e > worst.1 {
            worst = (name, e);
        }
    }
    println!("worst: {} {:.3e}", worst.0, worst.1);
    assert!(
        worst.1 <= FD_TOLERANCE,
        "{}: {:.3e} (tolerance {FD_TOLERANCE:e})",
        worst.0,
        worst.1
    );
}

// ---- against the PyTorch twin ------------------------------------------------------------------------

/// `tests/data/train/network.safetensors`: a tiny FIDNet's state, a batch, and PyTorch's step.
struct TorchStep {
    bytes: Vec<u8>,
}

impl TorchStep {
    fn open() -> TorchStep {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/train/network.safetensors"
        );
        TorchStep {
            bytes: std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}")),
        }
    }

    fn tensors(&self) -> SafeTensors<'_> {
        SafeTensors::deserialize(&self.bytes).expect("fixture parses")
    }

    fn f64(&self, key: &str) -> Vec<f64> {
        let st = self.tensors();
        let v = st.tensor(key).unwrap_or_else(|_| panic!("no tensor {key}"));
        assert_eq!(v.dtype(), Dtype::F64, "{key}");
        v.data()
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
            .collect()
    }

    fn labels(&self) -> Vec<u32> {
        let st = self.tensors();
        let v = st.tensor("labels").expect("labels");
        v.data()
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap()) as u32)
            .collect()
    }

    /// The model's state as a weight file (f32; the network is built from its names and shapes).
    fn weight_file(&self) -> WeightFile {
        let st = self.tensors();
        let tensors = st
            .names()
            .into_iter()
            .filter_map(|k| k.strip_prefix("param.").map(|name| (k, name.to_string())))
            .map(|(key, name)| {
                let shape = st.tensor(key).unwrap().shape().to_vec();
                let data = self.f64(key).iter().map(|&v| v as f32).collect();
                (name, shape, data)
            })
            .collect();
        weight_file(tensors)
    }
}

/// Our loss and, by state_dict name, every gradient and running statistic after the step.
fn our_step<T: fidnet::train::Float>(
    fx: &TorchStep,
    net: &Network,
) -> (f64, Vec<(String, Vec<f64>)>) {
    let convert = |v: &[f64]| v.iter().map(|&x| T::from_f64(x)).collect::<Vec<T>>();
    let mut params: Vec<LayerParams<T>> = read_params(net, |name, _| {
        Ok(convert(&fx.f64(&format!("param.{name}"))))
    })
    .unwrap();
    let (input, mask, labels) = (
        convert(&fx.f64("input")),
        convert(&fx.f64("mask")),
        fx.labels(),
    );
    let dims = Dims::new(2, net.in_channels, 6, 10);
    let batch = Batch {
        input: &input,
        dims,
        labels: &labels,
        mask: &mask,
    };
    let step = loss_and_gradients(net, &params, &batch, &LossRecipe::authors()).unwrap();
    update_all_running_stats(&mut params, &step.tape, BN_MOMENTUM).unwrap();
    let f64s = |v: &[T]| v.iter().map(|x| x.to_f64()).collect::<Vec<f64>>();
    let mut named = vec![];
    for (i, c) in net.convs.iter().enumerate() {
        let names = trainable_names(net);
        for ((name, _, _), g) in names
            .iter()
            .filter(|(_, layer, _)| *layer == i)
            .zip(step.grads.layers[i].tensors())
        {
            named.push((format!("grad.{name}"), f64s(g)));
        }
        if let (Some(bn_name), Some(bn)) = (&c.bn, &params[i].bn) {
            named.push((
                format!("after.{bn_name}.running_mean"),
                f64s(&bn.running_mean),
            ));
            named.push((
                format!("after.{bn_name}.running_var"),
                f64s(&bn.running_var),
            ));
        }
    }
    (step.loss.total.to_f64(), named)
}

#[test]
fn a_whole_step_matches_the_pytorch_twin() {
    let fx = TorchStep::open();
    let net = Network::from_weights(&fx.weight_file()).unwrap();
    let torch_loss = fx.f64("loss")[0];
    let (loss64, ours64) = our_step::<f64>(&fx, &net);
    let (loss32, ours32) = our_step::<f32>(&fx, &net);
    println!("\ntiny network step against PyTorch float64: loss {torch_loss:.9}");
    println!(
        "loss relative error: ours f64 {:.3e}, ours f32 {:.3e}",
        ((loss64 - torch_loss) / torch_loss).abs(),
        ((loss32 - torch_loss) / torch_loss).abs()
    );
    // As in the finite-difference test, gradients that are zero in exact arithmetic (conv biases
    // before a train-mode BatchNorm) are measured against 1e-3 of the model's largest gradient.
    let floor = 1e-3
        * ours64
            .iter()
            .filter(|(k, _)| k.starts_with("grad."))
            .map(|(k, _)| max_abs(&fx.f64(k)))
            .fold(0.0, f64::max);
    let mut errors: Vec<(String, f64, f64)> = ours64
        .iter()
        .zip(&ours32)
        .map(|((key, v64), (_, v32))| {
            let reference = fx.f64(key);
            let floor = if key.starts_with("grad.") { floor } else { 0.0 };
            let err = |v: &[f64]| rel_err(v, &reference, floor);
            (key.clone(), err(v64), err(v32))
        })
        .collect();
    assert_eq!(
        errors.len(),
        fx.tensors()
            .names()
            .iter()
            .filter(|k| k.starts_with("grad.") || k.starts_with("after."))
            .count()
    );
    errors.sort_by(|a, b| a.1.total_cmp(&b.1));
    let median = &errors[errors.len() / 2];
    let worst64 = errors.last().unwrap();
    let worst32 = errors.iter().max_by(|a, b| a.2.total_cmp(&b.2)).unwrap();
    println!(
        "{} tensors (gradients, running statistics): f64 worst {:.3e} ({}), median {:.3e}; f32 worst {:.3e} ({})",
        errors.len(),
        worst64.1,
        worst64.0,
        median.1,
        worst32.2,
        worst32.0
    );
    assert!(((loss64 - torch_loss) / torch_loss).abs() <= TORCH_TOLERANCE);
    assert!(
        worst64.1 <= TORCH_TOLERANCE,
        "{}: {:.3e}",
        worst64.0,
        worst64.1
    );
    assert!(worst32.2 <= 1e-3, "{} in f32: {:.3e}", worst32.0, worst32.2);
}
