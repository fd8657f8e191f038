//! What every convolution variant's dispatches are made of: the call's description ([`ConvSpec`],
//! [`ConvRegions`], [`ConvArgs`]), its validated sizes (`ConvDims`) and uniform block, the bind
//! group by name, and the prepared [`ConvCall`].

use crate::gpu::conv::interface::{
    Params, BINDINGS, FLAG_ACCUMULATE, FLAG_EPILOGUE, FLAG_LEAKY, FLAG_RESIDUAL,
};
use crate::model::shape::conv_out_size;
use crate::gpu::conv::weights::ConvWeights;
use crate::error::{Error, Result};
use crate::gpu::device::dispatch::{Prepared, Workgroups};
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::device::precision::Precision;
use crate::gpu::{GpuContext, Region};

pub(crate) fn invalid(msg: impl Into<String>) -> Error {
    Error::InvalidSetting(format!("conv: {}", msg.into()))
}

/// What one conv dispatch computes, apart from where its tensors lie (see [`ConvRegions`]).
#[derive(Clone, Copy, Debug)]
pub struct ConvSpec {
    /// `(first, count)` input channels of the chunk.
    pub in_channels: (usize, usize),
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// `(first, count)` output channels of the chunk.
    pub out_channels: (usize, usize),
    /// A residual is added in the epilogue.
    pub residual: bool,
    /// 1 or 2.
    pub stride: usize,
    /// LeakyReLU(0.01) as the last step of the epilogue.
    pub leaky: bool,
    /// `output += result`.
    pub accumulate: bool,
    /// Bias, then residual and leaky.
    pub epilogue: bool,
}

impl ConvSpec {
    pub(crate) fn of(a: &ConvArgs<'_>) -> ConvSpec {
        ConvSpec {
            in_channels: a.in_channels,
            in_h: a.in_h,
            in_w: a.in_w,
            out_channels: a.out_channels,
            residual: a.residual.is_some(),
            stride: a.stride,
            leaky: a.leaky,
            accumulate: a.accumulate,
            epilogue: a.epilogue,
        }
    }

    /// The epilogue flags of `conv_io.wgsl` for this call.
    fn flags(&self) -> u32 {
        let on = |b: bool, f: u32| if b { f } else { 0 };
        on(self.accumulate, FLAG_ACCUMULATE)
            | on(self.epilogue, FLAG_EPILOGUE)
            | on(self.epilogue && self.residual, FLAG_RESIDUAL)
            | on(self.epilogue && self.leaky, FLAG_LEAKY)
    }
}

/// Where one conv dispatch's tensors lie; the residual must be present exactly when
/// [`ConvSpec::residual`] is set.
#[derive(Clone, Copy, Debug)]
pub struct ConvRegions<'a> {
    /// The input chunk.
    pub input: Region<'a>,
    /// The output chunk.
    pub output: Region<'a>,
    /// The residual chunk, laid out like the output.
    pub residual: Option<Region<'a>>,
}

impl<'a> ConvRegions<'a> {
    /// Whole buffers of `args`.
    pub(crate) fn of(args: &ConvArgs<'a>) -> ConvRegions<'a> {
        ConvRegions {
            input: Region::whole(args.input),
            output: Region::whole(args.output),
            residual: args.residual.map(Region::whole),
        }
    }
}

/// One conv dispatch over one input chunk into one output chunk.
#[derive(Clone, Copy, Debug)]
pub struct ConvArgs<'a> {
    /// C4HW4 input chunk: channels `in_channels.0 ..` of the layer input, `⌈count/4⌉` blocks.
    pub input: &'a wgpu::Buffer,
    /// `(first, count)` input channels held by `input`; `first` is a multiple of 4 and `count` is
    /// too unless the chunk ends at the layer's last input channel.
    pub in_channels: (usize, usize),
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// C4HW4 output chunk starting at output channel `out_channels.0`.
    pub output: &'a wgpu::Buffer,
    /// `(first, count)` output channels this call computes; `first` is a multiple of 4.
    pub out_channels: (usize, usize),
    /// Added (with the epilogue) to the result: a C4HW4 tensor laid out like `output`. Must not be
    /// `output` itself (use `accumulate` for that).
    pub residual: Option<&'a wgpu::Buffer>,
    /// 1 or 2.
    pub stride: usize,
    /// LeakyReLU(0.01) as the last step of the epilogue.
    pub leaky: bool,
    /// `output += result` instead of `output = result`.
    pub accumulate: bool,
    /// Apply bias, then `residual` and `leaky` (set on the last call of a chunked input only).
    pub epilogue: bool,
}

/// Sizes of one validated dispatch (any conv kernel).
pub(crate) struct ConvDims {
    pub(crate) oh: usize,
    pub(crate) ow: usize,
    pub(crate) in_blocks: usize,
    pub(crate) out_blocks: usize,
    pub(crate) in_bytes: u64,
    pub(crate) out_bytes: u64,
}

/// The workgroup grid: channel tiles × (pixel tiles folded into y and z).
pub(crate) struct Grid {
    pub(crate) m_tiles: usize,
    pub(crate) n_tiles: usize,
    pub(crate) y: usize,
    pub(crate) z: usize,
}

impl Grid {
    /// `[x (channel tiles), y, z]`.
    pub(crate) fn groups(&self) -> [u32; 3] {
        [self.n_tiles as u32, self.y as u32, self.z as u32]
    }
}

impl ConvDims {
    /// Checks `spec` against `weights` for `precision` activations and works out the sizes (the
    /// rules of every conv kernel; whether the variant computes the kernel × stride is the caller's).
    pub(crate) fn check(
        precision: Precision,
        weights: &ConvWeights,
        spec: &ConvSpec,
    ) -> Result<ConvDims> {
        if weights.precision() != precision {
            return Err(invalid("weights were uploaded for another precision"));
        }
        let (k, s) = (weights.kernel(), spec.stride);
        if s != 1 && s != 2 {
            return Err(invalid(format!("stride {s} (only 1 and 2)")));
        }
        let (ci0, cin_n) = spec.in_channels;
        let (co0, cout_n) = spec.out_channels;
        let (cin, cout) = (weights.cin(), weights.cout());
        if cin_n == 0 || ci0 % 4 != 0 || ci0 + cin_n > cin || (cin_n % 4 != 0 && ci0 + cin_n != cin)
        {
            return Err(invalid(format!(
                "input channels {ci0}+{cin_n} of {cin} (start and, unless last, count must be multiples of 4)"
            )));
        }
        if cout_n == 0 || co0 % 4 != 0 || co0 + cout_n > cout {
            return Err(invalid(format!(
                "output channels {co0}+{cout_n} of {cout} (start must be a multiple of 4)"
            )));
        }
        if spec.in_h == 0 || spec.in_w == 0 {
            return Err(invalid("empty input"));
        }
        if !spec.epilogue && (spec.residual || spec.leaky) {
            return Err(invalid(
                "residual and leaky are part of the epilogue; set epilogue",
            ));
        }
        let (oh, ow) = (
            conv_out_size(spec.in_h, k, s),
            conv_out_size(spec.in_w, k, s),
        );
        let (in_blocks, out_blocks) = (cin_n.div_ceil(4), cout_n.div_ceil(4));
        let elem = precision.element_bytes();
        Ok(ConvDims {
            oh,
            ow,
            in_blocks,
            out_blocks,
            in_bytes: (in_blocks * spec.in_h * spec.in_w) as u64 * elem,
            out_bytes: (out_blocks * oh * ow) as u64 * elem,
        })
    }

    /// Checks that the regions hold what the dispatch binds and fit one binding each (of at most
    /// `max_binding` bytes).
    pub(crate) fn check_regions(
        &self,
        precision: Precision,
        max_binding: u64,
        at: &ConvRegions<'_>,
    ) -> Result<()> {
        if at.input.buffer == at.output.buffer
            || at.residual.map(|r| r.buffer) == Some(at.output.buffer)
        {
            return Err(invalid(
                "the output buffer cannot also be the input or residual (use accumulate for out += conv)",
            ));
        }
        let elem = precision.element_bytes();
        let check = |what: &str, r: &Region<'_>, need: u64| -> Result<()> {
            if r.size < need || r.offset + need > r.buffer.size() {
                return Err(Error::shape(
                    format!("conv {what} buffer region"),
                    format!("{need} bytes"),
                    format!(
                        "{} bytes",
                        r.size.min(r.buffer.size().saturating_sub(r.offset))
                    ),
                ));
            }
            if need > max_binding || need / elem > u64::from(u32::MAX) {
                return Err(invalid(format!(
                    "{what} needs a {need}-byte binding, over the device's {max_binding}: split it into channel chunks"
                )));
            }
            Ok(())
        };
        check("input", &at.input, self.in_bytes)?;
        check("output", &at.output, self.out_bytes)?;
        if let Some(r) = &at.residual {
            check("residual", r, self.out_bytes)?;
        }
        Ok(())
    }

    /// `m_items` (pixels or Winograd tiles) in workgroups of `per_m`, output channels in workgroups of
    /// `channels`.
    pub(crate) fn grid(
        &self,
        max_dim: usize,
        m_items: usize,
        per_m: usize,
        channels: usize,
    ) -> Result<Grid> {
        let m_tiles = m_items.div_ceil(per_m);
        let n_tiles = self.out_blocks.div_ceil(channels / 4);
        let y = m_tiles.min(max_dim);
        let z = m_tiles.div_ceil(y);
        if n_tiles > max_dim || z > max_dim {
            return Err(invalid("output too large for the dispatch grid"));
        }
        Ok(Grid {
            m_tiles,
            n_tiles,
            y,
            z,
        })
    }

    /// 2×2 output tiles (the F(2×2) Winograd's M items).
    pub(crate) fn f2_tiles(&self) -> usize {
        self.oh.div_ceil(2) * self.ow.div_ceil(2)
    }

    /// The uniform block: pixel tiles folded as `(m_tiles, grid_y)`, the K loop as the kernel runs
    /// it, `(k_steps, pairs)`.
    pub(crate) fn params(
        &self,
        spec: &ConvSpec,
        weights: &ConvWeights,
        (m_tiles, grid_y): (usize, usize),
        (k_steps, pairs): (usize, usize),
    ) -> Params {
        Params {
            in_h: spec.in_h as u32,
            in_w: spec.in_w as u32,
            out_h: self.oh as u32,
            out_w: self.ow as u32,
            in_blocks: self.in_blocks as u32,
            in_block0: (spec.in_channels.0 / 4) as u32,
            w_blocks: weights.cin().div_ceil(4) as u32,
            w_cols: weights.cout().div_ceil(4) as u32,
            out_block0: (spec.out_channels.0 / 4) as u32,
            out_blocks: self.out_blocks as u32,
            m_tiles: m_tiles as u32,
            grid_y: grid_y as u32,
            flags: spec.flags(),
            k_steps: k_steps as u32,
            pairs: pairs as u32,
            _pad: 0,
        }
    }

    /// 2·M·N·K of the call's chunk for a `kernel`×`kernel` window.
    pub(crate) fn flops(&self, spec: &ConvSpec, kernel: usize) -> u64 {
        flops(
            self.oh,
            self.ow,
            spec.out_channels.1,
            spec.in_channels.1,
            kernel,
        )
    }
}

/// 2·M·N·K for a conv producing `out_h`×`out_w` pixels of `cout` channels from `cin` channels
/// with a `kernel`×`kernel` window.
pub fn flops(out_h: usize, out_w: usize, cout: usize, cin: usize, kernel: usize) -> u64 {
    2 * (out_h * out_w) as u64 * cout as u64 * (cin * kernel * kernel) as u64
}

/// The storage regions of one conv dispatch by binding name (the uniform block apart): what a
/// kernel reads (`inp`, `wts`, `bias`, `res`) and writes (`outp`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bound<'r> {
    pub(crate) inp: Region<'r>,
    pub(crate) wts: Region<'r>,
    pub(crate) bias: Region<'r>,
    pub(crate) res: Region<'r>,
    pub(crate) outp: Region<'r>,
}

impl<'r> Bound<'r> {
    /// The regions of a plain conv call: the checked chunks, cut to what the dispatch reads and
    /// writes. Without a residual the slot still needs a buffer: the input (read-only too) stands in.
    pub(crate) fn of_call(weights: &'r ConvWeights, dims: &ConvDims, at: &ConvRegions<'r>) -> Self {
        let input = Region {
            size: dims.in_bytes,
            ..at.input
        };
        Bound {
            inp: input,
            wts: weights.weights_region(),
            bias: weights.bias_region(),
            res: at.residual.map_or(input, |r| Region {
                size: dims.out_bytes,
                ..r
            }),
            outp: Region {
                size: dims.out_bytes,
                ..at.output
            },
        }
    }

    /// `(name, region)` for every binding, the uniform block `params` first.
    fn named(&self, params: Region<'r>) -> [(&'static str, Region<'r>); 6] {
        let [p, i, w, b, r, o] = BINDINGS;
        [
            (p, params),
            (i, self.inp),
            (w, self.wts),
            (b, self.bias),
            (r, self.res),
            (o, self.outp),
        ]
    }
}

/// The dispatch of `kernel` over `bound` with its uniform block at `params`, bound by name (made by
/// the context's one dispatch maker, [`GpuContext::prepare`]).
pub(crate) fn prepare(
    ctx: &GpuContext,
    kernel: Kernel,
    params: Region<'_>,
    bound: &Bound<'_>,
    groups: [u32; 3],
) -> Result<Prepared> {
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let prepared = ctx.prepare(kernel, &bound.named(params), Workgroups::Fixed(groups));
    if let Some(e) = pollster::block_on(scope.pop()) {
        return Err(Error::wgpu("creating a conv bind group", e));
    }
    prepared
}

/// A prepared convolution: its dispatches (one for every kernel but the F(4×4) Winograd, whose
/// transforms and GEMMs are several per slab of tiles), with the buffers their bind groups use.
/// Encoding it records three commands per dispatch.
#[derive(Debug)]
pub struct ConvCall {
    dispatches: Vec<Prepared>,
    /// Kept alive for the bind groups (uniforms; scratch).
    _buffers: Vec<wgpu::Buffer>,
    flops: u64,
    out_h: usize,
    out_w: usize,
}

impl ConvCall {
    /// Records the dispatches into `pass`.
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        for d in &self.dispatches {
            d.encode(pass, 0);
        }
    }

    /// Dispatches this call records.
    pub fn dispatch_count(&self) -> usize {
        self.dispatches.len()
    }

    /// The kernels of the dispatches, in order.
    pub fn kernels(&self) -> Vec<Kernel> {
        self.dispatches.iter().map(|d| d.kernel).collect()
    }

    /// The dispatches, in order (for the frame listing).
    pub fn dispatches(&self) -> &[Prepared] {
        &self.dispatches
    }

    /// Useful floating-point operations of this dispatch (2·M·N·K of its chunk).
    pub fn flops(&self) -> u64 {
        self.flops
    }

    /// Output size `(height, width)`.
    pub fn out_size(&self) -> (usize, usize) {
        (self.out_h, self.out_w)
    }

    /// Workgroup grid `[x (channel tiles), y, z (pixel tiles)]` of the first dispatch.
    pub fn workgroups(&self) -> [u32; 3] {
        self.dispatches[0].workgroups.counts(0)
    }

    /// One dispatch of `kernel` with its own uniform block `params` (what every variant but the
    /// F(4×4) Winograd makes).
    pub(crate) fn single(
        ctx: &GpuContext,
        kernel: Kernel,
        params: &Params,
        bound: &Bound<'_>,
        grid: &Grid,
        flops: u64,
        dims: &ConvDims,
    ) -> Result<ConvCall> {
        let uniform = ctx.uniform(&format!("{} params", kernel.name()), params);
        let dispatch = prepare(ctx, kernel, Region::whole(&uniform), bound, grid.groups())?;
        Ok(ConvCall::of_dispatches(
            vec![dispatch],
            vec![uniform],
            flops,
            (dims.oh, dims.ow),
        ))
    }

    /// A call of several dispatches in order.
    pub(crate) fn of_dispatches(
        dispatches: Vec<Prepared>,
        buffers: Vec<wgpu::Buffer>,
        flops: u64,
        out_size: (usize, usize),
    ) -> ConvCall {
        ConvCall {
            dispatches,
            _buffers: buffers,
            flops,
            out_h: out_size.0,
            out_w: out_size.1,
        }
    }
}

/// Something that prepares conv dispatches from the same inputs: [`crate::gpu::conv::ConvPipelines`] (each call
/// with its weights' algorithm), the cooperative-matrix kernel, or the self-check's plain reference.
pub trait ConvKernel {
    /// Activation precision.
    fn precision(&self) -> Precision;

    /// A prepared call on buffer regions (tensor chunks inside shared buffers).
    fn prepare_in(&self, ctx: &GpuContext, call: ConvRequest<'_>) -> Result<ConvCall>;

    /// A prepared call on whole buffers.
    fn prepare(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        args: &ConvArgs,
    ) -> Result<ConvCall> {
        let spec = ConvSpec::of(args);
        let at = ConvRegions::of(args);
        self.prepare_in(ctx, ConvRequest::new(weights, &spec, at))
    }
}

/// One conv call to prepare: its packed weights, its sizes and flags, and where its tensors lie.
#[derive(Clone, Copy, Debug)]
pub struct ConvRequest<'a> {
    /// The layer's weights, packed for some variant.
    pub weights: &'a ConvWeights,
    /// The call's sizes and epilogue flags.
    pub spec: &'a ConvSpec,
    /// Its input, output and residual regions.
    pub at: ConvRegions<'a>,
}

impl<'a> ConvRequest<'a> {
    /// The request of `weights` on `spec` at `at`.
    pub fn new(weights: &'a ConvWeights, spec: &'a ConvSpec, at: ConvRegions<'a>) -> Self {
        ConvRequest { weights, spec, at }
    }
}
