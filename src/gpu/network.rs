//! The GPU executor of the network: walks [`Network::convs`] once at creation to make a plan of
//! dispatches (bind groups, uniforms, buffers), then records that plan into a command encoder per frame.
//!
//! - Tensors are C4HW4 (`[C/4][H][W]` vec4). One that exceeds the device's storage-binding or buffer
//!   limit is held as several buffers ("chunks", contiguous channel-block ranges); a convolution over
//!   a chunked input is one accumulating dispatch per input chunk.
//! - The FID head's first layer never materialises the 1024-channel concatenation: it is the sum of
//!   one 1×1 conv per source; full-resolution slices accumulate straight into the output, coarse ones
//!   are convolved at their own resolution and then upsampled and added in one epilogue kernel (both
//!   steps are linear and the bilinear weights sum to 1). Each partial runs as soon as its source's
//!   other readers are done, so the 512-channel stem output is freed early.
//! - Buffers are recycled by liveness at plan time; nothing is allocated per frame.

use std::collections::HashMap;

use wgpu::util::DeviceExt;

use super::conv::{read_blocked, ConvArgs, ConvCall, ConvPipelines, ConvWeights, Precision};
use super::layers::{FidSource, LayerCall, LayerPipelines, RowWindow};
use super::{GpuContext, TimestampQueries};
use crate::cpu::FeatureMap;
use crate::error::{Error, Result};
use crate::model::{Activation, Model, Network, TensorId, INPUT};

/// One contiguous channel-block range of a tensor in its own buffer.
#[derive(Clone, Debug)]
struct Chunk {
    buffer: wgpu::Buffer,
    /// First channel held.
    c0: usize,
    /// Channels held.
    count: usize,
}

#[derive(Clone, Debug)]
struct GpuTensor {
    h: usize,
    w: usize,
    chunks: Vec<Chunk>,
}

/// A planned dispatch.
#[derive(Debug)]
enum Call {
    Conv(ConvCall),
    Layer(LayerCall),
}

impl Call {
    fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        match self {
            Call::Conv(c) => c.encode(pass),
            Call::Layer(c) => c.encode(pass),
        }
    }
    fn flops(&self) -> u64 {
        match self {
            Call::Conv(c) => c.flops(),
            Call::Layer(_) => 0,
        }
    }
}

/// A run of dispatches recorded as one compute pass (one stage of the timing table).
#[derive(Debug)]
struct PassPlan {
    stage: String,
    calls: Vec<Call>,
}

/// Abstract steps before buffers are assigned.
#[derive(Clone, Debug)]
enum Step {
    Pack,
    /// A layer, or one input slice of the head's first layer (`slice` indexes `weights[conv]`), on
    /// explicit tensors (the head's run on row bands).
    Conv {
        conv: usize,
        slice: usize,
        input: TensorId,
        output: TensorId,
        residual: Option<TensorId>,
        stride: usize,
        leaky: bool,
        accumulate: bool,
        epilogue: bool,
    },
    /// `target ← act(target + bias + Σ up(partials))`; `target` holds rows `row0..` of `full_h`.
    FidAdd {
        conv: usize,
        target: TensorId,
        partials: Vec<TensorId>,
        bias: bool,
        leaky: bool,
        row0: usize,
        full_h: usize,
    },
    /// Rows `src_row0 .. + rows` of `src` into rows `dst_row0 ..` of `dst` (same width and channels).
    CopyRows {
        conv: usize,
        src: TensorId,
        dst: TensorId,
        src_row0: usize,
        dst_row0: usize,
        rows: usize,
    },
    Argmax,
}

impl Step {
    fn reads(&self, net: &Network) -> Vec<TensorId> {
        match self {
            Step::Pack => vec![],
            Step::Conv {
                input,
                output,
                residual,
                accumulate,
                ..
            } => {
                let mut r = vec![*input];
                r.extend(residual.iter());
                if *accumulate {
                    r.push(*output);
                }
                r
            }
            Step::FidAdd {
                target, partials, ..
            } => {
                let mut r = partials.clone();
                r.push(*target);
                r
            }
            Step::CopyRows { src, .. } => vec![*src],
            Step::Argmax => vec![net.logits()],
        }
    }
    fn writes(&self) -> Option<TensorId> {
        match self {
            Step::Pack => Some(INPUT),
            Step::Conv { output, .. } => Some(*output),
            Step::FidAdd { target, .. } => Some(*target),
            Step::CopyRows { dst, .. } => Some(*dst),
            Step::Argmax => None,
        }
    }
    fn stage(&self, net: &Network) -> String {
        match self {
            Step::Pack => "input".into(),
            Step::Argmax => "argmax".into(),
            Step::Conv { conv, .. } | Step::FidAdd { conv, .. } | Step::CopyRows { conv, .. } => {
                stage_of(&net.convs[*conv].name)
            }
        }
    }
}

/// A whole layer as a [`Step::Conv`].
fn layer_step(net: &Network, i: usize) -> Step {
    let c = &net.convs[i];
    Step::Conv {
        conv: i,
        slice: 0,
        input: c.inputs[0],
        output: c.output,
        residual: c.residual,
        stride: c.stride,
        leaky: c.activation == Activation::LeakyRelu,
        accumulate: false,
        epilogue: true,
    }
}

pub use crate::model::stage_of;

/// Per-stage GPU times from timestamp queries, in milliseconds, in execution order (a stage that
/// appears in several passes is summed).
pub type StageTimes = Vec<(String, f64)>;

/// How to plan the network.
#[derive(Clone, Debug)]
pub struct PlanOptions {
    /// Activation storage precision.
    pub precision: Precision,
    /// Keep the stage outputs readable (for `fidnet verify`); costs memory.
    pub keep_stages: bool,
    /// Split tensors at this many bytes per buffer even if the device allows more (tests use it to
    /// exercise chunking on small shapes); `None` = the device's limits.
    pub max_binding_bytes: Option<u64>,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            precision: Precision::F32,
            keep_stages: false,
            max_binding_bytes: None,
        }
    }
}

/// The network planned for one input size on one device.
#[derive(Debug)]
pub struct GpuNetwork {
    ctx: GpuContext,
    precision: Precision,
    height: usize,
    width: usize,
    in_channels: usize,
    classes: usize,
    input: wgpu::Buffer,
    labels: wgpu::Buffer,
    labels_staging: wgpu::Buffer,
    logits: GpuTensor,
    passes: Vec<PassPlan>,
    kept: Vec<(String, usize, GpuTensor)>,
    stage_flops: Vec<(String, u64)>,
    activation_bytes: u64,
    weight_bytes: u64,
    timestamps: Option<TimestampQueries>,
}

/// Channel chunking and the byte count of what the plan allocates.
struct Planner {
    precision: Precision,
    max_binding: u64,
    allocated: u64,
}

impl Planner {
    /// Channels per chunk so that one chunk fits a binding; a multiple of 4.
    fn chunk_channels(&self, channels: usize, h: usize, w: usize) -> Result<usize> {
        let per_block = (h * w) as u64 * self.precision.element_bytes();
        let blocks = (self.max_binding / per_block.max(1)) as usize;
        if blocks == 0 {
            return Err(Error::InvalidSetting(format!(
                "a {h}×{w} feature map ({per_block} bytes per 4 channels) exceeds this device's storage binding limit of {} bytes",
                self.max_binding
            )));
        }
        Ok((blocks * 4).min(channels.div_ceil(4) * 4))
    }
}

impl GpuNetwork {
    /// Plans `model` for `height × width` inputs. `input` is the planar `[C][H][W]` f32 input buffer
    /// to read each frame (e.g. the GPU projector's); `None` makes one that [`GpuNetwork::upload_input`]
    /// fills. With `keep_stages`, the stage outputs stay readable ([`GpuNetwork::read_stage`]).
    pub fn new(
        ctx: &GpuContext,
        model: &Model,
        height: usize,
        width: usize,
        options: &PlanOptions,
        input: Option<&wgpu::Buffer>,
    ) -> Result<GpuNetwork> {
        let net = &model.net;
        let (precision, keep_stages) = (options.precision, options.keep_stages);
        if precision == Precision::F16 && !ctx.features.contains(wgpu::Features::SHADER_F16) {
            return Err(Error::NoAdapter(
                "this adapter has no SHADER_F16; use --precision f32".into(),
            ));
        }
        if height == 0 || width == 0 {
            return Err(Error::InvalidSetting("empty input size".into()));
        }
        let convs = ConvPipelines::new(ctx, precision)?;
        let layers = LayerPipelines::new(ctx, precision)?;
        let shapes = net.shapes(height, width);
        let hw = height * width;
        let device_max = ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size);
        let max_binding = options
            .max_binding_bytes
            .map_or(device_max, |m| m.min(device_max));
        let input_bytes = (net.in_channels * hw * 4) as u64;
        if input_bytes > device_max {
            return Err(Error::InvalidSetting(format!(
                "the {height}×{width} input exceeds the binding limit"
            )));
        }
        let input = match input {
            Some(b) => b.clone(),
            None => ctx.storage_buffer("fidnet input", input_bytes, wgpu::BufferUsages::empty()),
        };

        // Weights: one per ordinary layer; the head's first layer gets one per input slice.
        let head = net.convs.iter().position(|c| c.inputs.len() > 1);
        let mut weights: Vec<Vec<ConvWeights>> = vec![];
        let mut weight_bytes = 0u64;
        let mut head_bias = ctx.storage_buffer("fidnet head bias", 16, wgpu::BufferUsages::empty());
        for (i, (c, p)) in net.convs.iter().zip(&model.params).enumerate() {
            if Some(i) == head {
                let mut per_source = vec![];
                let mut c0 = 0;
                let mut b = p.bias.clone();
                b.resize(c.cout.div_ceil(4) * 4, 0.0);
                head_bias = ctx
                    .device
                    .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                        label: Some("fidnet head bias"),
                        contents: bytemuck::cast_slice(&b),
                        usage: wgpu::BufferUsages::STORAGE,
                    });
                for &t in &c.inputs {
                    let n = net.tensors[t].channels;
                    let mut w = Vec::with_capacity(c.cout * n);
                    for o in 0..c.cout {
                        w.extend_from_slice(&p.weight[o * c.cin + c0..o * c.cin + c0 + n]);
                    }
                    per_source.push(ConvWeights::upload(
                        ctx,
                        precision,
                        &w,
                        Some(&p.bias),
                        c.cout,
                        n,
                        1,
                    )?);
                    weight_bytes += (c.cout * n * 4) as u64;
                    c0 += n;
                }
                weights.push(per_source);
            } else {
                weights.push(vec![ConvWeights::upload(
                    ctx,
                    precision,
                    &p.weight,
                    Some(&p.bias),
                    c.cout,
                    c.cin,
                    c.kernel,
                )?]);
                weight_bytes += (p.weight.len() * 4) as u64;
            }
        }

        // Schedule: every layer in order. The head (its first layer over [x, x_1, up(x_2), …] and the
        // 1×1 layers after it) is pixel-local, so it runs in row bands: each band gathers its rows of
        // the full-resolution sources, accumulates their 1×1 slices, adds the upsampled coarse partials
        // (convolved at their own resolution as soon as their sources are done) and runs the rest of
        // the head, then scatters its logits rows. Neither the 1024-channel concatenation nor the
        // 512-channel head activation ever exists at full size.
        let mut steps = vec![Step::Pack];
        let mut extra: Vec<(usize, usize, usize)> = vec![]; // (channels, h, w) of planner-made tensors
        let mut chunk_override: HashMap<TensorId, usize> = HashMap::new();
        let (full_h, full_w) = (height, width);
        let elem = precision.element_bytes();
        let head_plan = head.map(|hi| {
            let hc = &net.convs[hi];
            // The layers after the head's first form a chain of 1×1 stride-1 layers ending in the logits.
            let mut chain = vec![];
            let mut prev = hc.output;
            for (j, c) in net.convs.iter().enumerate().skip(hi + 1) {
                if c.inputs == [prev] && c.residual.is_none() {
                    chain.push(j);
                    prev = c.output;
                }
            }
            let pixel_local = chain.len() == net.convs.len() - hi - 1
                && prev == net.logits()
                && chain
                    .iter()
                    .all(|&j| net.convs[j].kernel == 1 && net.convs[j].stride == 1);
            (hi, chain, pixel_local)
        });
        if let Some((hi, chain, _)) = &head_plan {
            if chain.len() != net.convs.len() - hi - 1 {
                return Err(Error::Gpu(
                    "unsupported topology: layers after the head that do not form a chain".into(),
                ));
            }
        }
        // Band height: the largest head tensor band within 32 MiB and the binding limit.
        let band_rows = match &head_plan {
            Some((hi, chain, true)) => {
                let widest = std::iter::once(net.convs[*hi].cout)
                    .chain(chain.iter().map(|&j| net.convs[j].cout))
                    .chain(
                        net.convs[*hi]
                            .inputs
                            .iter()
                            .map(|&t| net.tensors[t].channels),
                    )
                    .max()
                    .unwrap_or(4);
                let per_row = (widest.div_ceil(4) * full_w) as u64 * elem;
                let budget = max_binding.min(32 << 20);
                ((budget / per_row.max(1)) as usize).clamp(1, full_h)
            }
            _ => full_h,
        };
        let (mut fine, mut coarse): (Vec<usize>, Vec<(usize, TensorId)>) = (vec![], vec![]);
        let mut triggers: Vec<(usize, usize)> = vec![]; // (conv index after which, coarse source index)
        if let Some((hi, _, _)) = &head_plan {
            let hc = &net.convs[*hi];
            let out_shape = shapes[hc.output];
            for (k, &src) in hc.inputs.iter().enumerate() {
                if shapes[src] == out_shape {
                    fine.push(k);
                    continue;
                }
                let id = net.tensors.len() + extra.len();
                let (sh, sw) = shapes[src];
                extra.push((hc.cout, sh, sw));
                // Coarse partials are chunked like the head bands, so that chunks line up.
                chunk_override.insert(id, 0);
                coarse.push((k, id));
                let trigger = net
                    .convs
                    .iter()
                    .enumerate()
                    .filter(|(j, c)| {
                        *j != *hi && (c.inputs.contains(&src) || c.residual == Some(src))
                    })
                    .map(|(j, _)| j)
                    .chain(net.convs.iter().position(|c| c.output == src))
                    .max()
                    .unwrap_or(0);
                triggers.push((trigger, k));
            }
        }
        let new_tensor = |extra: &mut Vec<(usize, usize, usize)>, c: usize, h: usize| {
            extra.push((c, h, full_w));
            net.tensors.len() + extra.len() - 1
        };
        for i in 0..net.convs.len() {
            let Some((hi, chain, _)) = &head_plan else {
                steps.push(layer_step(net, i));
                continue;
            };
            if chain.contains(&i) {
                continue;
            }
            if i != *hi {
                steps.push(layer_step(net, i));
                for &(trigger, k) in &triggers {
                    if trigger == i {
                        let target = coarse.iter().find(|c| c.0 == k).map(|c| c.1).unwrap_or(0);
                        steps.push(Step::Conv {
                            conv: *hi,
                            slice: k,
                            input: net.convs[*hi].inputs[k],
                            output: target,
                            residual: None,
                            stride: 1,
                            leaky: false,
                            accumulate: false,
                            epilogue: false,
                        });
                    }
                }
                continue;
            }
            let hc = &net.convs[*hi];
            let act = hc.activation == Activation::LeakyRelu;
            for r0 in (0..full_h).step_by(band_rows) {
                let rows = band_rows.min(full_h - r0);
                let p_band = new_tensor(&mut extra, hc.cout, rows);
                chunk_override.insert(p_band, 0);
                for (pos, &k) in fine.iter().enumerate() {
                    let src = hc.inputs[k];
                    let band_in = new_tensor(&mut extra, net.tensors[src].channels, rows);
                    steps.push(Step::CopyRows {
                        conv: *hi,
                        src,
                        dst: band_in,
                        src_row0: r0,
                        dst_row0: 0,
                        rows,
                    });
                    let last = coarse.is_empty() && pos + 1 == fine.len();
                    steps.push(Step::Conv {
                        conv: *hi,
                        slice: k,
                        input: band_in,
                        output: p_band,
                        residual: None,
                        stride: 1,
                        leaky: last && act,
                        accumulate: pos > 0,
                        epilogue: last,
                    });
                }
                let partials: Vec<TensorId> = coarse.iter().map(|c| c.1).collect();
                let groups: Vec<&[TensorId]> = partials.chunks(3).collect();
                for (g, part) in groups.iter().enumerate() {
                    let last = g + 1 == groups.len();
                    steps.push(Step::FidAdd {
                        conv: *hi,
                        target: p_band,
                        partials: part.to_vec(),
                        bias: last,
                        leaky: last && act,
                        row0: r0,
                        full_h,
                    });
                }
                let mut prev = p_band;
                for &j in chain {
                    let c = &net.convs[j];
                    let out = new_tensor(&mut extra, c.cout, rows);
                    steps.push(Step::Conv {
                        conv: j,
                        slice: 0,
                        input: prev,
                        output: out,
                        residual: None,
                        stride: 1,
                        leaky: c.activation == Activation::LeakyRelu,
                        accumulate: false,
                        epilogue: true,
                    });
                    prev = out;
                }
                let last_conv = chain.last().copied().unwrap_or(*hi);
                steps.push(Step::CopyRows {
                    conv: last_conv,
                    src: prev,
                    dst: net.logits(),
                    src_row0: 0,
                    dst_row0: r0,
                    rows,
                });
            }
        }
        steps.push(Step::Argmax);
        // Head bands and coarse partials share one channel chunking (that of a full band).
        let head_chunk = match &head_plan {
            Some((hi, _, _)) => Some(
                Planner {
                    precision,
                    max_binding,
                    allocated: 0,
                }
                .chunk_channels(net.convs[*hi].cout, band_rows, full_w)?,
            ),
            None => None,
        };
        for v in chunk_override.values_mut() {
            *v = head_chunk.unwrap_or(4);
        }

        // Liveness: the last step reading each tensor.
        let n_tensors = net.tensors.len() + extra.len();
        let mut last_read = vec![usize::MAX; n_tensors];
        for (s, step) in steps.iter().enumerate() {
            for t in step.reads(net) {
                last_read[t] = s;
            }
        }
        let stage_tensors: Vec<(String, TensorId)> = net
            .stages
            .iter()
            .map(|s| (s.name.clone(), s.tensor))
            .collect();
        let pinned = |t: TensorId| {
            t == net.logits() || (keep_stages && stage_tensors.iter().any(|s| s.1 == t))
        };

        let mut planner = Planner {
            precision,
            max_binding,
            allocated: 0,
        };
        let mut live: Vec<Option<GpuTensor>> = vec![None; n_tensors];
        let info = |t: TensorId| -> (usize, usize, usize) {
            if t < net.tensors.len() {
                (net.tensors[t].channels, shapes[t].0, shapes[t].1)
            } else {
                extra[t - net.tensors.len()]
            }
        };
        let labels = ctx.storage_buffer(
            "fidnet labels",
            (hw * 4) as u64,
            wgpu::BufferUsages::empty(),
        );
        let labels_staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("fidnet labels staging"),
            size: (hw * 4).max(4) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        // Buffers, planned offline: every tensor chunk lives from the step that first writes it to the
        // last step that reads it; chunks are placed largest first into the first buffer whose
        // occupants' lifetimes do not overlap (greedy by size), so buffers are shared across time
        // without fragmenting into many sizes.
        let mut first = vec![usize::MAX; n_tensors];
        let mut chunk_of = vec![0usize; n_tensors];
        for (s, step) in steps.iter().enumerate() {
            if let Some(t) = step.writes() {
                if first[t] == usize::MAX {
                    first[t] = s;
                    let (c, h, w) = info(t);
                    chunk_of[t] = match chunk_override.get(&t) {
                        Some(&chunk) => chunk,
                        // The input and the logits are read whole by their kernels (small: 8 and 20 channels).
                        _ if t == INPUT || t == net.logits() => {
                            let m = planner.max_binding;
                            planner.max_binding = device_max;
                            let c = planner.chunk_channels(c, h, w);
                            planner.max_binding = m;
                            c?
                        }
                        _ => planner.chunk_channels(c, h, w)?,
                    };
                }
            }
        }
        struct Record {
            tensor: TensorId,
            c0: usize,
            count: usize,
            bytes: u64,
            start: usize,
            end: usize,
        }
        let mut records = vec![];
        for t in 0..n_tensors {
            if first[t] == usize::MAX {
                continue;
            }
            let end = if t == INPUT || pinned(t) {
                usize::MAX
            } else if last_read[t] == usize::MAX {
                first[t]
            } else {
                last_read[t].max(first[t])
            };
            let (c, h, w) = info(t);
            let mut c0 = 0;
            while c0 < c {
                let count = chunk_of[t].min(c - c0);
                let bytes = ((count.div_ceil(4) * h * w) as u64 * precision.element_bytes())
                    .max(16)
                    .next_multiple_of(256);
                records.push(Record {
                    tensor: t,
                    c0,
                    count,
                    bytes,
                    start: first[t],
                    end,
                });
                c0 += count;
            }
        }
        records.sort_by(|a, b| b.bytes.cmp(&a.bytes).then(a.start.cmp(&b.start)));
        let mut slots: Vec<(u64, Vec<(usize, usize)>)> = vec![];
        let mut placed: Vec<(usize, usize)> = vec![]; // (record index, slot)
        for (ri, r) in records.iter().enumerate() {
            let free = slots
                .iter()
                .position(|(_, spans)| spans.iter().all(|&(s, e)| r.end < s || e < r.start));
            let slot = match free {
                Some(i) => i,
                None => {
                    slots.push((r.bytes, vec![]));
                    slots.len() - 1
                }
            };
            slots[slot].1.push((r.start, r.end));
            placed.push((ri, slot));
        }
        let buffers: Vec<wgpu::Buffer> = slots
            .iter()
            .map(|(bytes, _)| {
                planner.allocated += bytes;
                ctx.storage_buffer("fidnet activation", *bytes, wgpu::BufferUsages::empty())
            })
            .collect();
        for &(ri, slot) in &placed {
            let r = &records[ri];
            let (_, h, w) = info(r.tensor);
            let t = live[r.tensor].get_or_insert_with(|| GpuTensor {
                h,
                w,
                chunks: vec![],
            });
            t.chunks.push(Chunk {
                buffer: buffers[slot].clone(),
                c0: r.c0,
                count: r.count,
            });
        }
        for t in live.iter_mut().flatten() {
            t.chunks.sort_by_key(|c| c.c0);
        }

        let mut passes: Vec<PassPlan> = vec![];
        let mut stage_flops: Vec<(String, u64)> = vec![];
        for step in &steps {
            let calls = Self::plan_step(
                ctx, net, step, &live, &weights, &head_bias, &convs, &layers, &input, &labels, hw,
            )?;
            let stage = step.stage(net);
            let flops: u64 = calls.iter().map(Call::flops).sum();
            match stage_flops.iter_mut().find(|(n, _)| *n == stage) {
                Some(e) => e.1 += flops,
                None => stage_flops.push((stage.clone(), flops)),
            }
            match passes.last_mut() {
                Some(p) if p.stage == stage => p.calls.extend(calls),
                _ => passes.push(PassPlan { stage, calls }),
            }
        }
        let logits = live[net.logits()]
            .clone()
            .ok_or_else(|| Error::Gpu("logits not planned".into()))?;
        let kept = if keep_stages {
            stage_tensors
                .iter()
                .filter_map(|(name, t)| {
                    live[*t]
                        .clone()
                        .map(|g| (name.clone(), net.tensors[*t].channels, g))
                })
                .collect()
        } else {
            vec![]
        };
        let timestamps = ctx.timestamp_queries(
            "fidnet stage timestamps",
            (passes.len() * 2) as u32,
            wgpu::Features::TIMESTAMP_QUERY,
        );
        Ok(GpuNetwork {
            ctx: ctx.clone(),
            precision,
            height,
            width,
            in_channels: net.in_channels,
            classes: net.classes,
            input,
            labels,
            labels_staging,
            logits,
            passes,
            kept,
            stage_flops,
            activation_bytes: planner.allocated,
            weight_bytes,
            timestamps,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn plan_step(
        ctx: &GpuContext,
        net: &Network,
        step: &Step,
        live: &[Option<GpuTensor>],
        weights: &[Vec<ConvWeights>],
        head_bias: &wgpu::Buffer,
        convs: &ConvPipelines,
        layers: &LayerPipelines,
        input: &wgpu::Buffer,
        labels: &wgpu::Buffer,
        hw: usize,
    ) -> Result<Vec<Call>> {
        let get = |t: TensorId| {
            live[t]
                .as_ref()
                .ok_or_else(|| Error::Gpu(format!("tensor {t} used before it is computed")))
        };
        let mut calls = vec![];
        match step {
            Step::Pack => {
                let t = get(INPUT)?;
                if t.chunks.len() != 1 {
                    return Err(Error::Gpu("the input tensor must fit one binding".into()));
                }
                calls.push(Call::Layer(layers.pack_input(
                    ctx,
                    input,
                    &t.chunks[0].buffer,
                    net.in_channels,
                    hw,
                )));
            }
            Step::Conv {
                conv,
                slice,
                input,
                output,
                residual,
                stride,
                leaky,
                accumulate,
                epilogue,
            } => {
                let residual = residual.map(get).transpose()?;
                conv_calls(
                    ctx,
                    convs,
                    &weights[*conv][*slice],
                    get(*input)?,
                    get(*output)?,
                    residual,
                    *stride,
                    *leaky,
                    *accumulate,
                    *epilogue,
                    &mut calls,
                )?;
            }
            Step::CopyRows {
                src,
                dst,
                src_row0,
                dst_row0,
                rows,
                ..
            } => {
                let (s, d) = (get(*src)?, get(*dst)?);
                // Every overlap of a source chunk with a destination chunk (chunk starts are multiples of 4).
                for sc in &s.chunks {
                    for dc in &d.chunks {
                        let lo = sc.c0.max(dc.c0);
                        let hi = (sc.c0 + sc.count).min(dc.c0 + dc.count);
                        if lo >= hi {
                            continue;
                        }
                        calls.push(Call::Layer(layers.copy_rows(
                            ctx,
                            RowWindow {
                                buffer: &sc.buffer,
                                block0: (lo - sc.c0) / 4,
                                height: s.h,
                                row0: *src_row0,
                            },
                            RowWindow {
                                buffer: &dc.buffer,
                                block0: (lo - dc.c0) / 4,
                                height: d.h,
                                row0: *dst_row0,
                            },
                            (hi - lo).div_ceil(4),
                            *rows,
                            s.w,
                        )));
                    }
                }
            }
            Step::FidAdd {
                conv,
                target,
                partials,
                bias,
                leaky,
                row0,
                full_h,
            } => {
                let acc = get(*target)?;
                let _ = conv;
                let bias_buf = head_bias;
                for (ci, chunk) in acc.chunks.iter().enumerate() {
                    let srcs: Vec<(&GpuTensor, &Chunk)> = partials
                        .iter()
                        .map(|&p| get(p).map(|t| (t, &t.chunks[ci])))
                        .collect::<Result<_>>()?;
                    let sources: Vec<FidSource> = srcs
                        .iter()
                        .map(|(t, ch)| FidSource {
                            buffer: &ch.buffer,
                            h: t.h,
                            w: t.w,
                        })
                        .collect();
                    calls.push(Call::Layer(layers.fid_upsample_add(
                        ctx,
                        &chunk.buffer,
                        bias_buf,
                        &sources,
                        acc.h,
                        acc.w,
                        chunk.count.div_ceil(4),
                        chunk.c0 / 4,
                        *bias,
                        *leaky,
                        *full_h,
                        *row0,
                    )));
                }
            }
            Step::Argmax => {
                let t = get(net.logits())?;
                if t.chunks.len() != 1 {
                    return Err(Error::Gpu("the logits must fit one binding".into()));
                }
                calls.push(Call::Layer(layers.argmax(
                    ctx,
                    &t.chunks[0].buffer,
                    labels,
                    net.classes,
                    hw,
                )));
            }
        }
        Ok(calls)
    }

    /// The planar `[C][H][W]` f32 input buffer this network reads.
    pub fn input_buffer(&self) -> &wgpu::Buffer {
        &self.input
    }

    /// The u32 label image (H×W) this network writes.
    pub fn labels_buffer(&self) -> &wgpu::Buffer {
        &self.labels
    }

    /// Writes an input tensor into the input buffer.
    pub fn upload_input(&self, input: &crate::projection::InputTensor) -> Result<()> {
        if (input.channels, input.height, input.width)
            != (self.in_channels, self.height, self.width)
        {
            return Err(Error::InvalidSetting(format!(
                "input tensor is {}×{}×{}, the network was planned for {}×{}×{}",
                input.channels,
                input.height,
                input.width,
                self.in_channels,
                self.height,
                self.width
            )));
        }
        self.ctx
            .queue
            .write_buffer(&self.input, 0, bytemuck::cast_slice(&input.data));
        Ok(())
    }

    /// Records the whole forward pass (one compute pass per stage run) into `encoder`.
    pub fn encode(&self, encoder: &mut wgpu::CommandEncoder) {
        self.encode_stamped(encoder, None);
    }

    /// [`GpuNetwork::encode`] with each pass's begin/end timestamps written into `query_set` at
    /// `base + 2i`, `base + 2i + 1` for pass i of [`GpuNetwork::pass_stages`] (benchmarks).
    pub fn encode_timed(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        query_set: &wgpu::QuerySet,
        base: u32,
    ) {
        self.encode_stamped(encoder, Some((query_set, base)));
    }

    /// The stage name of each compute pass, in recording order.
    pub fn pass_stages(&self) -> Vec<String> {
        self.passes.iter().map(|p| p.stage.clone()).collect()
    }

    fn encode_stamped(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        stamps: Option<(&wgpu::QuerySet, u32)>,
    ) {
        for (i, p) in self.passes.iter().enumerate() {
            let ts = stamps.map(|(qs, base)| wgpu::ComputePassTimestampWrites {
                query_set: qs,
                beginning_of_pass_write_index: Some(base + 2 * i as u32),
                end_of_pass_write_index: Some(base + 2 * i as u32 + 1),
            });
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(&p.stage),
                timestamp_writes: ts,
            });
            for c in &p.calls {
                c.encode(&mut pass);
            }
        }
    }

    /// Runs one frame on the uploaded input and returns the labels (H×W); with `timed`, also the
    /// per-stage GPU times (when the adapter has timestamp queries).
    pub fn run(&self, timed: bool) -> Result<(Vec<u32>, Option<StageTimes>)> {
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("fidnet forward"),
            });
        let stamps = self.timestamps.as_ref().filter(|_| timed);
        match stamps {
            Some(ts) => self.encode_timed(&mut enc, &ts.set, 0),
            None => self.encode(&mut enc),
        }
        let bytes = (self.height * self.width * 4) as u64;
        enc.copy_buffer_to_buffer(&self.labels, 0, &self.labels_staging, 0, bytes);
        if let Some(ts) = stamps {
            ts.resolve(&mut enc);
        }
        self.ctx.queue.submit(Some(enc.finish()));
        let labels: Vec<u32> = self.ctx.map_and_read(&self.labels_staging, bytes)?;
        let times = match stamps {
            Some(ts) => {
                let t = ts.read_ms(&self.ctx)?;
                let mut out: StageTimes = vec![];
                for (i, p) in self.passes.iter().enumerate() {
                    let ms = (t[2 * i + 1] - t[2 * i]).max(0.0);
                    match out.iter_mut().find(|(n, _)| *n == p.stage) {
                        Some(e) => e.1 += ms,
                        None => out.push((p.stage.clone(), ms)),
                    }
                }
                Some(out)
            }
            None => None,
        };
        Ok((labels, times))
    }

    /// Reads the logits back as planar `[classes][H][W]` f32.
    pub fn read_logits(&self) -> Result<FeatureMap> {
        read_tensor(&self.ctx, self.precision, &self.logits, self.classes)
    }

    /// Reads a stage output (`stem`, `layer1` … `layer4`, `logits`) back; needs `keep_stages`.
    pub fn read_stage(&self, name: &str) -> Result<FeatureMap> {
        let (_, c, t) = self
            .kept
            .iter()
            .find(|(n, _, _)| n == name)
            .ok_or_else(|| {
                Error::InvalidSetting(format!(
                    "stage '{name}' was not kept (plan with keep_stages)"
                ))
            })?;
        read_tensor(&self.ctx, self.precision, t, *c)
    }

    /// Floating-point operations per stage of one frame (convolutions).
    pub fn stage_flops(&self) -> &[(String, u64)] {
        &self.stage_flops
    }

    /// Bytes of GPU memory this plan allocated: activations, weights, input and labels.
    pub fn memory_bytes(&self) -> u64 {
        self.activation_bytes + self.weight_bytes + self.input.size() + self.labels.size() * 2
    }

    /// Dispatches per frame.
    pub fn dispatches(&self) -> usize {
        self.passes.iter().map(|p| p.calls.len()).sum()
    }

    /// The activation storage precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }
}

fn read_tensor(
    ctx: &GpuContext,
    precision: Precision,
    t: &GpuTensor,
    channels: usize,
) -> Result<FeatureMap> {
    let hw = t.h * t.w;
    let mut data = vec![0.0f32; channels * hw];
    for ch in &t.chunks {
        let blocks = ch.count.div_ceil(4);
        let raw = read_blocked(ctx, precision, &ch.buffer, blocks * hw * 4)?;
        let planar = super::conv::from_blocked(&raw, ch.count, t.h, t.w);
        data[ch.c0 * hw..(ch.c0 + ch.count) * hw].copy_from_slice(&planar);
    }
    Ok(FeatureMap {
        channels,
        height: t.h,
        width: t.w,
        data,
    })
}

/// The dispatches of one convolution over possibly chunked input and output tensors.
#[allow(clippy::too_many_arguments)]
fn conv_calls(
    ctx: &GpuContext,
    convs: &ConvPipelines,
    weights: &ConvWeights,
    input: &GpuTensor,
    output: &GpuTensor,
    residual: Option<&GpuTensor>,
    stride: usize,
    leaky: bool,
    accumulate: bool,
    epilogue: bool,
    calls: &mut Vec<Call>,
) -> Result<()> {
    for (oi, oc) in output.chunks.iter().enumerate() {
        let res = residual.map(|r| &r.chunks[oi].buffer);
        let n_in = input.chunks.len();
        for (ii, ic) in input.chunks.iter().enumerate() {
            // Bias, residual and activation belong to the last input chunk's dispatch.
            let last = epilogue && ii + 1 == n_in;
            let args = ConvArgs {
                input: &ic.buffer,
                in_channels: (ic.c0, ic.count),
                in_h: input.h,
                in_w: input.w,
                output: &oc.buffer,
                out_channels: (oc.c0, oc.count),
                residual: if last { res } else { None },
                stride,
                leaky: leaky && last,
                accumulate: accumulate || ii > 0,
                epilogue: last,
            };
            calls.push(Call::Conv(convs.prepare(ctx, weights, &args)?));
        }
    }
    Ok(())
}
