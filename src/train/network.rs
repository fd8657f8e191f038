//! The whole network in train mode: a forward that keeps what the backward needs (a [`Tape`]) and
//! the backward through it, walking [`Network::convs`] as the CPU reference forward does (coarser
//! inputs upsampled to the layer's resolution and concatenated, convolution, BatchNorm with the
//! batch's statistics, residual add, LeakyReLU), in reverse for the gradients.

use crate::error::{Error, Result};
use crate::model::{Activation, Conv, Network, INPUT};
use crate::train::batchnorm::{update_running_stats, BatchStats};
use crate::train::dims::{check_len, Dims};
use crate::train::fast::ops::Ops;
use crate::train::fast::Kernels;
use crate::train::fid::{concat_backward, concat_forward};
use crate::train::float::Float;
use crate::train::loss::{segmentation_loss, LossRecipe, SegmentationLoss};
use crate::train::params::{LayerGrads, LayerParams};

/// What the forward keeps of one layer.
#[derive(Clone, Debug)]
struct LayerTape<T> {
    /// The convolution's input when it is a concatenation (a single input is in the tape's values).
    concat: Option<Vec<T>>,
    /// The convolution's output before its BatchNorm (layers with one).
    pre_norm: Option<Vec<T>>,
    /// The BatchNorm's batch statistics.
    stats: Option<BatchStats<T>>,
}

/// A train-mode forward pass with what its backward needs: every tensor's value and, per layer,
/// the concatenated input, the pre-BatchNorm output and the batch statistics; and the steps it
/// runs on (the [`Kernels`] its forward was asked for, which its backward uses too).
#[derive(Clone, Debug)]
pub struct Tape<T> {
    batch: usize,
    shapes: Vec<(usize, usize)>,
    values: Vec<Vec<T>>,
    layers: Vec<LayerTape<T>>,
    ops: Ops,
}

impl<T: Float> Tape<T> {
    /// The logits, `[B][classes][H][W]`.
    pub fn logits<'a>(&'a self, net: &Network) -> &'a [T] {
        &self.values[net.logits()]
    }

    /// The shape of tensor `t` of the batch.
    pub fn dims(&self, net: &Network, t: usize) -> Dims {
        let (h, w) = self.shapes[t];
        Dims::new(self.batch, net.tensors[t].channels, h, w)
    }

    /// The batch statistics of layer `i`'s BatchNorm, if it has one.
    pub fn batch_stats(&self, i: usize) -> Option<&BatchStats<T>> {
        self.layers[i].stats.as_ref()
    }

    /// The kernels its steps run on.
    pub fn kernels(&self) -> Kernels {
        self.ops.kernels
    }

    /// Seconds per kind of step so far (its forward, and each backward through it).
    pub fn op_times(&self) -> Vec<(&'static str, f64)> {
        self.ops.times.summary()
    }
}

/// The gradients of one batch: every layer's trainable tensors and the input.
#[derive(Clone, Debug, PartialEq)]
pub struct NetworkGrads<T> {
    /// One per [`Network::convs`] entry.
    pub layers: Vec<LayerGrads<T>>,
    /// Of the input tensor.
    pub input: Vec<T>,
}

fn check_params<T>(net: &Network, params: &[LayerParams<T>]) -> Result<()> {
    if params.len() == net.convs.len() {
        return Ok(());
    }
    Err(Error::ShapeMismatch {
        what: "network parameters".into(),
        expected: format!("{} layers", net.convs.len()),
        found: format!("{} layers", params.len()),
    })
}

/// The layer's input: its one input, or its inputs upsampled to its resolution and concatenated.
fn gather_input<T: Float>(
    c: &Conv,
    tape: &Tape<T>,
    net: &Network,
    out: (usize, usize),
) -> Result<Option<Vec<T>>> {
    if c.inputs.len() == 1 {
        return Ok(None);
    }
    let mut parts = Vec::with_capacity(c.inputs.len());
    for &t in &c.inputs {
        let d = tape.dims(net, t);
        let v = if (d.height, d.width) == out {
            None
        } else {
            Some(tape.ops.upsample(&tape.values[t], d, out)?)
        };
        parts.push((v, t, d.channels));
    }
    let refs: Vec<(&[T], usize)> = parts
        .iter()
        .map(|(v, t, ch)| (v.as_deref().unwrap_or(&tape.values[*t]), *ch))
        .collect();
    let concat = tape.ops.times.time("concat", || {
        concat_forward(&refs, tape.batch, out.0 * out.1)
    })?;
    Ok(Some(concat))
}

/// One layer's forward; pushes its value and its tape entry.
fn layer_forward<T: Float>(
    c: &Conv,
    p: &LayerParams<T>,
    tape: &mut Tape<T>,
    net: &Network,
) -> Result<()> {
    let (ih, iw) = tape.shapes[c.inputs[0]];
    let concat = gather_input(c, tape, net, tape.shapes[c.output])?;
    let x = concat.as_deref().unwrap_or(&tape.values[c.inputs[0]]);
    let ops = &tape.ops;
    let z = ops.conv_forward(
        x,
        tape.batch,
        &c.shape(c.cin, ih, iw),
        &p.weight,
        p.bias.as_deref(),
    )?;
    let out_dims = tape.dims(net, c.output);
    let (mut a, pre_norm, stats) = match &p.bn {
        None => (z, None, None),
        Some(bn) => {
            let (a, stats) = ops.batch_norm_forward(&z, out_dims, &bn.gamma, &bn.beta)?;
            (a, Some(z), Some(stats))
        }
    };
    if let Some(r) = c.residual {
        ops.add_assign("residual add", &mut a, &tape.values[r]);
    }
    if c.activation == Activation::LeakyRelu {
        a = ops.leaky_relu(a);
    }
    tape.values[c.output] = a;
    tape.layers.push(LayerTape {
        concat,
        pre_norm,
        stats,
    });
    Ok(())
}

/// The train-mode forward of `input` (`dims`: batch, the model's input channels, H, W) on the
/// default kernels ([`Kernels::Fast`]).
pub fn forward_train<T: Float>(
    net: &Network,
    params: &[LayerParams<T>],
    input: &[T],
    dims: Dims,
) -> Result<Tape<T>> {
    forward_train_with(net, params, input, dims, Kernels::default())
}

/// [`forward_train`] on the given kernels (the tape's backward runs on them too).
pub fn forward_train_with<T: Float>(
    net: &Network,
    params: &[LayerParams<T>],
    input: &[T],
    dims: Dims,
    kernels: Kernels,
) -> Result<Tape<T>> {
    check_params(net, params)?;
    check_len(
        "network input",
        dims.with_channels(net.in_channels).len(),
        input.len(),
    )?;
    let mut tape = Tape {
        batch: dims.batch,
        shapes: net.shapes(dims.height, dims.width),
        values: vec![vec![]; net.tensors.len()],
        layers: Vec::with_capacity(net.convs.len()),
        ops: Ops::new(kernels),
    };
    tape.values[INPUT] = input.to_vec();
    for (c, p) in net.convs.iter().zip(params) {
        layer_forward(c, p, &mut tape, net)?;
    }
    Ok(tape)
}

/// Adds `g` to a tensor's gradient.
fn accumulate<T: Float>(ops: &Ops, slot: &mut Option<Vec<T>>, g: Vec<T>) {
    match slot {
        None => *slot = Some(g),
        Some(s) => ops.add_assign("gradient add", s, &g),
    }
}

/// Hands the gradient of a layer's convolution input to its inputs (split by channels,
/// the upsampled ones scattered back to their resolution).
fn scatter_input_grad<T: Float>(
    c: &Conv,
    tape: &Tape<T>,
    net: &Network,
    dx: Vec<T>,
    grads: &mut [Option<Vec<T>>],
) -> Result<()> {
    let ops = &tape.ops;
    if c.inputs.len() == 1 {
        accumulate(ops, &mut grads[c.inputs[0]], dx);
        return Ok(());
    }
    let (oh, ow) = tape.shapes[c.output];
    let channels: Vec<usize> = c.inputs.iter().map(|&t| net.tensors[t].channels).collect();
    let parts = ops.times.time("concat backward", || {
        concat_backward(&dx, &channels, tape.batch, oh * ow)
    })?;
    for (&t, g) in c.inputs.iter().zip(parts) {
        let d = tape.dims(net, t);
        let g = match (d.height, d.width) == (oh, ow) {
            true => g,
            false => ops.upsample_backward(&g, d, (oh, ow))?,
        };
        accumulate(ops, &mut grads[t], g);
    }
    Ok(())
}

/// One layer's backward from its output's gradient: its parameters' gradients and the gradient of
/// its convolution input; the residual's share goes to `grads`.
fn layer_backward<T: Float>(
    i: usize,
    net: &Network,
    p: &LayerParams<T>,
    tape: &Tape<T>,
    dy: Vec<T>,
    grads: &mut [Option<Vec<T>>],
) -> Result<(LayerGrads<T>, Vec<T>)> {
    let (c, lt, ops) = (&net.convs[i], &tape.layers[i], &tape.ops);
    let da = match c.activation {
        Activation::LeakyRelu => ops.leaky_relu_backward(&tape.values[c.output], dy)?,
        Activation::None => dy,
    };
    if let Some(r) = c.residual {
        accumulate(ops, &mut grads[r], da.clone());
    }
    let (dz, gamma, beta) = match (&p.bn, &lt.pre_norm, &lt.stats) {
        (Some(bn), Some(z), Some(stats)) => {
            let g = ops.batch_norm_backward(z, tape.dims(net, c.output), &bn.gamma, stats, &da)?;
            (g.input, Some(g.gamma), Some(g.beta))
        }
        _ => (da, None, None),
    };
    let (ih, iw) = tape.shapes[c.inputs[0]];
    let x = lt.concat.as_deref().unwrap_or(&tape.values[c.inputs[0]]);
    let g = ops.conv_backward(x, tape.batch, &c.shape(c.cin, ih, iw), &p.weight, &dz)?;
    let layer = LayerGrads {
        weight: g.weight,
        bias: p.bias.as_ref().map(|_| g.bias),
        gamma,
        beta,
    };
    Ok((layer, g.input))
}

/// The gradients of every layer's parameters and of the input, given the logits' gradient.
pub fn backward<T: Float>(
    net: &Network,
    params: &[LayerParams<T>],
    tape: &Tape<T>,
    grad_logits: &[T],
) -> Result<NetworkGrads<T>> {
    check_params(net, params)?;
    check_len("logits gradient", tape.logits(net).len(), grad_logits.len())?;
    let mut grads: Vec<Option<Vec<T>>> = vec![None; net.tensors.len()];
    grads[net.logits()] = Some(grad_logits.to_vec());
    let mut layers = Vec::with_capacity(net.convs.len());
    for i in (0..net.convs.len()).rev() {
        let c = &net.convs[i];
        let dy = grads[c.output]
            .take()
            .unwrap_or_else(|| vec![T::ZERO; tape.values[c.output].len()]);
        let (layer, dx) = layer_backward(i, net, &params[i], tape, dy, &mut grads)?;
        scatter_input_grad(c, tape, net, dx, &mut grads)?;
        layers.push(layer);
    }
    layers.reverse();
    let input = grads[INPUT]
        .take()
        .unwrap_or_else(|| vec![T::ZERO; tape.values[INPUT].len()]);
    Ok(NetworkGrads { layers, input })
}

/// Moves every BatchNorm's running statistics towards the tape's batch statistics.
pub fn update_all_running_stats<T: Float>(
    params: &mut [LayerParams<T>],
    tape: &Tape<T>,
    momentum: f64,
) -> Result<()> {
    for (i, p) in params.iter_mut().enumerate() {
        if let (Some(bn), Some(stats)) = (p.bn.as_mut(), tape.batch_stats(i)) {
            update_running_stats(&mut bn.running_mean, &mut bn.running_var, stats, momentum)?;
        }
    }
    Ok(())
}

/// One labelled batch: the input tensor, one label per pixel and the per-pixel loss mask.
#[derive(Clone, Copy, Debug)]
pub struct Batch<'a, T> {
    /// `[B][in_channels][H][W]`.
    pub input: &'a [T],
    /// The input's shape.
    pub dims: Dims,
    /// Learning class per pixel, `[B·H·W]`.
    pub labels: &'a [u32],
    /// The cross-entropy's pixel weight (projected mask × range / 100), `[B·H·W]`.
    pub mask: &'a [T],
}

/// What one forward and backward of a batch gives.
#[derive(Clone, Debug)]
pub struct StepGradients<T> {
    /// The loss of the forward (its gradient with respect to the logits included).
    pub loss: SegmentationLoss<T>,
    /// Every parameter's gradient.
    pub grads: NetworkGrads<T>,
    /// The forward, for the running-statistics update.
    pub tape: Tape<T>,
}

/// The recipe's loss of `batch` and every parameter's gradient (the parameters are not changed),
/// on the default kernels ([`Kernels::Fast`]).
pub fn loss_and_gradients<T: Float>(
    net: &Network,
    params: &[LayerParams<T>],
    batch: &Batch<'_, T>,
    recipe: &LossRecipe,
) -> Result<StepGradients<T>> {
    loss_and_gradients_with(net, params, batch, recipe, Kernels::default())
}

/// [`loss_and_gradients`] on the given kernels.
pub fn loss_and_gradients_with<T: Float>(
    net: &Network,
    params: &[LayerParams<T>],
    batch: &Batch<'_, T>,
    recipe: &LossRecipe,
    kernels: Kernels,
) -> Result<StepGradients<T>> {
    let tape = forward_train_with(net, params, batch.input, batch.dims, kernels)?;
    let logit_dims = tape.dims(net, net.logits());
    let loss = tape.ops.times.time("loss", || {
        segmentation_loss(
            tape.logits(net),
            batch.labels,
            batch.mask,
            logit_dims,
            recipe,
        )
    })?;
    let grads = backward(net, params, &tape, &loss.grad_logits)?;
    Ok(StepGradients { loss, grads, tape })
}
