//! FIDNet (the authors' `ResNet_34_point` + `SemanticHead`, released shapes) written in burn and run
//! on burn-wgpu, timed per forward pass, for a side-by-side comparison with fidnet's own GPU executor
//! on the same Vulkan device. See README.md.
//!
//! The network follows `weights_tools/fidnet_torch.py` (and `Topology::released()` in
//! `src/model/random.rs`): 8 input channels; stem 1×1 convs 8 → 64 → 128 → 256 → 512, each + BN +
//! LeakyReLU(0.01); BasicBlocks [3, 4, 6, 3] of width 128 (3×3 convs, stride 2 in the first block of
//! layer2–4, a 1×1 conv + BN shortcut where the stride or width changes: layer1.0 (512 → 128) and
//! layer2–4.0 (stride 2)); FID: x_2, x_3, x_4 upsampled bilinearly with align_corners=True to the stem's
//! size and concatenated as [x, x_1, up(x_2), up(x_3), up(x_4)] (1024 channels); head 1×1 convs
//! 1024 → 512 → 128 (+ BN + LeakyReLU) then 1×1 → 20 logits; the labels are the argmax over the logits.
//!
//! BatchNorm: folded into the convs by default (every conv then has a bias, no BN op at run time), as
//! fidnet folds BN into its convs at load. `--bn` keeps BN as separate inference-mode layers instead.
//! Weights are random (He-uniform); the comparison is of speed, not of values.

#![recursion_limit = "256"]

use std::time::Instant;

use burn::backend::wgpu::{graphics::Vulkan, init_setup, RuntimeOptions, Wgpu, WgpuDevice};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Initializer, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

type Be = Wgpu<f32, i32>;

const SLOPE: f64 = 0.01;
const IN_CHANNELS: usize = 8;
const STEM: [usize; 4] = [64, 128, 256, 512];
const WIDTH: usize = 128;
const BLOCKS: [usize; 4] = [3, 4, 6, 3];
const HEAD: [usize; 2] = [512, 128];
const CLASSES: usize = 20;

/// A conv followed by an optional (unfolded) inference-mode BatchNorm.
#[derive(Module, Debug)]
struct ConvBn<B: Backend> {
    conv: Conv2d<B>,
    bn: Option<BatchNorm<B>>,
}

impl<B: Backend> ConvBn<B> {
    /// `bias`: whether the released conv has a bias (stem and head 1×1 convs). With folded BN every
    /// conv gets a bias (the folded BN shift); with `--bn` the released bias flags are kept.
    #[allow(clippy::too_many_arguments)]
    fn new(
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        bias: bool,
        with_bn: bool,
        fold: bool,
        dev: &B::Device,
    ) -> Self {
        let pad = k / 2;
        let conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(pad, pad))
            .with_bias(bias || (with_bn && fold))
            .with_initializer(Initializer::KaimingUniform {
                gain: std::f64::consts::SQRT_2,
                fan_out_only: false,
            })
            .init(dev);
        let bn = (with_bn && !fold).then(|| BatchNormConfig::new(cout).init(dev));
        ConvBn { conv, bn }
    }

    fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        let y = self.conv.forward(x);
        match &self.bn {
            Some(bn) => bn.forward(y),
            None => y,
        }
    }
}

#[derive(Module, Debug)]
struct BasicBlock<B: Backend> {
    conv1: ConvBn<B>,
    conv2: ConvBn<B>,
    downsample: Option<ConvBn<B>>,
}

impl<B: Backend> BasicBlock<B> {
    fn new(cin: usize, planes: usize, stride: usize, fold: bool, dev: &B::Device) -> Self {
        let downsample = (stride != 1 || cin != planes)
            .then(|| ConvBn::new(cin, planes, 1, stride, false, true, fold, dev));
        BasicBlock {
            conv1: ConvBn::new(cin, planes, 3, stride, false, true, fold, dev),
            conv2: ConvBn::new(planes, planes, 3, 1, false, true, fold, dev),
            downsample,
        }
    }

    fn forward(&self, x: Tensor<B, 4>) -> Tensor<B, 4> {
        let identity = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let out = leaky_relu(self.conv1.forward(x), SLOPE);
        let out = self.conv2.forward(out);
        leaky_relu(out + identity, SLOPE)
    }
}

#[derive(Module, Debug)]
struct FidNet<B: Backend> {
    stem: Vec<ConvBn<B>>,
    layers: Vec<Vec<BasicBlock<B>>>,
    head: Vec<ConvBn<B>>,
    output: ConvBn<B>,
}

impl<B: Backend> FidNet<B> {
    fn new(fold: bool, dev: &B::Device) -> Self {
        let mut c = IN_CHANNELS;
        let mut stem = vec![];
        for &o in &STEM {
            stem.push(ConvBn::new(c, o, 1, 1, true, true, fold, dev));
            c = o;
        }
        let mut layers = vec![];
        for (l, &n) in BLOCKS.iter().enumerate() {
            let mut blocks = vec![];
            for j in 0..n {
                let stride = if l > 0 && j == 0 { 2 } else { 1 };
                blocks.push(BasicBlock::new(c, WIDTH, stride, fold, dev));
                c = WIDTH;
            }
            layers.push(blocks);
        }
        let fid = STEM[3] + 4 * WIDTH;
        let head = vec![
            ConvBn::new(fid, HEAD[0], 1, 1, true, true, fold, dev),
            ConvBn::new(HEAD[0], HEAD[1], 1, 1, true, true, fold, dev),
        ];
        let output = ConvBn::new(HEAD[1], CLASSES, 1, 1, true, false, fold, dev);
        FidNet {
            stem,
            layers,
            head,
            output,
        }
    }

    /// [1, 8, H, W] → logits [1, 20, H, W].
    fn forward(&self, input: Tensor<B, 4>) -> Tensor<B, 4> {
        let mut x = input;
        for s in &self.stem {
            x = leaky_relu(s.forward(x), SLOPE);
        }
        let [_, _, h, w] = x.dims();
        let mut feats = vec![x.clone()];
        let mut y = x;
        for (l, blocks) in self.layers.iter().enumerate() {
            for b in blocks {
                y = b.forward(y);
            }
            if l == 0 {
                feats.push(y.clone());
            } else {
                // Bilinear with align_corners=True (burn's bilinear maps corners onto corners).
                let opts = InterpolateOptions::new(InterpolateMode::Bilinear);
                feats.push(interpolate(y.clone(), [h, w], opts));
            }
        }
        let mut z = Tensor::cat(feats, 1);
        for c in &self.head {
            z = leaky_relu(c.forward(z), SLOPE);
        }
        self.output.forward(z)
    }
}

struct Args {
    height: usize,
    width: usize,
    iters: usize,
    warmup: usize,
    json: Option<String>,
    bn: bool,
}

fn parse_args() -> Args {
    let mut a = Args {
        height: 64,
        width: 512,
        iters: 5,
        warmup: 3,
        json: None,
        bn: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || {
            it.next()
                .unwrap_or_else(|| usage(&format!("{flag} needs a value")))
        };
        let num = |s: String| {
            s.parse::<usize>()
                .unwrap_or_else(|_| usage(&format!("bad number {s}")))
        };
        match flag.as_str() {
            "--height" => a.height = num(val()),
            "--width" => a.width = num(val()),
            "--iters" => a.iters = num(val()),
            "--warmup" => a.warmup = num(val()),
            "--json" => a.json = Some(val()),
            "--bn" => a.bn = true,
            "-h" | "--help" => usage(""),
            other => usage(&format!("unknown argument {other}")),
        }
    }
    if a.iters == 0 || a.height < 8 || a.width < 8 {
        usage("need --iters ≥ 1 and a size of at least 8×8");
    }
    a
}

fn usage(msg: &str) -> ! {
    if !msg.is_empty() {
        eprintln!("error: {msg}");
    }
    eprintln!(
        "usage: burn_fidnet --height H --width W --iters N --warmup W [--json PATH] [--bn]\n  \
         --bn  keep BatchNorm as separate inference-mode layers (default: folded into the convs)"
    );
    std::process::exit(if msg.is_empty() { 0 } else { 2 });
}

fn json_str(s: &str) -> String {
    let mut o = String::from("\"");
    for ch in s.chars() {
        match ch {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            c if (c as u32) < 0x20 => o.push_str(&format!("\\u{:04x}", c as u32)),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

/// Deterministic input in [-1, 1) (xorshift), so every run sees the same data.
fn input_data(n: usize) -> Vec<f32> {
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    (0..n)
        .map(|_| {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            let v = s.wrapping_mul(0x2545_F491_4F6C_DD1D);
            ((v >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn main() {
    let a = parse_args();
    // Vulkan explicitly (also burn's default on Linux); the default device = wgpu's high-performance
    // adapter, which under lavapipe is the only one, llvmpipe.
    let device = WgpuDevice::DefaultDevice;
    let setup = init_setup::<Vulkan>(&device, RuntimeOptions::default());
    let info = setup.adapter.get_info();
    let adapter = format!(
        "{} ({:?}, {:?}, driver {} {})",
        info.name, info.device_type, info.backend, info.driver, info.driver_info
    );
    println!("adapter    {adapter}");
    println!("backend    {}", <Be as Backend>::name(&device));

    let fold = !a.bn;
    let model = FidNet::<Be>::new(fold, &device);
    println!(
        "model      FIDNet released shapes, {} parameters (BN {}), f32, {}x{} input of {} channels",
        Module::<Be>::num_params(&model),
        if fold {
            "folded into the convs"
        } else {
            "unfolded, inference mode"
        },
        a.height,
        a.width,
        IN_CHANNELS
    );

    let (h, w) = (a.height, a.width);
    let host = input_data(IN_CHANNELS * h * w);
    // One frame: upload the input, forward, argmax over the 20 logits, read the labels back (a sync).
    let frame = |check: bool| -> Vec<i64> {
        let x = Tensor::<Be, 4>::from_data(
            TensorData::new(host.clone(), [1, IN_CHANNELS, h, w]),
            &device,
        );
        let logits = model.forward(x);
        assert_eq!(logits.dims(), [1, CLASSES, h, w]);
        if check {
            let v: Vec<f32> = logits.clone().into_data().iter::<f32>().collect();
            let finite = v.iter().all(|x| x.is_finite());
            let mean_abs = v.iter().map(|x| x.abs() as f64).sum::<f64>() / v.len() as f64;
            println!("logits     [1, {CLASSES}, {h}, {w}], all finite: {finite}, mean |logit| {mean_abs:.3e}");
        }
        let labels = logits.argmax(1);
        labels.into_data().iter::<i64>().collect()
    };

    for i in 0..a.warmup {
        let t = Instant::now();
        let labels = frame(i == 0);
        println!(
            "warm-up {i}  {:.1} ms ({} labels)",
            t.elapsed().as_secs_f64() * 1e3,
            labels.len()
        );
    }
    let mut times = vec![];
    for i in 0..a.iters {
        let t = Instant::now();
        let labels = frame(false);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        assert_eq!(labels.len(), h * w);
        println!("iter {i}     {ms:.1} ms");
        times.push(ms);
    }
    let mut sorted = times.clone();
    sorted.sort_by(|x, y| x.partial_cmp(y).unwrap());
    let n = sorted.len();
    let median = if n % 2 == 1 {
        sorted[n / 2]
    } else {
        (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
    };
    let min = sorted[0];
    println!("frame      median {median:.1} ms, min {min:.1} ms over {n} iterations");

    if let Some(path) = &a.json {
        let list = times
            .iter()
            .map(|t| format!("{t:.3}"))
            .collect::<Vec<_>>()
            .join(", ");
        let json = format!(
            "{{\n  \"tool\": \"burn_fidnet\",\n  \"burn_version\": \"0.20.1\",\n  \"backend\": {},\n  \
             \"adapter\": {},\n  \"precision\": \"f32\",\n  \"batchnorm\": {},\n  \"height\": {h},\n  \
             \"width\": {w},\n  \"iters\": {},\n  \"warmup\": {},\n  \"median_ms\": {median:.3},\n  \
             \"min_ms\": {min:.3},\n  \"times_ms\": [{list}],\n  \"timed\": {}\n}}\n",
            json_str(&<Be as Backend>::name(&device)),
            json_str(&adapter),
            json_str(if fold { "folded" } else { "unfolded" }),
            a.iters,
            a.warmup,
            json_str("upload 8xHxW input + forward + argmax + read back the HxW labels, per frame"),
        );
        std::fs::write(path, json).expect("write --json");
        println!("wrote      {path}");
    }
}
