//! The memory of one training step on the GPU, computed from [`Network`] without a device: every
//! buffer the step's kernels bind (weights, optimizer state, the tensors the forward keeps for the
//! backward, the gradients, each operation's scratch), labelled with its [`BufferCategory`] and the
//! phases of the step it lives through; then the placement, where gradients and scratch whose
//! lifetimes do not overlap share one allocation. `fidnet train --dry-run` prints it.
//!
//! The phases: layer `i`'s forward is phase `i`, the loss phase `L`, layer `i`'s backward `2L − i`,
//! the optimizer's update `2L + 1` (`L` layers). Uniform blocks (32 bytes a dispatch) are left out.

use crate::gpu::device::dispatch::BufferCategory;
use crate::gpu::train::{batchnorm, conv, loss, lovasz};
use crate::model::{Conv, Network, INPUT};
use crate::train::dims::Dims;
use crate::train::recipe::OptimizerKind;

/// One buffer of the step.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedBuffer {
    /// What it holds, e.g. `layer3.0.conv1 pre-norm`.
    pub label: String,
    /// Its category in the buffer registry.
    pub category: BufferCategory,
    /// Its size.
    pub bytes: u64,
    /// The first and last phase that use it (inclusive).
    pub phases: (usize, usize),
    /// Whether it may share memory with buffers of its category that are not alive with it (only
    /// gradients of activations and scratch; the rest lives across steps).
    pub shareable: bool,
}

/// The step's buffers and, after [`TrainPlan::place`], the allocations they share.
#[derive(Clone, Debug)]
pub struct TrainPlan {
    /// Every buffer, in the order the step makes them.
    pub buffers: Vec<PlannedBuffer>,
}

/// Bytes per category before and after sharing.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryByCategory {
    /// `(category, bytes of its buffers, bytes allocated once shared)`, in report order, the empty
    /// categories left out.
    pub rows: Vec<(BufferCategory, u64, u64)>,
}

impl MemoryByCategory {
    /// Bytes allocated in all.
    pub fn total(&self) -> u64 {
        self.rows.iter().map(|r| r.2).sum()
    }
}

/// One allocation of [`TrainPlan::place`]: its category, size and the lifetimes of its buffers.
struct Allocation {
    category: BufferCategory,
    bytes: u64,
    lives: Vec<(usize, usize)>,
}

impl Allocation {
    /// Whether `b` may join: the same category, alive when none of its buffers is.
    fn takes(&self, b: &PlannedBuffer) -> bool {
        let overlaps = |&(a0, a1): &(usize, usize)| a0 <= b.phases.1 && b.phases.0 <= a1;
        self.category == b.category && !self.lives.iter().any(overlaps)
    }
}

/// Values of `dims` as f32 bytes.
fn bytes(dims: Dims) -> u64 {
    dims.len() as u64 * 4
}

/// Builds the plan's buffers phase by phase.
struct Planner<'a> {
    net: &'a Network,
    batch: usize,
    shapes: Vec<(usize, usize)>,
    out: Vec<PlannedBuffer>,
}

impl Planner<'_> {
    fn layers(&self) -> usize {
        self.net.convs.len()
    }

    fn backward_phase(&self, layer: usize) -> usize {
        2 * self.layers() - layer
    }

    fn dims(&self, t: usize) -> Dims {
        let (h, w) = self.shapes[t];
        Dims::new(self.batch, self.net.tensors[t].channels, h, w)
    }

    fn add(&mut self, label: String, category: BufferCategory, bytes: u64, phases: (usize, usize)) {
        let shareable = matches!(category, BufferCategory::Gradients | BufferCategory::Scratch)
            && phases != (0, 2 * self.layers() + 1);
        self.out.push(PlannedBuffer {
            label,
            category,
            bytes,
            phases,
            shareable,
        });
    }

    /// Buffers that live through the whole step: a layer's parameters, their gradients and the
    /// optimizer's state.
    fn persistent(&mut self, label: String, category: BufferCategory, bytes: u64) {
        let whole = (0, 2 * self.layers() + 1);
        self.add(label, category, bytes, whole);
    }

    fn parameters(&mut self, i: usize, optimizer: OptimizerKind) {
        let c = &self.net.convs[i];
        let weights = c.cout * c.cin * c.kernel * c.kernel;
        let bias = if c.has_bias { c.cout } else { 0 };
        let (bn_trained, bn_running) = if c.bn.is_some() { (2 * c.cout, 2 * c.cout) } else { (0, 0) };
        let trainable = (weights + bias + bn_trained) as u64 * 4;
        self.persistent(format!("{} weights", c.name), BufferCategory::Weights, trainable + bn_running as u64 * 4);
        self.persistent(format!("{} weight gradients", c.name), BufferCategory::Gradients, trainable);
        let moments = match optimizer {
            OptimizerKind::AdamW => 2,
            OptimizerKind::Sgd => 0,
        };
        if moments > 0 {
            self.persistent(format!("{} optimizer state", c.name), BufferCategory::OptimizerState, moments * trainable);
        }
    }

    /// The layer's saved tensors (its output, its concatenated input, its pre-BatchNorm output and
    /// batch statistics) and the forward's and backward's transient buffers.
    fn layer(&mut self, i: usize) {
        let c: &Conv = &self.net.convs[i];
        let (fwd, bwd) = (i, self.backward_phase(i));
        let out = self.dims(c.output);
        let (name, cin) = (c.name.clone(), c.cin);
        let input_shape = self.shapes[c.inputs[0]];
        let concat = c.inputs.len() > 1;
        let has_bn = c.bn.is_some();
        let upsampled: Vec<Dims> = c
            .inputs
            .iter()
            .filter(|&&t| self.shapes[t] != (out.height, out.width))
            .map(|&t| Dims::new(self.batch, self.net.tensors[t].channels, out.height, out.width))
            .collect();
        let shape = c.shape(cin, input_shape.0, input_shape.1);
        self.add(format!("{name} output"), BufferCategory::Activations, bytes(out), (fwd, bwd));
        let conv_in = Dims::new(self.batch, cin, out.height, out.width);
        if concat {
            self.add(format!("{name} concatenated input"), BufferCategory::Activations, bytes(conv_in), (fwd, bwd));
            self.add(format!("{name} concatenated input gradient"), BufferCategory::Gradients, bytes(conv_in), (bwd, bwd));
        }
        for (k, d) in upsampled.iter().enumerate() {
            self.add(format!("{name} upsampled input {k}"), BufferCategory::Scratch, bytes(*d), (fwd, fwd));
            self.add(format!("{name} upsampled input {k} gradient"), BufferCategory::Scratch, bytes(*d), (bwd, bwd));
        }
        if has_bn {
            self.add(format!("{name} pre-norm"), BufferCategory::Activations, bytes(out), (fwd, bwd));
            let stats = batchnorm::stats_values(out) as u64 * 4;
            self.add(format!("{name} batch statistics"), BufferCategory::Activations, stats, (fwd, bwd));
            let tiles = batchnorm::scratch_bytes(out);
            self.add(format!("{name} batch-norm tiles"), BufferCategory::Scratch, tiles, (fwd, fwd));
            self.add(format!("{name} batch-norm backward tiles"), BufferCategory::Scratch, tiles, (bwd, bwd));
            self.add(format!("{name} pre-norm gradient"), BufferCategory::Gradients, bytes(out), (bwd, bwd));
        }
        let partials = conv::weight_grad_scratch_bytes(&shape, self.batch);
        self.add(format!("{name} weight-gradient partials"), BufferCategory::Scratch, partials, (bwd, bwd));
    }

    /// Each tensor's gradient: written first by the backward of its last reader (the earliest
    /// backward phase among its readers), read last by its producer's backward.
    fn tensor_gradients(&mut self) {
        let loss_phase = self.layers();
        // The input's gradient is not needed for training.
        for t in (0..self.net.tensors.len()).filter(|&t| t != INPUT) {
            let readers = self.net.convs.iter().enumerate().filter(|(_, c)| {
                c.inputs.contains(&t) || c.residual == Some(t)
            });
            let first = readers.map(|(i, _)| self.backward_phase(i)).min();
            let producer = self.net.convs.iter().position(|c| c.output == t);
            let last = producer.map_or(2 * self.layers(), |i| self.backward_phase(i));
            let first = if t == self.net.logits() { Some(loss_phase) } else { first };
            if let Some(first) = first {
                let label = format!("{} gradient", self.net.tensors[t].name);
                self.add(label, BufferCategory::Gradients, bytes(self.dims(t)), (first, last));
            }
        }
    }

    /// The batch's input, labels and mask, and the loss's buffers and scratch.
    fn inputs_and_loss(&mut self) {
        let l = self.layers();
        let input = self.dims(INPUT);
        let pixels = input.pixels() as u64 * 4;
        self.persistent("input".into(), BufferCategory::Activations, bytes(input));
        self.persistent("labels".into(), BufferCategory::Activations, pixels);
        self.persistent("mask".into(), BufferCategory::Activations, pixels);
        let logits = self.dims(self.net.logits());
        self.persistent("class weights".into(), BufferCategory::Weights, logits.channels as u64 * 4);
        self.add("pixel losses".into(), BufferCategory::Scratch, pixels, (l, l));
        self.add("softmax".into(), BufferCategory::Scratch, bytes(logits), (l, l));
        self.add("softmax gradient".into(), BufferCategory::Scratch, bytes(logits), (l, l));
        self.add("loss".into(), BufferCategory::Scratch, 16, (l, l));
        let hardest = loss::hardest_scratch_bytes(logits.pixels());
        self.add("hardest-pixel selection".into(), BufferCategory::Scratch, hardest, (l, l));
        self.add("lovasz sort".into(), BufferCategory::Scratch, lovasz::scratch_bytes(logits), (l, l));
    }
}

impl TrainPlan {
    /// The buffers of one step of `net` over a batch of `batch` images of `height`×`width`.
    pub fn new(net: &Network, height: usize, width: usize, batch: usize, optimizer: OptimizerKind) -> TrainPlan {
        let mut p = Planner {
            net,
            batch,
            shapes: net.shapes(height, width),
            out: vec![],
        };
        p.inputs_and_loss();
        for i in 0..net.convs.len() {
            p.parameters(i, optimizer);
            p.layer(i);
        }
        p.tensor_gradients();
        TrainPlan { buffers: p.out }
    }

    /// The allocations: each shareable buffer, largest first, joins the first allocation of its
    /// category none of whose buffers is alive with it (growing it to its size), else gets its
    /// own. Returns the index of each buffer's allocation and each allocation's bytes.
    pub fn place(&self) -> (Vec<usize>, Vec<(BufferCategory, u64)>) {
        let mut order: Vec<usize> = (0..self.buffers.len()).collect();
        order.sort_by_key(|&i| std::cmp::Reverse(self.buffers[i].bytes));
        let mut slot_of = vec![0; self.buffers.len()];
        let mut slots: Vec<Allocation> = vec![];
        for i in order {
            let b = &self.buffers[i];
            let slot = match slots.iter().position(|s| b.shareable && s.takes(b)) {
                Some(k) => k,
                None => {
                    slots.push(Allocation {
                        category: b.category,
                        bytes: 0,
                        lives: vec![],
                    });
                    slots.len() - 1
                }
            };
            let s = &mut slots[slot];
            s.bytes = s.bytes.max(b.bytes);
            // A buffer that does not share keeps its allocation to itself.
            s.lives.push(if b.shareable { b.phases } else { (0, usize::MAX) });
            slot_of[i] = slot;
        }
        (slot_of, slots.into_iter().map(|s| (s.category, s.bytes)).collect())
    }

    /// Bytes per category, before and after [`TrainPlan::place`]'s sharing.
    pub fn memory(&self) -> MemoryByCategory {
        let (_, slots) = self.place();
        let rows = BufferCategory::ALL
            .iter()
            .map(|&c| {
                let listed = self.buffers.iter().filter(|b| b.category == c).map(|b| b.bytes).sum();
                let placed = slots.iter().filter(|s| s.0 == c).map(|s| s.1).sum();
                (c, listed, placed)
            })
            .filter(|r| r.1 > 0)
            .collect();
        MemoryByCategory { rows }
    }
}
