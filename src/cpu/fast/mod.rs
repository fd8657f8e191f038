//! The fast CPU executor: the same [`Network`] walk as the reference, on NHWC tensors with channels
//! padded to whole cache lines, with
//! - Winograd F(4×4, 3×3) for every 3×3 stride-1 layer (weights transformed once at load, transforms
//!   vectorised over 16 channels, bias/residual/LeakyReLU fused into the output transform);
//! - chains of 1×1 layers run tile by tile through an AVX-512 GEMM microkernel with the epilogue fused
//!   (the stem's four layers and the head's three never write their intermediates to memory; the head
//!   reads its five inputs as K segments and upsampled coarse partials, never concatenating them);
//! - stride-2 layers as GEMMs over im2col tiles;
//! - rayon over pixel tiles or Winograd tile runs, per-thread scratch, and a buffer pool that recycles
//!   tensor memory across layers and frames.
//! - optionally ([`FastOptions::bf16`], only when asked for) every GEMM in bf16 with f32 sums on AMX
//!   or AVX512-BF16 ([`bf16`]), the layers reading the raw input staying f32.
//!
//! The reference ([`crate::cpu::forward()`]) stays the plain direct convolution everything is compared
//! against.

pub mod bf16;
pub mod epilogue;
pub mod gemm;
pub mod layers;
pub mod memory;
pub mod simd;
pub mod tensor;
pub mod tune;
pub mod winograd;

use std::time::Instant;

use rayon::prelude::*;

use crate::cpu::conv::{argmax_channels, LEAKY_SLOPE};
use crate::cpu::{CpuForward, FeatureMap};
use crate::error::{Error, Result};
use crate::model::{Activation, Model, Network, TensorId, INPUT};
use crate::stages::projection::InputTensor;
use bf16::Bf16Kernel;
use layers::{cs_of, pack_1x1, padded_bias, Chain, Link, Strided, Wino, WinoKind};
use tensor::{from_planar, Pool, Tensor};

/// Choices of the fast executor (the defaults are the measured best on the released shapes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FastOptions {
    /// Winograd variant for 3×3 stride-1 layers; `None` runs them as im2col GEMMs.
    pub winograd: Option<WinoKind>,
    /// Winograd tiles per task.
    pub wino_tiles: usize,
    /// Run every GEMM in bf16 (f32 sums) with this kernel; `None` keeps f32. Preparing fails when
    /// the CPU lacks the kernel.
    pub bf16: Option<Bf16Kernel>,
}

impl Default for FastOptions {
    fn default() -> Self {
        FastOptions {
            winograd: Some(WinoKind::F4),
            wino_tiles: 48,
            bf16: None,
        }
    }
}

/// One step of the plan.
#[derive(Debug)]
enum Step {
    Chain(Chain),
    Strided(Strided),
    Wino(Wino),
}

/// Time and work of one step of a profiled forward pass.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerStat {
    /// Layer name(s) (`a+b+c` for a fused chain).
    pub name: String,
    /// Algorithm: `gemm-chain`, `im2col-gemm`, `winograd-F4` …
    pub algo: String,
    /// Milliseconds.
    pub ms: f64,
    /// Multiply-accumulates of the direct convolution.
    pub direct_macs: u64,
    /// Multiply-accumulates the kernels actually execute (GEMMs, channel padding included;
    /// transforms and upsampling not counted).
    pub done_macs: u64,
}

/// A model prepared for the fast executor: weights packed / transformed once.
#[derive(Debug)]
pub struct FastCpuNetwork {
    net: Network,
    steps: Vec<Step>,
    cs: Vec<usize>,
    pool: Pool,
    options: FastOptions,
    /// Layers that run a tuned choice ([`tune::CpuTuning`]) instead of the options' default.
    tuned: usize,
}

fn leaky(a: Activation) -> Option<f32> {
    (a == Activation::LeakyRelu).then_some(LEAKY_SLOPE)
}

/// `options` with layer `i`'s tuned Winograd choice, if `tuning` holds one.
fn tuned_options(
    options: FastOptions,
    tuning: Option<&tune::CpuTuning>,
    model: &Model,
    i: usize,
) -> FastOptions {
    match tuning.and_then(|t| t.choose(model, i)) {
        Some(c) => FastOptions {
            winograd: Some(c.kind),
            wino_tiles: c.tiles,
            ..options
        },
        None => options,
    }
}

/// Output-to-input size ratio of every tensor, structurally (the same for any input size).
fn scales(net: &Network) -> Vec<usize> {
    let mut s = vec![1usize; net.tensors.len()];
    for c in &net.convs {
        s[c.output] = s[c.inputs[0]] * c.stride;
    }
    s
}

impl FastCpuNetwork {
    /// Prepares `model` with the default options.
    pub fn new(model: &Model) -> Result<FastCpuNetwork> {
        Self::with_options(model, FastOptions::default())
    }

    /// Prepares `model`: plans the steps and packs every weight.
    pub fn with_options(model: &Model, options: FastOptions) -> Result<FastCpuNetwork> {
        Self::with_tuning(model, options, None)
    }

    /// As [`Self::with_options`], each 3×3 stride-1 layer with the choice `tuning` holds for its
    /// shape (the options' Winograd where it holds none).
    pub fn with_tuning(
        model: &Model,
        options: FastOptions,
        tuning: Option<&tune::CpuTuning>,
    ) -> Result<FastCpuNetwork> {
        simd::requested()?;
        if let Some(k) = options.bf16 {
            require(k)?;
        }
        let net = &model.net;
        let cs = tensor_cs(net);
        let scale = scales(net);
        let mut readers = vec![0usize; net.tensors.len()];
        for c in &net.convs {
            for &t in c.inputs.iter().chain(c.residual.iter()) {
                readers[t] += 1;
            }
        }
        let is_stage = |t: TensorId| net.stages.iter().any(|s| s.tensor == t);
        // Group the layers into steps (a 1×1 layer joins the previous one's chain when it alone
        // reads that output), then pack every step's weights in parallel.
        let mut groups: Vec<Vec<usize>> = vec![];
        for (i, c) in net.convs.iter().enumerate() {
            let pointwise = c.kernel == 1 && c.stride == 1;
            if !pointwise && c.inputs.len() != 1 {
                return Err(Error::InvalidSetting(format!(
                    "the fast CPU executor concatenates inputs only for 1×1 layers; '{}' is {}×{} with {} inputs",
                    c.name, c.kernel, c.kernel, c.inputs.len()
                )));
            }
            let coarse = c.inputs.iter().any(|&t| scale[t] != scale[c.output]);
            if coarse && c.residual.is_some() {
                return Err(Error::InvalidSetting(format!(
                    "the fast CPU executor has no residual for layers with coarser inputs ('{}')",
                    c.name
                )));
            }
            let joins = pointwise
                && i > 0
                && groups.last().is_some_and(|g| {
                    let a = &net.convs[i - 1];
                    a.kernel == 1
                        && a.stride == 1
                        && g.last() == Some(&(i - 1))
                        && c.inputs == [a.output]
                        && readers[a.output] == 1
                        && !is_stage(a.output)
                });
            match groups.last_mut() {
                Some(g) if joins => g.push(i),
                _ => groups.push(vec![i]),
            }
        }
        let mut steps: Vec<Step> = groups
            .par_iter()
            .map(|g| {
                let c = &net.convs[g[0]];
                if c.kernel == 1 && c.stride == 1 {
                    let links = g
                        .iter()
                        .map(|&i| Self::link(model, i, &cs, &scale))
                        .collect();
                    Step::Chain(Chain { links })
                } else {
                    Self::spatial(
                        model,
                        g[0],
                        &cs,
                        tuned_options(options, tuning, model, g[0]),
                    )
                }
            })
            .collect();
        let tuned = (0..net.convs.len())
            .filter(|&i| tuning.is_some_and(|t| t.choose(model, i).is_some()))
            .count();
        if let Some(k) = options.bf16 {
            steps.par_iter_mut().for_each(|s| to_bf16(s, k));
        }
        Ok(FastCpuNetwork {
            net: net.clone(),
            steps,
            cs,
            pool: Pool::default(),
            options,
            tuned,
        })
    }

    /// How many layers run a tuned choice.
    pub fn tuned_layers(&self) -> usize {
        self.tuned
    }

    /// A 1×1 stride-1 layer: its inputs split into same-resolution K segments and coarse partials.
    fn link(model: &Model, i: usize, cs: &[usize], scale: &[usize]) -> Link {
        let (c, p) = (&model.net.convs[i], &model.params[i]);
        let (mut sources, mut coarse, mut k0) = (vec![], vec![], 0);
        for &t in &c.inputs {
            let ch = model.net.tensors[t].channels;
            let b = pack_1x1(&p.weight, c.cout, c.cin, k0, ch, cs[t]);
            if scale[t] == scale[c.output] {
                sources.push((t, b));
            } else {
                coarse.push((t, b));
            }
            k0 += ch;
        }
        Link {
            conv: i,
            sources,
            coarse,
            bias: padded_bias(&p.bias, cs[c.output]),
            channels: c.cout,
            cs_out: cs[c.output],
            residual: c.residual,
            leaky: leaky(c.activation),
        }
    }

    /// A layer with a spatial kernel or a stride: Winograd when it is 3×3 stride 1, else im2col.
    fn spatial(model: &Model, i: usize, cs: &[usize], o: FastOptions) -> Step {
        let (c, p) = (&model.net.convs[i], &model.params[i]);
        let src = c.inputs[0];
        let bias = padded_bias(&p.bias, cs[c.output]);
        match o.winograd {
            Some(kind) if c.kernel == 3 && c.stride == 1 => Step::Wino(Wino {
                conv: i,
                src,
                kind,
                u: Wino::pack(kind, &p.weight, c.cout, c.cin, cs[src]),
                bias,
                channels: c.cout,
                residual: c.residual,
                leaky: leaky(c.activation),
                tiles: o.wino_tiles.max(1),
            }),
            _ => Step::Strided(Strided {
                conv: i,
                src,
                kernel: c.kernel,
                stride: c.stride,
                w: Strided::pack(&p.weight, c.cout, c.cin, c.kernel, cs[src]),
                bias,
                channels: c.cout,
                residual: c.residual,
                leaky: leaky(c.activation),
            }),
        }
    }

    /// The options it was prepared with.
    pub fn options(&self) -> FastOptions {
        self.options
    }

    /// Layer indices a step covers.
    fn convs_of(step: &Step) -> Vec<usize> {
        match step {
            Step::Chain(ch) => ch.links.iter().map(|l| l.conv).collect(),
            Step::Strided(s) => vec![s.conv],
            Step::Wino(w) => vec![w.conv],
        }
    }

    /// Tensors a step reads.
    fn reads(&self, step: &Step) -> Vec<TensorId> {
        let convs = Self::convs_of(step);
        let first = &self.net.convs[convs[0]];
        let mut r = first.inputs.clone();
        r.extend(convs.iter().filter_map(|&i| self.net.convs[i].residual));
        r
    }

    /// Runs one step; `residual_buffer` is the step's residual, taken out of `values` because it
    /// dies here, for the output to be written over (see [`Self::dying_residual`]).
    fn run_step(
        &self,
        step: &Step,
        values: &layers::Values,
        shapes: &[(usize, usize)],
        residual_buffer: Option<Tensor>,
    ) -> Tensor {
        match step {
            Step::Chain(c) => c.run(values, &self.pool),
            Step::Strided(s) => {
                let (oh, ow) = shapes[self.net.convs[s.conv].output];
                s.run(values, oh, ow, &self.pool)
            }
            Step::Wino(w) => w.run(values, &self.pool, residual_buffer),
        }
    }

    /// The residual of step `si` when this is its last use: the output transform reads each residual
    /// pixel just before it writes the same pixel in the same task, so the output can take the
    /// residual's buffer. Every residual block then needs two tensors instead of three (at 64×2048,
    /// 64 MiB fewer pages to fault in layer1, 16 MiB in layer2).
    fn dying_residual(&self, step: &Step, si: usize, last_use: &[usize]) -> Option<TensorId> {
        match step {
            Step::Wino(w) => w.residual.filter(|&r| last_use[r] == si && r != w.src),
            _ => None,
        }
    }

    /// Runs the network on `input`; with `keep_stages` the stage outputs are returned too.
    pub fn forward(&self, input: &InputTensor, keep_stages: bool) -> Result<CpuForward> {
        Ok(self.forward_profiled(input, keep_stages)?.0)
    }

    /// [`forward`](Self::forward), also returning the time and work of every step.
    pub fn forward_profiled(
        &self,
        input: &InputTensor,
        keep_stages: bool,
    ) -> Result<(CpuForward, Vec<LayerStat>)> {
        let net = &self.net;
        if input.channels != net.in_channels {
            return Err(Error::InvalidSetting(format!(
                "the model takes {} input channels, the input tensor has {}",
                net.in_channels, input.channels
            )));
        }
        let shapes = net.shapes(input.height, input.width);
        let mut last_use = vec![usize::MAX; net.tensors.len()];
        for (si, step) in self.steps.iter().enumerate() {
            for t in self.reads(step) {
                last_use[t] = si;
            }
        }
        let mut values: Vec<Option<Tensor>> = (0..net.tensors.len()).map(|_| None).collect();
        let (c, h, w) = (input.channels, input.height, input.width);
        values[INPUT] = Some(from_planar(
            &input.data,
            c,
            h,
            w,
            self.cs[INPUT],
            &self.pool,
        ));
        let (mut stages, mut times, mut stats) = (vec![], Vec::<(String, f64)>::new(), vec![]);
        for (si, step) in self.steps.iter().enumerate() {
            let t0 = Instant::now();
            let convs = Self::convs_of(step);
            let out_t = net.convs[*convs.last().expect("a step has a layer")].output;
            let residual_buffer = self
                .dying_residual(step, si, &last_use)
                .and_then(|r| values[r].take());
            let out = self.run_step(step, &values, &shapes, residual_buffer);
            if keep_stages {
                if let Some(s) = net.stages.iter().find(|s| s.tensor == out_t) {
                    stages.push((s.name.clone(), out.to_planar()));
                }
            }
            values[out_t] = Some(out);
            for t in self.reads(step) {
                if last_use[t] == si {
                    if let Some(v) = values[t].take() {
                        self.pool.give(v);
                    }
                }
            }
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            let stage = crate::model::stage_of(&net.convs[convs[0]].name);
            match times.last_mut() {
                Some(e) if e.0 == stage => e.1 += ms,
                _ => times.push((stage, ms)),
            }
            stats.push(self.stat(step, &shapes, ms));
        }
        let t = Instant::now();
        let lt = net.logits();
        let logits = values[lt].take().expect("logits computed");
        let fm: FeatureMap = logits.to_planar();
        self.pool.give(logits);
        for v in values.into_iter().flatten() {
            self.pool.give(v);
        }
        let labels = argmax_channels(&fm.data, net.classes, fm.height * fm.width);
        times.push(("argmax".to_string(), t.elapsed().as_secs_f64() * 1e3));
        let fwd = CpuForward {
            stages,
            logits: fm,
            labels,
            times,
        };
        Ok((fwd, stats))
    }

    /// Names, algorithm and multiply counts of a step at the given tensor sizes.
    fn stat(&self, step: &Step, shapes: &[(usize, usize)], ms: f64) -> LayerStat {
        let net = &self.net;
        let convs = Self::convs_of(step);
        let px = |t: TensorId| (shapes[t].0 * shapes[t].1) as u64;
        let direct_macs = convs
            .iter()
            .map(|&i| {
                let c = &net.convs[i];
                px(c.output) * (c.cout * c.cin * c.kernel * c.kernel) as u64
            })
            .sum();
        let (algo, done_macs) = match step {
            Step::Chain(ch) => {
                let done = ch
                    .links
                    .iter()
                    .map(|l| {
                        let out = px(net.convs[l.conv].output);
                        let same: u64 = l
                            .sources
                            .iter()
                            .map(|(_, b)| out * (b.k * b.n) as u64)
                            .sum();
                        let coarse: u64 = l
                            .coarse
                            .iter()
                            .map(|(t, b)| px(*t) * (b.k * b.n) as u64)
                            .sum();
                        same + coarse
                    })
                    .sum();
                ("gemm-chain".to_string(), done)
            }
            Step::Strided(s) => {
                let out = px(net.convs[s.conv].output);
                ("im2col-gemm".to_string(), out * (s.w.k * s.w.n) as u64)
            }
            Step::Wino(w) => {
                let (m, n) = w.kind.sides();
                let (h, wd) = shapes[net.convs[w.conv].output];
                let tiles = (h.div_ceil(m) * wd.div_ceil(m)) as u64;
                let b = &w.u[0];
                (
                    format!("winograd-{:?}", w.kind),
                    tiles * (n * n * b.k * b.n) as u64,
                )
            }
        };
        let name = convs
            .iter()
            .map(|&i| net.convs[i].name.as_str())
            .collect::<Vec<_>>()
            .join("+");
        LayerStat {
            name,
            algo,
            ms,
            direct_macs,
            done_macs,
        }
    }

    /// Bytes of packed and transformed weights.
    pub fn weight_bytes(&self) -> usize {
        self.steps
            .iter()
            .map(|s| match s {
                Step::Chain(c) => c
                    .links
                    .iter()
                    .flat_map(|l| l.sources.iter().chain(&l.coarse))
                    .map(|(_, b)| b.bytes())
                    .sum(),
                Step::Strided(s) => s.w.bytes(),
                Step::Wino(w) => w.u.iter().map(|b| b.bytes()).sum(),
            })
            .sum()
    }
}

/// The error for a bf16 kernel this CPU cannot run (or cannot under a narrower forced path).
fn require(k: Bf16Kernel) -> Result<()> {
    match k.available() {
        true => Ok(()),
        false => Err(bf16_missing(k.name())),
    }
}

/// The error for bf16 asked of a CPU without `feature`, naming a narrower forced path if one is in
/// force (the bf16 kernels are AVX-512 code).
pub fn bf16_missing(feature: &str) -> Error {
    let level = simd::level();
    let needed_for = match level {
        simd::Level::Avx512 => "the bf16 CPU precision".into(),
        _ => format!(
            "the bf16 CPU precision, whose kernels are AVX-512 code: the {} path is in force ({})",
            level.name(),
            simd::PATH_VAR
        ),
    };
    Error::MissingFeature {
        adapter: "this CPU".into(),
        feature: feature.into(),
        needed_for,
    }
}

/// Converts the weights of a step to bf16 panels for `k`, except those applied to the network's
/// input: its raw ranges and coordinates lose the most to bf16's 8 bits, and the first layer is a
/// negligible share of the work.
fn to_bf16(step: &mut Step, k: Bf16Kernel) {
    let packed: Vec<&mut gemm::PackedB> = match step {
        Step::Chain(c) => c
            .links
            .iter_mut()
            .flat_map(|l| l.sources.iter_mut().chain(l.coarse.iter_mut()))
            .filter(|(t, _)| *t != INPUT)
            .map(|(_, b)| b)
            .collect(),
        Step::Strided(s) if s.src != INPUT => vec![&mut s.w],
        Step::Wino(w) if w.src != INPUT => w.u.iter_mut().collect(),
        Step::Strided(_) | Step::Wino(_) => vec![],
    };
    for b in packed {
        b.to_bf16(k);
    }
}

/// Floats per pixel of every tensor: conv outputs padded to whole GEMM panels, the input to 16.
fn tensor_cs(net: &Network) -> Vec<usize> {
    let mut cs: Vec<usize> = net.tensors.iter().map(|t| cs_of(t.channels)).collect();
    cs[INPUT] = net.in_channels.div_ceil(16) * 16;
    cs
}

/// One layer of a model prepared alone with the fast kernels — what the tests compare with the
/// reference layer by layer, and what the kernel benches time.
#[derive(Debug)]
pub struct SingleLayer {
    net: FastCpuNetwork,
    step: Step,
    conv: usize,
}

impl SingleLayer {
    /// Prepares layer `i` of `model` (its weights only).
    pub fn new(model: &Model, i: usize, options: FastOptions) -> Result<SingleLayer> {
        simd::requested()?;
        let net = &model.net;
        let cs = tensor_cs(net);
        let c = &net.convs[i];
        let mut step = if c.kernel == 1 && c.stride == 1 {
            Step::Chain(Chain {
                links: vec![FastCpuNetwork::link(model, i, &cs, &scales(net))],
            })
        } else {
            FastCpuNetwork::spatial(model, i, &cs, options)
        };
        if let Some(k) = options.bf16 {
            require(k)?;
            to_bf16(&mut step, k);
        }
        let shell = FastCpuNetwork {
            net: net.clone(),
            steps: vec![],
            cs,
            pool: Pool::default(),
            options,
            tuned: 0,
        };
        Ok(SingleLayer {
            net: shell,
            step,
            conv: i,
        })
    }

    /// Runs it on planar inputs (one per `Conv::inputs`, coarse ones at their own size) and an
    /// optional residual.
    pub fn run(&self, inputs: &[&FeatureMap], residual: Option<&FeatureMap>) -> FeatureMap {
        let p = &self.net;
        let (values, shapes) = self.values(inputs, residual);
        let out = p.run_step(&self.step, &values, &shapes, None);
        for v in values.into_iter().flatten() {
            p.pool.give(v);
        }
        let fm = out.to_planar();
        p.pool.give(out);
        fm
    }

    /// Best time of `reps` runs of the layer alone on these inputs, read from `clock` (any unit):
    /// the conversions from and to planar layout that [`Self::run`] adds are outside the clock.
    pub fn time(
        &self,
        inputs: &[&FeatureMap],
        residual: Option<&FeatureMap>,
        reps: usize,
        clock: impl Fn() -> f64,
    ) -> f64 {
        let p = &self.net;
        let (values, shapes) = self.values(inputs, residual);
        let mut best = f64::INFINITY;
        for _ in 0..reps.max(1) {
            let t = clock();
            let out = p.run_step(&self.step, &values, &shapes, None);
            best = best.min(clock() - t);
            p.pool.give(out);
        }
        for v in values.into_iter().flatten() {
            p.pool.give(v);
        }
        best
    }

    /// The inputs in the executor's layout, by tensor id, and the shapes the step sees.
    fn values(
        &self,
        inputs: &[&FeatureMap],
        residual: Option<&FeatureMap>,
    ) -> (Vec<Option<Tensor>>, Vec<(usize, usize)>) {
        let p = &self.net;
        let c = &p.net.convs[self.conv];
        let mut values: Vec<Option<Tensor>> = (0..p.net.tensors.len()).map(|_| None).collect();
        let planar = |f: &FeatureMap, t: TensorId| {
            from_planar(&f.data, f.channels, f.height, f.width, p.cs[t], &p.pool)
        };
        for (&t, f) in c.inputs.iter().zip(inputs) {
            values[t] = Some(planar(f, t));
        }
        if let (Some(r), Some(f)) = (c.residual, residual) {
            values[r] = Some(planar(f, r));
        }
        let (h, w) = (inputs[0].height, inputs[0].width);
        let k = crate::cpu::conv::conv_out_size;
        let shape = (k(h, c.kernel, c.stride), k(w, c.kernel, c.stride));
        (values, vec![shape; p.net.tensors.len()])
    }
}

/// [`SingleLayer`] prepared and run once.
pub fn run_conv(
    model: &Model,
    i: usize,
    inputs: &[&FeatureMap],
    residual: Option<&FeatureMap>,
    options: FastOptions,
) -> Result<FeatureMap> {
    Ok(SingleLayer::new(model, i, options)?.run(inputs, residual))
}
