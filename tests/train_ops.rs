//! The training references of `fidnet::train`, every operation's backward checked two ways:
//! - against PyTorch autograd, on the float64 fixtures `weights_tools/make_train_fixtures.py` wrote
//!   into `tests/data/train/` (the authors' loss definitions copied there), running our code in f64
//!   and in f32 (inputs rounded);
//! - against f64 central finite differences of `Σ output · g` (a random `g`) or of the loss.
//!
//! Errors are relative to the largest reference value: `max |ours − ref| / max |ref|`.
//! `cargo test --release --test train_ops -- --nocapture` prints both tables.

use fidnet::model::random::Rng;
use fidnet::model::shape::ConvShape;
use fidnet::train::batchnorm::{
    batch_norm_train_backward, batch_norm_train_forward, update_running_stats, BN_MOMENTUM,
};
use fidnet::train::conv::{conv2d_backward, conv2d_forward};
use fidnet::train::cross_entropy::{class_weights, weighted_cross_entropy, HARDEST_FRACTION};
use fidnet::train::fid::{concat_backward, concat_forward, upsample_backward, upsample_forward};
use fidnet::train::float::convert;
use fidnet::train::loss::{segmentation_loss, LossRecipe};
use fidnet::train::lovasz::lovasz_softmax;
use fidnet::train::optim::{AdamState, AdamW, Sgd};
use fidnet::train::pointwise::{
    leaky_relu_backward, leaky_relu_forward, residual_add_backward, residual_add_forward,
};
use fidnet::train::softmax::{softmax_backward, softmax_forward};
use fidnet::train::{Dims, Float};
use safetensors::{Dtype, SafeTensors};

/// Largest f64 error against PyTorch's float64 autograd.
const TORCH_F64_TOLERANCE: f64 = 1e-10;
/// Largest f32 error against PyTorch's float64 autograd (f32 rounding of inputs and sums).
const TORCH_F32_TOLERANCE: f64 = 1e-4;
/// Largest error of the analytic f64 gradient against central differences.
const FD_TOLERANCE: f64 = 1e-6;
/// Central-difference step.
const FD_STEP: f64 = 1e-6;

/// `max |ours − reference| / max |reference|`.
fn rel_err(ours: &[f64], reference: &[f64]) -> f64 {
    assert_eq!(ours.len(), reference.len(), "lengths differ");
    let scale = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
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

/// One fixture file of `tests/data/train/`.
struct Fixture {
    name: String,
    bytes: Vec<u8>,
}

impl Fixture {
    fn open(name: &str) -> Fixture {
        let path = format!(
            "{}/tests/data/train/{name}.safetensors",
            env!("CARGO_MANIFEST_DIR")
        );
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        Fixture {
            name: name.into(),
            bytes,
        }
    }

    fn raw(&self, key: &str) -> (Dtype, Vec<usize>, Vec<u8>) {
        let st = SafeTensors::deserialize(&self.bytes).expect("fixture parses");
        let v = st
            .tensor(key)
            .unwrap_or_else(|_| panic!("{}: no tensor {key}", self.name));
        (v.dtype(), v.shape().to_vec(), v.data().to_vec())
    }

    fn shape(&self, key: &str) -> Vec<usize> {
        self.raw(key).1
    }

    fn f64(&self, key: &str) -> Vec<f64> {
        let (dtype, _, data) = self.raw(key);
        assert_eq!(dtype, Dtype::F64, "{}: {key}", self.name);
        data.chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
            .collect()
    }

    fn get<T: Float>(&self, key: &str) -> Vec<T> {
        convert(&self.f64(key))
    }

    fn labels(&self, key: &str) -> Vec<u32> {
        let (dtype, _, data) = self.raw(key);
        assert_eq!(dtype, Dtype::I64, "{}: {key}", self.name);
        data.chunks_exact(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap()) as u32)
            .collect()
    }

    fn dims(&self, key: &str) -> Dims {
        let s = self.shape(key);
        Dims::new(s[0], s[1], s[2], s[3])
    }
}

/// Our values of an operation, each named by the fixture key it is compared with.
type Outputs = Vec<(String, Vec<f64>)>;

fn out<T: Float>(key: impl Into<String>, v: &[T]) -> (String, Vec<f64>) {
    (key.into(), convert(v))
}

fn scalar_out<T: Float>(key: impl Into<String>, v: T) -> (String, Vec<f64>) {
    (key.into(), vec![v.to_f64()])
}

/// The worst error of `ours` against the fixture's tensors of the same names.
fn worst_against(fx: &Fixture, ours: &Outputs) -> f64 {
    ours.iter()
        .map(|(key, v)| rel_err(v, &fx.f64(key)))
        .fold(0.0, f64::max)
}

struct TorchRow {
    op: String,
    f64_err: f64,
    f32_err: f64,
}

fn torch_row(op: &str, fx: &Fixture, f64_out: Outputs, f32_out: Outputs) -> TorchRow {
    TorchRow {
        op: op.into(),
        f64_err: worst_against(fx, &f64_out),
        f32_err: worst_against(fx, &f32_out),
    }
}

fn conv_case(name: &str) -> (usize, usize, bool) {
    let b = name.as_bytes();
    (
        (b[1] - b'0') as usize,
        (b[3] - b'0') as usize,
        name.ends_with('b'),
    )
}

fn conv_outputs<T: Float>(fx: &Fixture, case: &str) -> Outputs {
    let (kernel, stride, has_bias) = conv_case(case);
    let d = fx.dims(&format!("{case}.x"));
    let wd = fx.shape(&format!("{case}.weight"));
    let shape = ConvShape {
        cin: d.channels,
        cout: wd[0],
        kernel,
        stride,
        in_h: d.height,
        in_w: d.width,
    };
    let x = fx.get::<T>(&format!("{case}.x"));
    let w = fx.get::<T>(&format!("{case}.weight"));
    let b = has_bias.then(|| fx.get::<T>(&format!("{case}.bias")));
    let dy = fx.get::<T>(&format!("{case}.dy"));
    let y = conv2d_forward(&x, d.batch, &shape, &w, b.as_deref()).unwrap();
    let g = conv2d_backward(&x, d.batch, &shape, &w, &dy).unwrap();
    let mut o = vec![
        out(format!("{case}.y"), &y),
        out(format!("{case}.dx"), &g.input),
        out(format!("{case}.dweight"), &g.weight),
    ];
    if has_bias {
        o.push(out(format!("{case}.dbias"), &g.bias));
    }
    o
}

fn batchnorm_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let d = fx.dims("x");
    let (x, gamma, beta) = (fx.get::<T>("x"), fx.get::<T>("gamma"), fx.get::<T>("beta"));
    let (y, stats) = batch_norm_train_forward(&x, d, &gamma, &beta).unwrap();
    let g = batch_norm_train_backward(&x, d, &gamma, &stats, &fx.get::<T>("dy")).unwrap();
    let (mut rm, mut rv) = (fx.get::<T>("running_mean"), fx.get::<T>("running_var"));
    update_running_stats(&mut rm, &mut rv, &stats, BN_MOMENTUM).unwrap();
    vec![
        out("y", &y),
        out("dx", &g.input),
        out("dgamma", &g.gamma),
        out("dbeta", &g.beta),
        out("running_mean_after", &rm),
        out("running_var_after", &rv),
    ]
}

fn leaky_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let y = leaky_relu_forward(&fx.get::<T>("leaky.x"));
    let dx = leaky_relu_backward(&y, &fx.get::<T>("leaky.dy")).unwrap();
    vec![out("leaky.y", &y), out("leaky.dx", &dx)]
}

fn add_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let y = residual_add_forward(&fx.get::<T>("add.a"), &fx.get::<T>("add.b")).unwrap();
    let (da, db) = residual_add_backward(&fx.get::<T>("add.dy"));
    vec![out("add.y", &y), out("add.da", &da), out("add.db", &db)]
}

const UPSAMPLE_CASES: [&str; 4] = ["up3x4to5x7", "up2x3to8x13", "up1x4to3x9", "up4x8to16x32"];

fn upsample_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let mut o = vec![];
    for case in UPSAMPLE_CASES {
        let d = fx.dims(&format!("{case}.x"));
        let od = fx.dims(&format!("{case}.y"));
        let x = fx.get::<T>(&format!("{case}.x"));
        let y = upsample_forward(&x, d, od.height, od.width).unwrap();
        let dy = fx.get::<T>(&format!("{case}.dy"));
        let dx = upsample_backward(&dy, d, od.height, od.width).unwrap();
        o.push(out(format!("{case}.y"), &y));
        o.push(out(format!("{case}.dx"), &dx));
    }
    o
}

fn concat_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let parts: Vec<(Vec<T>, usize)> = (0..3)
        .map(|i| {
            let key = format!("concat.x{i}");
            (fx.get::<T>(&key), fx.dims(&key).channels)
        })
        .collect();
    let d = fx.dims("concat.y");
    let refs: Vec<(&[T], usize)> = parts.iter().map(|(v, c)| (v.as_slice(), *c)).collect();
    let y = concat_forward(&refs, d.batch, d.plane()).unwrap();
    let channels: Vec<usize> = parts.iter().map(|p| p.1).collect();
    let grads = concat_backward(&fx.get::<T>("concat.dy"), &channels, d.batch, d.plane()).unwrap();
    let mut o = vec![out("concat.y", &y)];
    o.extend(
        grads
            .iter()
            .enumerate()
            .map(|(i, g)| out(format!("concat.dx{i}"), g)),
    );
    o
}

fn softmax_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let d = fx.dims("z");
    let p = softmax_forward(&fx.get::<T>("z"), d).unwrap();
    let dz = softmax_backward(&p, &fx.get::<T>("dy"), d).unwrap();
    vec![out("p", &p), out("dz", &dz)]
}

fn authors_weights<T: Float>() -> Vec<T> {
    class_weights().iter().map(|&w| T::from_f64(w)).collect()
}

fn ce_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let d = fx.dims("ce.logits");
    let r = weighted_cross_entropy(
        &fx.get::<T>("ce.logits"),
        &fx.labels("ce.labels"),
        &fx.get::<T>("ce.mask"),
        d,
        &authors_weights::<T>(),
        HARDEST_FRACTION,
    )
    .unwrap();
    vec![scalar_out("ce.loss", r.loss), out("ce.dlogits", &r.grad)]
}

fn lovasz_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let d = fx.dims("lovasz.probs");
    let r = lovasz_softmax(&fx.get::<T>("lovasz.probs"), &fx.labels("lovasz.labels"), d).unwrap();
    vec![
        scalar_out("lovasz.loss", r.loss),
        out("lovasz.dprobs", &r.grad),
    ]
}

fn ties_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let d = fx.dims("ties.probs");
    let r = lovasz_softmax(&fx.get::<T>("ties.probs"), &fx.labels("ties.labels"), d).unwrap();
    vec![scalar_out("ties.loss", r.loss)]
}

fn total_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let d = fx.dims("total.logits");
    let r = segmentation_loss(
        &fx.get::<T>("total.logits"),
        &fx.labels("total.labels"),
        &fx.get::<T>("total.mask"),
        d,
        &LossRecipe::authors(),
    )
    .unwrap();
    vec![
        scalar_out("total.loss", r.total),
        scalar_out("total.ce", r.cross_entropy),
        scalar_out("total.lovasz", r.lovasz),
        out("total.dlogits", &r.grad_logits),
    ]
}

const OPTIMIZER_STEPS: usize = 3;

fn adamw_outputs<T: Float>(fx: &Fixture) -> Outputs {
    let mut p = fx.get::<T>("param");
    let mut state = AdamState::new(p.len());
    let opt = AdamW::authors(2e-3);
    (0..OPTIMIZER_STEPS)
        .map(|i| {
            opt.step(&mut p, &fx.get::<T>(&format!("grad{i}")), &mut state)
                .unwrap();
            out(format!("adamw.after{i}"), &p)
        })
        .collect()
}

fn sgd_outputs<T: Float>(fx: &Fixture, name: &str, opt: Sgd) -> Outputs {
    let mut p = fx.get::<T>("param");
    let mut buffer = vec![];
    (0..OPTIMIZER_STEPS)
        .map(|i| {
            opt.step(&mut p, &fx.get::<T>(&format!("grad{i}")), &mut buffer)
                .unwrap();
            out(format!("{name}.after{i}"), &p)
        })
        .collect()
}

fn momentum_sgd() -> Sgd {
    Sgd {
        momentum: 0.9,
        weight_decay: 1e-4,
        ..Sgd::plain(0.1)
    }
}

fn torch_rows() -> Vec<TorchRow> {
    let conv = Fixture::open("conv");
    let mut rows: Vec<TorchRow> = ["k1s1b", "k1s2", "k3s1", "k3s2", "k3s1b"]
        .iter()
        .map(|case| {
            let (k, s, b) = conv_case(case);
            let op = format!("conv {k}x{k} stride {s}{}", if b { " + bias" } else { "" });
            torch_row(
                &op,
                &conv,
                conv_outputs::<f64>(&conv, case),
                conv_outputs::<f32>(&conv, case),
            )
        })
        .collect();
    macro_rules! row {
        ($op:expr, $file:expr, $f:ident) => {{
            let fx = Fixture::open($file);
            rows.push(torch_row($op, &fx, $f::<f64>(&fx), $f::<f32>(&fx)));
        }};
    }
    row!(
        "batchnorm (train, running stats)",
        "batchnorm",
        batchnorm_outputs
    );
    row!("leaky_relu", "pointwise", leaky_outputs);
    row!("residual add", "pointwise", add_outputs);
    row!("upsample (align_corners)", "fid", upsample_outputs);
    row!("concat", "fid", concat_outputs);
    row!("softmax", "softmax", softmax_outputs);
    row!("weighted CE (hardest 15 %)", "loss", ce_outputs);
    row!("lovasz-softmax", "loss", lovasz_outputs);
    row!("lovasz-softmax, ties (loss)", "loss", ties_outputs);
    row!("1.0 WCE + 3.0 lovasz", "loss", total_outputs);
    row!("adamw (3 steps)", "optim", adamw_outputs);
    let optim = Fixture::open("optim");
    rows.push(torch_row(
        "sgd (3 steps)",
        &optim,
        sgd_outputs::<f64>(&optim, "sgd", Sgd::plain(0.1)),
        sgd_outputs::<f32>(&optim, "sgd", Sgd::plain(0.1)),
    ));
    rows.push(torch_row(
        "sgd momentum + decay (3 steps)",
        &optim,
        sgd_outputs::<f64>(&optim, "sgd_momentum", momentum_sgd()),
        sgd_outputs::<f32>(&optim, "sgd_momentum", momentum_sgd()),
    ));
    rows
}

#[test]
fn every_op_matches_pytorch_autograd() {
    let rows = torch_rows();
    println!("\nmax relative error against PyTorch float64 autograd (tests/data/train)");
    println!("{:<34} {:>12} {:>12}", "op", "ours f64", "ours f32");
    for r in &rows {
        println!("{:<34} {:>12.3e} {:>12.3e}", r.op, r.f64_err, r.f32_err);
    }
    for r in &rows {
        assert!(
            r.f64_err <= TORCH_F64_TOLERANCE && r.f32_err <= TORCH_F32_TOLERANCE,
            "{}: f64 error {:.3e} (tolerance {TORCH_F64_TOLERANCE:e}), f32 error {:.3e} \
             (tolerance {TORCH_F32_TOLERANCE:e})",
            r.op,
            r.f64_err,
            r.f32_err
        );
    }
}

// ---- finite differences ---------------------------------------------------------------------------

fn random(rng: &mut Rng, n: usize, lo: f32, hi: f32) -> Vec<f64> {
    (0..n).map(|_| rng.uniform(lo, hi) as f64).collect()
}

/// Values kept away from zero (LeakyReLU's kink), either sign.
fn away_from_zero(rng: &mut Rng, n: usize) -> Vec<f64> {
    random(rng, n, 0.05, 1.0)
        .into_iter()
        .map(|v| if rng.next_f32() < 0.5 { -v } else { v })
        .collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The worst error of `analytic[i]` against the central differences of `f` in every value of
/// `inputs[i]`.
fn fd_error(inputs: &[Vec<f64>], f: impl Fn(&[Vec<f64>]) -> f64, analytic: &[Vec<f64>]) -> f64 {
    let mut worst = 0.0f64;
    for (t, grad) in analytic.iter().enumerate() {
        let mut probe = inputs.to_vec();
        let numeric: Vec<f64> = (0..inputs[t].len())
            .map(|i| {
                let v = inputs[t][i];
                probe[t][i] = v + FD_STEP;
                let up = f(&probe);
                probe[t][i] = v - FD_STEP;
                let down = f(&probe);
                probe[t][i] = v;
                (up - down) / (2.0 * FD_STEP)
            })
            .collect();
        worst = worst.max(rel_err(grad, &numeric));
    }
    worst
}

fn fd_conv(rng: &mut Rng, kernel: usize, stride: usize, bias: bool) -> f64 {
    let batch = 2;
    let shape = ConvShape {
        cin: 3,
        cout: 4,
        kernel,
        stride,
        in_h: 5,
        in_w: 7,
    };
    let mut inputs = vec![
        random(rng, batch * shape.input_len(), -1.0, 1.0),
        random(rng, shape.weight_len(), -1.0, 1.0),
    ];
    if bias {
        inputs.push(random(rng, shape.cout, -1.0, 1.0));
    }
    let g = random(rng, batch * shape.output_len(), -1.0, 1.0);
    let f = |v: &[Vec<f64>]| {
        dot(
            &conv2d_forward(&v[0], batch, &shape, &v[1], v.get(2).map(|b| b.as_slice())).unwrap(),
            &g,
        )
    };
    let grads = conv2d_backward(&inputs[0], batch, &shape, &inputs[1], &g).unwrap();
    let mut analytic = vec![grads.input, grads.weight];
    if bias {
        analytic.push(grads.bias);
    }
    fd_error(&inputs, f, &analytic)
}

fn fd_batchnorm(rng: &mut Rng) -> f64 {
    let d = Dims::new(2, 3, 4, 5);
    let inputs = vec![
        random(rng, d.len(), -2.0, 3.0),
        random(rng, 3, 0.5, 1.5),
        random(rng, 3, -0.5, 0.5),
    ];
    let g = random(rng, d.len(), -1.0, 1.0);
    let f = |v: &[Vec<f64>]| {
        dot(
            &batch_norm_train_forward(&v[0], d, &v[1], &v[2]).unwrap().0,
            &g,
        )
    };
    let (_, stats) = batch_norm_train_forward(&inputs[0], d, &inputs[1], &inputs[2]).unwrap();
    let grads = batch_norm_train_backward(&inputs[0], d, &inputs[1], &stats, &g).unwrap();
    fd_error(&inputs, f, &[grads.input, grads.gamma, grads.beta])
}

fn fd_leaky(rng: &mut Rng) -> f64 {
    let x = away_from_zero(rng, 120);
    let g = random(rng, 120, -1.0, 1.0);
    let f = |v: &[Vec<f64>]| dot(&leaky_relu_forward(&v[0]), &g);
    let dx = leaky_relu_backward(&leaky_relu_forward(&x), &g).unwrap();
    fd_error(&[x], f, &[dx])
}

fn fd_add(rng: &mut Rng) -> f64 {
    let inputs = vec![random(rng, 60, -1.0, 1.0), random(rng, 60, -1.0, 1.0)];
    let g = random(rng, 60, -1.0, 1.0);
    let f = |v: &[Vec<f64>]| dot(&residual_add_forward(&v[0], &v[1]).unwrap(), &g);
    let (da, db) = residual_add_backward(&g);
    fd_error(&inputs, f, &[da, db])
}

fn fd_upsample(rng: &mut Rng) -> f64 {
    [(3, 4, 5, 7), (1, 4, 3, 9), (4, 8, 16, 32)]
        .iter()
        .map(|&(h, w, oh, ow)| {
            let d = Dims::new(2, 2, h, w);
            let x = random(rng, d.len(), -1.0, 1.0);
            let g = random(rng, 2 * 2 * oh * ow, -1.0, 1.0);
            let f = |v: &[Vec<f64>]| dot(&upsample_forward(&v[0], d, oh, ow).unwrap(), &g);
            let dx = upsample_backward(&g, d, oh, ow).unwrap();
            fd_error(&[x], f, &[dx])
        })
        .fold(0.0, f64::max)
}

fn fd_concat(rng: &mut Rng) -> f64 {
    let (batch, plane, channels) = (2, 12, [2usize, 3, 1]);
    let inputs: Vec<Vec<f64>> = channels
        .iter()
        .map(|c| random(rng, batch * c * plane, -1.0, 1.0))
        .collect();
    let g = random(rng, batch * 6 * plane, -1.0, 1.0);
    let f = |v: &[Vec<f64>]| {
        let parts: Vec<(&[f64], usize)> = v.iter().map(|x| x.as_slice()).zip(channels).collect();
        dot(&concat_forward(&parts, batch, plane).unwrap(), &g)
    };
    fd_error(
        &inputs,
        f,
        &concat_backward(&g, &channels, batch, plane).unwrap(),
    )
}

fn fd_softmax(rng: &mut Rng) -> f64 {
    let d = Dims::new(2, 5, 3, 4);
    let z = random(rng, d.len(), -3.0, 3.0);
    let g = random(rng, d.len(), -1.0, 1.0);
    let f = |v: &[Vec<f64>]| dot(&softmax_forward(&v[0], d).unwrap(), &g);
    let dz = softmax_backward(&softmax_forward(&z, d).unwrap(), &g, d).unwrap();
    fd_error(&[z], f, &[dz])
}

/// Labels with some 0 and a mask of range / 100 with some empty (0) pixels.
fn labels_and_mask(rng: &mut Rng, d: Dims) -> (Vec<u32>, Vec<f64>) {
    let labels = (0..d.pixels())
        .map(|_| {
            if rng.next_f32() < 0.2 {
                0
            } else {
                (rng.next_f32() * d.channels as f32) as u32 % d.channels as u32
            }
        })
        .collect();
    let mask = (0..d.pixels())
        .map(|_| {
            let range = rng.uniform(1.0, 81.0) as f64;
            if rng.next_f32() < 0.15 {
                0.0
            } else {
                range / 100.0
            }
        })
        .collect();
    (labels, mask)
}

fn fd_cross_entropy(rng: &mut Rng) -> f64 {
    let d = Dims::new(2, 20, 6, 8);
    let (labels, mask) = labels_and_mask(rng, d);
    let logits = random(rng, d.len(), -4.0, 4.0);
    let w = authors_weights::<f64>();
    let ce = |v: &[Vec<f64>]| {
        weighted_cross_entropy(&v[0], &labels, &mask, d, &w, HARDEST_FRACTION).unwrap()
    };
    let grad = ce(std::slice::from_ref(&logits)).grad;
    fd_error(&[logits], |v| ce(v).loss, &[grad])
}

fn fd_lovasz(rng: &mut Rng) -> f64 {
    let d = Dims::new(2, 6, 5, 7);
    let (labels, _) = labels_and_mask(rng, d);
    let probs = softmax_forward(&random(rng, d.len(), -3.0, 3.0), d).unwrap();
    let lv = |v: &[Vec<f64>]| lovasz_softmax(&v[0], &labels, d).unwrap();
    let grad = lv(std::slice::from_ref(&probs)).grad;
    fd_error(&[probs], |v| lv(v).loss, &[grad])
}

fn fd_total_loss(rng: &mut Rng) -> f64 {
    let d = Dims::new(2, 20, 6, 8);
    let (labels, mask) = labels_and_mask(rng, d);
    let logits = random(rng, d.len(), -4.0, 4.0);
    let recipe = LossRecipe::authors();
    let loss = |v: &[Vec<f64>]| segmentation_loss(&v[0], &labels, &mask, d, &recipe).unwrap();
    let grad = loss(std::slice::from_ref(&logits)).grad_logits;
    fd_error(&[logits], |v| loss(v).total, &[grad])
}

#[test]
fn every_backward_matches_finite_differences() {
    let mut rng = Rng::new(31);
    let mut rows: Vec<(String, f64)> = vec![];
    for (k, s, b) in [
        (1, 1, true),
        (1, 2, false),
        (3, 1, false),
        (3, 2, false),
        (3, 2, true),
    ] {
        let op = format!("conv {k}x{k} stride {s}{}", if b { " + bias" } else { "" });
        rows.push((op, fd_conv(&mut rng, k, s, b)));
    }
    rows.push(("batchnorm (train)".into(), fd_batchnorm(&mut rng)));
    rows.push(("leaky_relu".into(), fd_leaky(&mut rng)));
    rows.push(("residual add".into(), fd_add(&mut rng)));
    rows.push(("upsample (align_corners)".into(), fd_upsample(&mut rng)));
    rows.push(("concat".into(), fd_concat(&mut rng)));
    rows.push(("softmax".into(), fd_softmax(&mut rng)));
    rows.push((
        "weighted CE (hardest 15 %)".into(),
        fd_cross_entropy(&mut rng),
    ));
    rows.push(("lovasz-softmax".into(), fd_lovasz(&mut rng)));
    rows.push(("1.0 WCE + 3.0 lovasz".into(), fd_total_loss(&mut rng)));
    println!(
        "\nmax relative error of the f64 backward against central differences (step {FD_STEP:e})"
    );
    println!("{:<34} {:>12}", "op", "error");
    for (op, e) in &rows {
        println!("{op:<34} {e:>12.3e}");
    }
    for (op, e) in &rows {
        assert!(
            *e <= FD_TOLERANCE,
            "{op}: {e:.3e} (tolerance {FD_TOLERANCE:e})"
        );
    }
}

// ---- properties ----------------------------------------------------------------------------------

/// Equal errors may be sorted in any order: permuting the pixels (probabilities and labels
/// together) leaves the Lovász loss unchanged, also with many ties.
#[test]
fn lovasz_loss_does_not_depend_on_the_order_of_ties() {
    let mut rng = Rng::new(7);
    let d = Dims::new(1, 4, 1, 60);
    let levels = [0.125, 0.25, 0.5, 0.75];
    let probs: Vec<f64> = (0..d.len())
        .map(|_| levels[(rng.next_f32() * 4.0) as usize % 4])
        .collect();
    let (labels, _) = labels_and_mask(&mut rng, d);
    let base = lovasz_softmax(&probs, &labels, d).unwrap().loss;
    for shift in [1, 7, 31] {
        let perm: Vec<usize> = (0..60).map(|q| (q * 13 + shift) % 60).collect();
        let labels_p: Vec<u32> = perm.iter().map(|&q| labels[q]).collect();
        let mut probs_p = vec![0.0; d.len()];
        for c in 0..4 {
            for (q, &src) in perm.iter().enumerate() {
                probs_p[c * 60 + q] = probs[c * 60 + src];
            }
        }
        let permuted = lovasz_softmax(&probs_p, &labels_p, d).unwrap().loss;
        assert!(
            (permuted - base).abs() <= 1e-14 * base.abs(),
            "{permuted} vs {base}"
        );
    }
}

/// Train mode refuses one value per channel, as PyTorch does.
#[test]
fn batchnorm_needs_more_than_one_value_per_channel() {
    let d = Dims::new(1, 2, 1, 1);
    let err = batch_norm_train_forward(&[1.0f64, 2.0], d, &[1.0; 2], &[0.0; 2]).unwrap_err();
    assert!(matches!(err, fidnet::Error::Training { .. }), "{err}");
}
