//! The GPU executor of the network, as a composition of separate parts:
//!
//! 1. `Plan::lower` (`gpu/network/plan.rs`) turns the model's [`Network`] into steps (the FID head banded);
//! 2. `Placement::for_plan` (`gpu/network/placement.rs`) places every tensor chunk in a few shared buffers at
//!    offsets, from the chunks' lifetimes;
//! 3. `Tensors::allocate` creates those buffers and `Weights::upload` the weights;
//! 4. `Recorder` turns each step into prepared dispatches (bind groups, uniforms), grouped into one
//!    compute pass per stage run, which [`GpuNetwork::encode`] records into an encoder per frame.
//!
//! Tensors are C4HW4 (`[C/4][H][W]` vec4); one over the binding limit is held as several chunks
//! (contiguous channel-block ranges), and a convolution over a chunked input is one accumulating
//! dispatch per input chunk. Nothing is allocated per frame.

internal_modules!(layers, placement, plan);

use crate::cpu::FeatureMap;
use crate::error::{Error, Result};
use crate::gpu::conv::rule::{default_variant, AdapterTraits};
use crate::gpu::conv::tune::table::TuneKey;
use crate::gpu::conv::{
    read_blocked_at, ConvCall, ConvKernel, ConvPipelines, ConvRegions, ConvRequest, ConvSpec,
    ConvVariant, ConvWeights, LayerWeights, Precision,
};
use crate::gpu::device::dispatch::{BufferCategory, FrameListing, FrameStep, Prepared};
use crate::gpu::device::player::{FrameInputs, FrameSources, FrameStage, PassTimestamps};
use crate::gpu::network::layers::{FidAdd, FidSource, LayerKernels, RegionWindow};
use crate::gpu::network::placement::{Limits, Placement};
use crate::gpu::network::plan::{Budget, ConvStep, CopyRowsStep, FidAddStep, Plan, Step};
use crate::gpu::{GpuContext, Region, TimestampQueries};
use crate::model::{Model, Network, TensorId, INPUT};

/// One contiguous channel-block range of a tensor, at an offset of a shared buffer.
#[derive(Clone, Debug)]
struct Chunk {
    buffer: wgpu::Buffer,
    offset: u64,
    bytes: u64,
    /// First channel held.
    c0: usize,
    /// Channels held.
    count: usize,
}

impl Chunk {
    fn region(&self) -> Region<'_> {
        Region {
            buffer: &self.buffer,
            offset: self.offset,
            size: self.bytes,
        }
    }
}

#[derive(Clone, Debug)]
struct GpuTensor {
    h: usize,
    w: usize,
    chunks: Vec<Chunk>,
}

impl GpuTensor {
    /// The tensor's only chunk (kernels that read or write a tensor whole).
    fn single(&self, what: &str) -> Result<&Chunk> {
        match self.chunks.as_slice() {
            [c] => Ok(c),
            cs => Err(Error::Limit {
                what: format!("{what} (read whole by its kernel)"),
                limit: "one storage binding".into(),
                found: format!("{} chunks", cs.len()),
            }),
        }
    }
}

/// A planned dispatch.
#[derive(Debug)]
enum Call {
    Conv(ConvCall),
    Layer(Prepared),
}

impl Call {
    /// Its dispatches, in order.
    fn dispatches(&self) -> &[Prepared] {
        match self {
            Call::Conv(c) => c.dispatches(),
            Call::Layer(d) => std::slice::from_ref(d),
        }
    }
}

/// A run of dispatches recorded as one compute pass (one stage of the timing table).
#[derive(Debug)]
struct PassPlan {
    stage: String,
    calls: Vec<Call>,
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
    io: Io,
    logits: GpuTensor,
    passes: Vec<PassPlan>,
    kept: Vec<(String, usize, GpuTensor)>,
    stage_flops: Vec<(String, u64)>,
    timestamps: Option<TimestampQueries>,
    variants: Vec<LayerVariant>,
}

/// The kernel variant one layer (or head input slice) runs with.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerVariant {
    /// Index into [`Network::convs`].
    pub conv: usize,
    /// Input slice (0 unless the head's first layer).
    pub slice: usize,
    /// The layer's name (with `[slice]` for a head input slice).
    pub name: String,
    /// Its shape as the tuner keys it.
    pub shape: TuneKey,
    /// The variant.
    pub variant: ConvVariant,
    /// Whether the variant came from the adapter's tuning (else the default rule).
    pub tuned: bool,
}

/// The kernel variant one GPU layer ran with.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct VariantRow {
    /// Layer name.
    pub layer: String,
    /// Its stage.
    pub stage: String,
    /// Its tune-cache shape key.
    pub shape: String,
    /// Variant name.
    pub variant: String,
    /// Chosen by `fidnet tune` on this adapter (else the default rule).
    pub tuned: bool,
}

/// Every layer (input slice) of `plan` once, with its shape (from its first step).
fn plan_layers(net: &Network, plan: &Plan, precision: Precision) -> Vec<LayerVariant> {
    let mut out: Vec<LayerVariant> = vec![];
    for step in &plan.steps {
        let Step::Conv(c) = step else { continue };
        if out.iter().any(|v| (v.conv, v.slice) == (c.conv, c.slice)) {
            continue;
        }
        let layer = &net.convs[c.conv];
        let input = &plan.tensors[c.input];
        let name = if layer.inputs.len() > 1 {
            format!("{}[{}]", layer.name, c.slice)
        } else {
            layer.name.clone()
        };
        out.push(LayerVariant {
            conv: c.conv,
            slice: c.slice,
            name,
            shape: TuneKey {
                conv: layer.shape(input.channels, input.h, input.w),
                precision,
            },
            variant: ConvVariant::Direct,
            tuned: false,
        });
    }
    out
}

/// [`plan_layers`] with each layer's variant from the context's tuning, else from the default rule
/// ([`default_variant`]); a choice the adapter cannot run now falls back to `direct-128x128`.
fn choose_variants(
    ctx: &GpuContext,
    net: &Network,
    plan: &Plan,
    precision: Precision,
) -> Vec<LayerVariant> {
    let mut layers = plan_layers(net, plan, precision);
    let traits = AdapterTraits::of(ctx);
    for l in &mut layers {
        let fits = |v: &ConvVariant| {
            v.computes(&l.shape.conv, precision) && v.available_on(ctx, precision)
        };
        let tuned = ctx.tuning.as_ref().and_then(|t| t.choose(&l.shape));
        let rule = Some(default_variant(&traits, &l.shape.conv, precision)).filter(fits);
        l.tuned = tuned.filter(fits).is_some();
        l.variant = tuned.filter(fits).or(rule).unwrap_or(ConvVariant::Direct);
    }
    layers
}

/// Every convolution shape of `model` planned for `height × width` with `options` on `ctx`'s device
/// (what `fidnet tune` measures), with the variant each would use now.
pub fn layer_shapes(
    ctx: &GpuContext,
    model: &Model,
    height: usize,
    width: usize,
    options: &PlanOptions,
) -> Result<Vec<LayerVariant>> {
    let budget = budget(ctx, options)?;
    let plan = Plan::lower(&model.net, height, width, budget)?;
    Ok(choose_variants(ctx, &model.net, &plan, options.precision))
}

/// The buffers a frame starts and ends in: the planar input, the labels and their read-back copy.
#[derive(Debug)]
struct Io {
    input: wgpu::Buffer,
    labels: wgpu::Buffer,
    labels_staging: wgpu::Buffer,
}

impl Io {
    fn new(
        ctx: &GpuContext,
        net: &Network,
        hw: usize,
        budget: &Budget,
        input: Option<&wgpu::Buffer>,
    ) -> Result<Io> {
        let input_bytes = (net.in_channels * hw * 4) as u64;
        if input_bytes > budget.device_max {
            return Err(Error::Limit {
                what: "the planar input".into(),
                limit: format!("{} bytes (the device's binding limit)", budget.device_max),
                found: format!("{input_bytes} bytes"),
            });
        }
        let input = match input {
            Some(b) => b.clone(),
            None => ctx.storage("fidnet input", input_bytes, BufferCategory::Activations),
        };
        // H×W labels, then the argmax's non-finite flag word.
        let labels = ctx.storage(
            "fidnet labels",
            (hw * 4 + 4) as u64,
            BufferCategory::Activations,
        );
        let labels_staging = ctx.create_buffer(
            "fidnet labels staging",
            (hw * 4) as u64,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            BufferCategory::Staging,
        );
        Ok(Io {
            input,
            labels,
            labels_staging,
        })
    }
}

/// The byte budget of `options` on `ctx`'s device.
fn budget(ctx: &GpuContext, options: &PlanOptions) -> Result<Budget> {
    if options.precision == Precision::F16 && !ctx.features.contains(wgpu::Features::SHADER_F16) {
        return Err(Error::MissingFeature {
            adapter: ctx.describe(),
            feature: "SHADER_F16".into(),
            needed_for: "f16 activations (use --precision f32)".into(),
        });
    }
    let device_max = ctx
        .limits
        .max_storage_buffer_binding_size
        .min(ctx.limits.max_buffer_size);
    Ok(Budget {
        element_bytes: options.precision.element_bytes(),
        max_binding: options
            .max_binding_bytes
            .map_or(device_max, |m| m.min(device_max)),
        device_max,
    })
}

/// Tensors that must outlive their last reader: the logits, and the stage outputs with `keep_stages`.
fn pinned(net: &Network, keep_stages: bool) -> Vec<TensorId> {
    let mut p = vec![net.logits()];
    if keep_stages {
        p.extend(net.stages.iter().map(|s| s.tensor));
    }
    p
}

/// The placed tensors on the device: the arena buffers and each tensor's chunks in them.
struct Tensors {
    tensors: Vec<Option<GpuTensor>>,
}

impl Tensors {
    /// Creates the arenas of `placement` and views every tensor of `plan` into them.
    fn allocate(ctx: &GpuContext, plan: &Plan, placement: &Placement) -> Tensors {
        let arenas: Vec<wgpu::Buffer> = placement
            .arenas
            .iter()
            .map(|&bytes| ctx.storage("fidnet activations", bytes, BufferCategory::Activations))
            .collect();
        let tensors = placement
            .chunks
            .iter()
            .zip(&plan.tensors)
            .map(|(chunks, t)| {
                (!chunks.is_empty()).then(|| GpuTensor {
                    h: t.h,
                    w: t.w,
                    chunks: chunks
                        .iter()
                        .map(|c| Chunk {
                            buffer: arenas[c.arena].clone(),
                            offset: c.offset,
                            bytes: c.bytes,
                            c0: c.c0,
                            count: c.count,
                        })
                        .collect(),
                })
            })
            .collect();
        Tensors { tensors }
    }

    fn get(&self, t: TensorId) -> Result<&GpuTensor> {
        self.tensors
            .get(t)
            .and_then(Option::as_ref)
            .ok_or_else(|| Error::Internal(format!("tensor {t} used before it is computed")))
    }
}

/// The uploaded weights: one per ordinary layer; the head's first layer one per input slice.
struct Weights {
    per_conv: Vec<Vec<ConvWeights>>,
    /// The head's bias (for the upsample-and-add epilogue).
    head_bias: wgpu::Buffer,
}

impl Weights {
    /// Uploads every layer (input slice) packed for the variant `choose(conv, slice)` gives it.
    fn upload(
        ctx: &GpuContext,
        model: &Model,
        precision: Precision,
        choose: &dyn Fn(usize, usize) -> ConvVariant,
    ) -> Result<Weights> {
        let net = &model.net;
        let mut per_conv = vec![];
        let mut head_bias = None;
        for (i, (c, p)) in net.convs.iter().zip(&model.params).enumerate() {
            let slices = if c.inputs.len() > 1 {
                head_bias = Some(padded_bias(ctx, &p.bias, c.cout));
                c.inputs.iter().map(|&t| net.tensors[t].channels).collect()
            } else {
                vec![c.cin]
            };
            let mut uploaded = vec![];
            let mut c0 = 0;
            for (slice, n) in slices.into_iter().enumerate() {
                let weight = input_slice(
                    &p.weight,
                    c.cout,
                    c.cin * c.kernel * c.kernel,
                    c0,
                    n * c.kernel * c.kernel,
                );
                let layer = LayerWeights {
                    weight_oihw: &weight,
                    bias: Some(&p.bias),
                    cout: c.cout,
                    cin: n,
                    kernel: c.kernel,
                };
                uploaded.push(ConvWeights::upload_for(
                    ctx,
                    precision,
                    choose(i, slice),
                    &layer,
                )?);
                c0 += n * c.kernel * c.kernel;
            }
            per_conv.push(uploaded);
        }
        // Without a multi-input layer the epilogue never reads the bias; a word stands in for it.
        let head_bias = head_bias
            .unwrap_or_else(|| ctx.storage("fidnet head bias", 16, BufferCategory::Weights));
        Ok(Weights {
            per_conv,
            head_bias,
        })
    }
}

/// Columns `c0 .. c0 + n` of every one of `rows` rows of `cols` values.
fn input_slice(weight: &[f32], rows: usize, cols: usize, c0: usize, n: usize) -> Vec<f32> {
    if c0 == 0 && n == cols {
        return weight.to_vec();
    }
    (0..rows)
        .flat_map(|o| weight[o * cols + c0..o * cols + c0 + n].iter().copied())
        .collect()
}

/// `bias` padded with zeros to whole vec4s, as a storage buffer.
fn padded_bias(ctx: &GpuContext, bias: &[f32], cout: usize) -> wgpu::Buffer {
    let mut b = bias.to_vec();
    b.resize(cout.div_ceil(4) * 4, 0.0);
    ctx.create_buffer_init(
        "fidnet head bias",
        bytemuck::cast_slice(&b),
        wgpu::BufferUsages::STORAGE,
        BufferCategory::Weights,
    )
}

/// Rows from `row0` of channels from `c0` of a chunk of a tensor of `height` rows.
fn window(chunk: &Chunk, c0: usize, height: usize, row0: usize) -> RegionWindow<'_> {
    RegionWindow {
        region: chunk.region(),
        block0: (c0 - chunk.c0) / 4,
        height,
        row0,
    }
}

/// Turns steps into prepared dispatches on placed tensors.
struct Recorder<'a> {
    ctx: &'a GpuContext,
    net: &'a Network,
    tensors: &'a Tensors,
    weights: &'a Weights,
    convs: ConvPipelines,
    layers: LayerKernels,
    io: &'a Io,
    hw: usize,
}

impl Recorder<'_> {
    /// Every step of `plan`, grouped into one pass per run of steps of one stage.
    fn record(&self, plan: &Plan) -> Result<Vec<PassPlan>> {
        let mut passes: Vec<PassPlan> = vec![];
        for step in &plan.steps {
            let calls = self.step(step)?;
            let stage = step.stage(self.net);
            match passes.last_mut() {
                Some(p) if p.stage == stage => p.calls.extend(calls),
                _ => passes.push(PassPlan { stage, calls }),
            }
        }
        Ok(passes)
    }

    fn step(&self, step: &Step) -> Result<Vec<Call>> {
        match step {
            Step::Pack => {
                let t = self.tensors.get(INPUT)?.single("the input tensor")?;
                let call = self.layers.pack_input(
                    self.ctx,
                    &self.io.input,
                    t.region(),
                    self.net.in_channels,
                    self.hw,
                )?;
                Ok(vec![Call::Layer(call)])
            }
            Step::Conv(c) => self.conv(c),
            Step::CopyRows(c) => self.copy_rows(c),
            Step::FidAdd(f) => self.fid_add(f),
            Step::Argmax => {
                let t = self.tensors.get(self.net.logits())?.single("the logits")?;
                let call = self.layers.argmax(
                    self.ctx,
                    t.region(),
                    &self.io.labels,
                    self.net.classes,
                    self.hw,
                )?;
                Ok(vec![Call::Layer(call)])
            }
        }
    }

    /// One dispatch per (output chunk, input chunk); bias, residual and activation belong to the
    /// last input chunk's dispatch.
    fn conv(&self, c: &ConvStep) -> Result<Vec<Call>> {
        let (input, output) = (self.tensors.get(c.input)?, self.tensors.get(c.output)?);
        let residual = c.residual.map(|r| self.tensors.get(r)).transpose()?;
        let weights = &self.weights.per_conv[c.conv][c.slice];
        let mut calls = vec![];
        for (oi, oc) in output.chunks.iter().enumerate() {
            for (ii, ic) in input.chunks.iter().enumerate() {
                let last = c.epilogue && ii + 1 == input.chunks.len();
                let res = residual.filter(|_| last).map(|r| r.chunks[oi].region());
                let spec = ConvSpec {
                    in_channels: (ic.c0, ic.count),
                    in_h: input.h,
                    in_w: input.w,
                    out_channels: (oc.c0, oc.count),
                    residual: res.is_some(),
                    stride: c.stride,
                    leaky: c.leaky && last,
                    accumulate: c.accumulate || ii > 0,
                    epilogue: last,
                };
                let at = ConvRegions {
                    input: ic.region(),
                    output: oc.region(),
                    residual: res,
                };
                let call = ConvRequest::new(weights, &spec, at);
                calls.push(Call::Conv(self.convs.prepare_in(self.ctx, call)?));
            }
        }
        Ok(calls)
    }

    /// One copy per overlap of a source chunk with a destination chunk (chunk starts are multiples of 4).
    fn copy_rows(&self, c: &CopyRowsStep) -> Result<Vec<Call>> {
        let (s, d) = (self.tensors.get(c.src)?, self.tensors.get(c.dst)?);
        let mut calls = vec![];
        for sc in &s.chunks {
            for dc in &d.chunks {
                let (lo, hi) = (sc.c0.max(dc.c0), (sc.c0 + sc.count).min(dc.c0 + dc.count));
                if lo >= hi {
                    continue;
                }
                let (src, dst) = (
                    window(sc, lo, s.h, c.src_row0),
                    window(dc, lo, d.h, c.dst_row0),
                );
                calls.push(Call::Layer(self.layers.copy_rows(
                    self.ctx,
                    src,
                    dst,
                    (hi - lo).div_ceil(4),
                    c.rows,
                    s.w,
                )?));
            }
        }
        Ok(calls)
    }

    /// One upsample-and-add per accumulator chunk, over the same chunk of every partial.
    fn fid_add(&self, f: &FidAddStep) -> Result<Vec<Call>> {
        let acc = self.tensors.get(f.target)?;
        let partials = f
            .partials
            .iter()
            .map(|&p| self.tensors.get(p))
            .collect::<Result<Vec<_>>>()?;
        let mut calls = vec![];
        for (ci, chunk) in acc.chunks.iter().enumerate() {
            let sources: Vec<FidSource> = partials
                .iter()
                .map(|t| FidSource {
                    region: t.chunks[ci].region(),
                    h: t.h,
                    w: t.w,
                })
                .collect();
            let add = FidAdd {
                acc: chunk.region(),
                bias: &self.weights.head_bias,
                sources: &sources,
                out_h: acc.h,
                out_w: acc.w,
                blocks: chunk.count.div_ceil(4),
                block0: chunk.c0 / 4,
                add_bias: f.bias,
                leaky: f.leaky,
                full_h: f.full_h,
                row0: f.row0,
            };
            calls.push(Call::Layer(self.layers.fid_upsample_add(self.ctx, &add)?));
        }
        Ok(calls)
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
        // Variant choice may run a self-check, whose buffers are not the frame's.
        let unrecorded = ctx.without_registry();
        let ctx = &ctx.with_registry();
        let budget = budget(ctx, options)?;
        let plan = Plan::lower(net, height, width, budget)?;
        let pinned = pinned(net, options.keep_stages);
        let placement = Placement::for_plan(&plan, &budget, &pinned, Limits::of(&ctx.limits))?;
        let io = Io::new(ctx, net, height * width, &budget, input)?;
        let tensors = Tensors::allocate(ctx, &plan, &placement);
        let variants = choose_variants(&unrecorded, net, &plan, options.precision);
        let choose = |conv: usize, slice: usize| {
            variants
                .iter()
                .find(|v| (v.conv, v.slice) == (conv, slice))
                .map_or(ConvVariant::Direct, |v| v.variant)
        };
        let weights = ctx.in_category(BufferCategory::Weights, || {
            Weights::upload(ctx, model, options.precision, &choose)
        })?;
        let recorder = Recorder {
            ctx,
            net,
            tensors: &tensors,
            weights: &weights,
            convs: ConvPipelines::new(ctx, options.precision)?,
            layers: LayerKernels::new(ctx, options.precision)?,
            io: &io,
            hw: height * width,
        };
        let passes = ctx.in_category(BufferCategory::Scratch, || recorder.record(&plan))?;
        let kept = kept_stages(net, &tensors, options.keep_stages);
        let timestamps = ctx.timestamp_queries(
            "fidnet stage timestamps",
            (passes.len() * 2) as u32,
            wgpu::Features::TIMESTAMP_QUERY,
        );
        Ok(GpuNetwork {
            ctx: ctx.clone(),
            precision: options.precision,
            height,
            width,
            in_channels: net.in_channels,
            classes: net.classes,
            logits: tensors.get(net.logits())?.clone(),
            io,
            passes,
            kept,
            stage_flops: plan.stage_flops(net),
            timestamps,
            variants,
        })
    }

    /// The planar `[C][H][W]` f32 input buffer this network reads.
    pub fn input_buffer(&self) -> &wgpu::Buffer {
        &self.io.input
    }

    /// The u32 label image (H×W) this network writes.
    /// Byte offset in [`GpuNetwork::labels_buffer`] of the word the argmax sets to 1 when a logit of
    /// the frame is not finite (0 otherwise).
    pub fn non_finite_flag_offset(&self) -> u64 {
        (self.height * self.width * 4) as u64
    }

    /// The labels (H×W u32), followed by the non-finite flag word.
    pub fn labels_buffer(&self) -> &wgpu::Buffer {
        &self.io.labels
    }

    /// Writes an input tensor into the input buffer.
    pub fn upload_input(&self, input: &crate::stages::projection::InputTensor) -> Result<()> {
        if (input.channels, input.height, input.width)
            != (self.in_channels, self.height, self.width)
        {
            return Err(Error::shape(
                "input tensor (channels×height×width)",
                format!("{}×{}×{}", self.in_channels, self.height, self.width),
                format!("{}×{}×{}", input.channels, input.height, input.width),
            ));
        }
        self.ctx
            .queue
            .write_buffer(&self.io.input, 0, bytemuck::cast_slice(&input.data));
        Ok(())
    }

    /// Records the whole forward pass (one compute pass per stage run) into `encoder`: plays
    /// [`GpuNetwork::frame_steps`].
    pub fn encode(&self, encoder: &mut wgpu::CommandEncoder) -> Result<()> {
        self.play(encoder, None)
    }

    /// [`GpuNetwork::encode`] with each pass's begin/end timestamps written into `query_set` at
    /// `base + 2i`, `base + 2i + 1` for pass i of [`GpuNetwork::pass_stages`] (benchmarks).
    pub fn encode_timed(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        query_set: &wgpu::QuerySet,
        base: u32,
    ) -> Result<()> {
        let set = PassTimestamps {
            set: query_set,
            base,
        };
        self.play(encoder, Some(set))
    }

    /// The stage name of each compute pass, in recording order.
    pub fn pass_stages(&self) -> Vec<String> {
        self.passes.iter().map(|p| p.stage.clone()).collect()
    }

    fn play(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        timestamps: Option<PassTimestamps<'_>>,
    ) -> Result<()> {
        let inputs = FrameInputs {
            timestamps,
            ..FrameInputs::default()
        };
        let sources = FrameSources::default();
        FrameListing::of_stage(&self.ctx, self, &sources)?.record(&self.ctx, encoder, &inputs)
    }

    /// Runs one frame on the uploaded input and returns the labels (H×W); with `timed`, also the
    /// per-stage GPU times (when the adapter has timestamp queries).
    pub fn run(&self, timed: bool) -> Result<(Vec<u32>, Option<StageTimes>)> {
        let mut enc = self.ctx.encoder("fidnet forward");
        let stamps = self.timestamps.as_ref().filter(|_| timed);
        match stamps {
            Some(ts) => self.encode_timed(&mut enc, &ts.set, 0)?,
            None => self.encode(&mut enc)?,
        }
        let bytes = (self.height * self.width * 4) as u64;
        enc.copy_buffer_to_buffer(&self.io.labels, 0, &self.io.labels_staging, 0, bytes);
        if let Some(ts) = stamps {
            ts.resolve(&mut enc);
        }
        self.ctx.queue.submit(Some(enc.finish()));
        let labels: Vec<u32> = self.ctx.map_and_read(&self.io.labels_staging, bytes)?;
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

    /// Where the logits lie, for hosts that read them without Rust: `(buffer, byte offset, first
    /// channel, channels)` per chunk, each chunk C4HW4 ([`Self::read_logits`] converts them).
    pub fn logits_chunks(&self) -> Vec<(&wgpu::Buffer, u64, usize, usize)> {
        let t = &self.logits;
        t.chunks
            .iter()
            .map(|c| (&c.buffer, c.offset, c.c0, c.count))
            .collect()
    }

    /// The number of classes (logit channels).
    pub fn classes(&self) -> usize {
        self.classes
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

    /// The kernel variant of every layer (head input slice), in execution order.
    pub fn layer_variants(&self) -> &[LayerVariant] {
        &self.variants
    }

    /// The kernel variant of every layer, as `bench --json` records them.
    pub fn variant_rows(&self) -> Vec<VariantRow> {
        self.variants
            .iter()
            .map(|v| VariantRow {
                layer: v.name.clone(),
                stage: crate::model::stage_of(&v.name),
                shape: v.shape.key(),
                variant: v.variant.name().into(),
                tuned: v.tuned,
            })
            .collect()
    }

    /// Floating-point operations per stage of one frame (convolutions).
    pub fn stage_flops(&self) -> &[(String, u64)] {
        &self.stage_flops
    }

    /// Allocated bytes of every buffer of this network's registry scope (the whole frame when it
    /// is part of a [`crate::gpu::frame::segmenter::Segmenter`]), per category.
    pub fn memory(&self) -> Vec<(BufferCategory, u64)> {
        self.ctx
            .registry()
            .map_or_else(Vec::new, |r| r.bytes_by_category())
    }

    /// The buffers of this network's registry scope.
    pub fn buffers(&self) -> Vec<crate::gpu::device::dispatch::BufferEntry> {
        self.ctx.registry().map_or_else(Vec::new, |r| r.entries())
    }

    /// Dispatches per frame.
    pub fn dispatches(&self) -> usize {
        let count = |c: &Call| c.dispatches().len();
        self.passes.iter().flat_map(|p| &p.calls).map(count).sum()
    }

    /// The activation storage precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }
}

/// The stage outputs to keep readable, by name, with their channel counts.
fn kept_stages(net: &Network, tensors: &Tensors, keep: bool) -> Vec<(String, usize, GpuTensor)> {
    if !keep {
        return vec![];
    }
    net.stages
        .iter()
        .filter_map(|s| {
            let t = tensors.tensors.get(s.tensor)?.clone()?;
            Some((s.name.clone(), net.tensors[s.tensor].channels, t))
        })
        .collect()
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
        let raw = read_blocked_at(ctx, precision, &ch.buffer, ch.offset, blocks * hw * 4)?;
        let planar = crate::gpu::conv::from_blocked(&raw, ch.count, t.h, t.w);
        data[ch.c0 * hw..(ch.c0 + ch.count) * hw].copy_from_slice(&planar);
    }
    Ok(FeatureMap {
        channels,
        height: t.h,
        width: t.w,
        data,
    })
}

impl FrameStage for GpuNetwork {
    /// The network's steps (it reads no points: `sources` is unused): the non-finite flag's
    /// clear, then one pass per stage run.
    fn frame_steps(&self, _sources: &FrameSources<'_>) -> Result<Vec<FrameStep>> {
        let labels = &self.io.labels;
        let mut steps = vec![FrameStep::Clear {
            buffer: self.ctx.buffer_id(labels),
            label: "fidnet labels".into(),
            offset: self.non_finite_flag_offset(),
            size: Some(4),
        }];
        for p in &self.passes {
            steps.push(FrameStep::Pass {
                label: p.stage.clone(),
                dispatches: p.calls.iter().flat_map(Call::dispatches).cloned().collect(),
            });
        }
        Ok(steps)
    }
}
