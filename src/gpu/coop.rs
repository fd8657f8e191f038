//! The convolution on cooperative matrices (tensor cores): `shaders/conv_coop.wgsl`, an implicit GEMM
//! with f16 A/B fragments, f32 accumulation and the same fused epilogue as `shaders/conv.wgsl`, on the
//! same tensors, packed weights ([`ConvWeights`]) and bind-group layout, so that a [`ConvCall`] from
//! [`ConvCoop::prepare`] is interchangeable with one from [`ConvPipelines::prepare`].
//!
//! It is used only where [`availability`] finds a matching configuration (16×16×16, f16 A/B, f32 C,
//! a fixed subgroup size of 32 or 64) and, before first use on an adapter, [`self_check`] compares it
//! with the plain kernel on one small convolution per shape class; [`select`] falls back to the plain
//! kernel with one warning naming the adapter and driver when they disagree beyond the f16 tolerance.
//!
//! The fragment operations live in `shaders/conv_coop_frag.wgsl`; `conv_coop_frag_emulated.wgsl`
//! defines them in plain WGSL, so that [`ConvCoop::new_emulated`] runs the rest of the kernel on any
//! device with subgroups and f16 (lavapipe), where the tests compare it with the CPU twin.

use std::collections::HashMap;
use std::sync::Mutex;

use super::conv::{bind_group as conv_bind_group, ConvDims};
use super::conv::{from_blocked, read_blocked, to_blocked, upload_blocked, Precision};
use super::conv::{ConvArgs, ConvCall, ConvPipelines, ConvRegions, ConvSpec, ConvWeights};
use super::kernels::{Kernel, CONV_IO, CONV_TAPS};
use super::{GpuContext, Region};
use crate::cpu::conv::conv_out_size;
use crate::error::{Error, Result};

/// Output pixels per workgroup tile (`CBM` in the shader).
pub const TILE_PIXELS: usize = 64;
/// Output channels per workgroup tile (`CBN`).
pub const TILE_CHANNELS: usize = 64;
/// K (tap × input channel) per step: 8 input channel blocks of one tap (`CKS`).
pub const STEP_K: usize = 32;
/// The f16 tolerance of `fidnet verify`: outputs agree when max |a − b| ≤ tol · (1 + max |b|).
pub const F16_TOLERANCE: f32 = 5e-2;

pub(crate) const BODY: &str = include_str!("../../shaders/conv_coop.wgsl");
const FRAG: &str = include_str!("../../shaders/conv_coop_frag.wgsl");
const FRAG_EMULATED: &str = include_str!("../../shaders/conv_coop_frag_emulated.wgsl");

const SHAPES: [(u8, u8); 4] = [(1, 1), (1, 2), (3, 1), (3, 2)];

/// Every `ConvCoop` kernel of `precision` (for [`Kernel::all`]).
pub(crate) fn kernels(precision: Precision) -> Vec<Kernel> {
    let mut out = vec![];
    for (size, stride) in SHAPES {
        for (subgroup, emulated) in [(32, false), (64, false), (32, true)] {
            out.push(Kernel::ConvCoop {
                size,
                stride,
                precision,
                subgroup,
                emulated,
            });
        }
    }
    out
}

/// The kernel's source before the precision alias: directives, host constants, fragment operations,
/// body.
pub(crate) fn compose(kernel: &Kernel, shared: &str) -> String {
    let emulated = matches!(kernel, Kernel::ConvCoop { emulated: true, .. });
    if emulated {
        format!("enable f16;\n{shared}{CONV_IO}\n{CONV_TAPS}\n{FRAG_EMULATED}\n{BODY}")
    } else {
        format!(
            "enable f16;\nenable wgpu_cooperative_matrix;\n{shared}{CONV_IO}\n{CONV_TAPS}\n{FRAG}\n{BODY}"
        )
    }
}

pub(crate) fn shared_constants() -> Vec<(&'static str, u32)> {
    vec![
        ("CBM", TILE_PIXELS as u32),
        ("CBN", TILE_CHANNELS as u32),
        ("CKS", STEP_K as u32),
    ]
}

pub(crate) fn overrides(kernel: &Kernel) -> Vec<(&'static str, f64)> {
    match *kernel {
        Kernel::ConvCoop {
            size,
            stride,
            subgroup,
            ..
        } => vec![
            ("KSIZE", f64::from(size)),
            ("STRIDE", f64::from(stride)),
            ("FPS", f64::from(subgroup / 16)),
        ],
        _ => vec![],
    }
}

pub(crate) fn label(kernel: &Kernel) -> String {
    match *kernel {
        Kernel::ConvCoop {
            size,
            stride,
            precision,
            subgroup,
            emulated,
        } => format!(
            "conv_coop k{size} s{stride} {precision:?} sg{subgroup}{}",
            if emulated { " emulated" } else { "" }
        ),
        _ => String::new(),
    }
}

/// A cooperative matrix configuration the kernel can run with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Config {
    /// The device's (fixed) subgroup size: 32 or 64.
    pub subgroup: u32,
}

/// The configuration `conv_coop.wgsl` needs among `props`: 16×16×16, f16 A/B, f32 C.
pub fn matching(props: &[wgpu::CooperativeMatrixProperties]) -> bool {
    props.iter().any(|p| {
        (p.m_size, p.n_size, p.k_size) == (16, 16, 16)
            && p.ab_type == wgpu::CooperativeScalarType::F16
            && p.cr_type == wgpu::CooperativeScalarType::F32
    })
}

/// Whether a device with `features`, subgroup sizes `subgroup` (min, max) and cooperative matrix
/// configurations `props` can run the kernel, or why not.
pub fn availability_of(
    features: wgpu::Features,
    subgroup: (u32, u32),
    props: &[wgpu::CooperativeMatrixProperties],
) -> std::result::Result<Config, String> {
    let missing: Vec<&str> = [
        (
            wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX,
            "EXPERIMENTAL_COOPERATIVE_MATRIX",
        ),
        (wgpu::Features::SHADER_F16, "SHADER_F16"),
        (wgpu::Features::SUBGROUP, "SUBGROUP"),
    ]
    .into_iter()
    .filter(|(f, _)| !features.contains(*f))
    .map(|(_, name)| name)
    .collect();
    if !missing.is_empty() {
        return Err(format!("device lacks {}", missing.join(", ")));
    }
    if !matching(props) {
        return Err("no 16×16×16 f16·f16+f32 cooperative matrix configuration".into());
    }
    match subgroup {
        (32, 32) | (64, 64) => Ok(Config {
            subgroup: subgroup.0,
        }),
        (lo, hi) => Err(format!(
            "subgroup size {lo}..{hi} (the kernel needs a fixed 32 or 64)"
        )),
    }
}

/// [`availability_of`] for `ctx`'s device.
pub fn availability(ctx: &GpuContext) -> std::result::Result<Config, String> {
    let sizes = ctx
        .adapter_info
        .as_ref()
        .map_or((0, 0), |i| (i.subgroup_min_size, i.subgroup_max_size));
    availability_of(ctx.features, sizes, &ctx.cooperative_matrix)
}

/// `ctx`'s adapter name and driver, for reports.
pub fn adapter_and_driver(ctx: &GpuContext) -> (String, String) {
    match &ctx.adapter_info {
        Some(i) => (i.name.clone(), format!("{} {}", i.driver, i.driver_info)),
        None => ("application-provided device".into(), "unknown".into()),
    }
}

/// Something that prepares conv dispatches from the same inputs: the plain kernel or this one.
pub trait ConvKernel {
    /// Activation precision.
    fn precision(&self) -> Precision;
    /// A prepared dispatch (see [`ConvPipelines::prepare`]).
    fn prepare(&self, ctx: &GpuContext, weights: &ConvWeights, args: &ConvArgs)
        -> Result<ConvCall>;
}

impl ConvKernel for ConvPipelines {
    fn precision(&self) -> Precision {
        ConvPipelines::precision(self)
    }
    fn prepare(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        args: &ConvArgs,
    ) -> Result<ConvCall> {
        ConvPipelines::prepare(self, ctx, weights, args)
    }
}

/// The cooperative-matrix conv's four specialisations for one precision and device.
#[derive(Debug)]
pub struct ConvCoop {
    precision: Precision,
    emulated: bool,
    /// Indexed like the plain kernel's: (kernel 3) · 2 + (stride 2).
    pipelines: Vec<wgpu::ComputePipeline>,
    max_binding: u64,
}

impl ConvKernel for ConvCoop {
    fn precision(&self) -> Precision {
        self.precision
    }
    fn prepare(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        args: &ConvArgs,
    ) -> Result<ConvCall> {
        ConvCoop::prepare(self, ctx, weights, args)
    }
}

fn invalid(msg: impl Into<String>) -> Error {
    Error::InvalidSetting(format!("conv_coop: {}", msg.into()))
}

impl ConvCoop {
    /// The tensor-core kernel for `ctx`, when [`availability`] finds a configuration (else
    /// `MissingFeature`). Run [`self_check`] (or use [`select`]) before relying on it.
    pub fn new(ctx: &GpuContext, precision: Precision) -> Result<Self> {
        let config = availability(ctx).map_err(|why| Error::MissingFeature {
            adapter: ctx.describe(),
            feature: format!("cooperative matrices ({why})"),
            needed_for: "the cooperative-matrix conv".into(),
        })?;
        Self::build(ctx, precision, config.subgroup, false)
    }

    /// The same kernel with the fragment operations in plain WGSL (needs only `SUBGROUP` and
    /// `SHADER_F16`): the test twin that checks everything but the tensor-core instructions.
    pub fn new_emulated(ctx: &GpuContext, precision: Precision) -> Result<Self> {
        let need = wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16;
        if !ctx.features.contains(need) {
            return Err(Error::MissingFeature {
                adapter: ctx.describe(),
                feature: "SUBGROUP and SHADER_F16".into(),
                needed_for: "the emulated cooperative-matrix conv".into(),
            });
        }
        Self::build(ctx, precision, 32, true)
    }

    fn build(
        ctx: &GpuContext,
        precision: Precision,
        subgroup: u32,
        emulated: bool,
    ) -> Result<Self> {
        let pipelines = SHAPES
            .iter()
            .map(|&(size, stride)| {
                ctx.kernel(Kernel::ConvCoop {
                    size,
                    stride,
                    precision,
                    subgroup: subgroup as u8,
                    emulated,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ConvCoop {
            precision,
            emulated,
            pipelines,
            max_binding: ctx.limits.max_storage_buffer_binding_size,
        })
    }

    /// True for the plain-WGSL twin.
    pub fn is_emulated(&self) -> bool {
        self.emulated
    }

    /// [`ConvPipelines::prepare`] for this kernel.
    pub fn prepare(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        args: &ConvArgs,
    ) -> Result<ConvCall> {
        let spec = ConvSpec {
            in_channels: args.in_channels,
            in_h: args.in_h,
            in_w: args.in_w,
            out_channels: args.out_channels,
            residual: args.residual.is_some(),
            stride: args.stride,
            leaky: args.leaky,
            accumulate: args.accumulate,
            epilogue: args.epilogue,
        };
        let at = ConvRegions {
            input: Region::whole(args.input),
            output: Region::whole(args.output),
            residual: args.residual.map(Region::whole),
        };
        self.prepare_in(ctx, weights, &spec, at)
    }

    /// [`ConvPipelines::prepare_in`] for this kernel: same arguments, same checks.
    pub fn prepare_in(
        &self,
        ctx: &GpuContext,
        weights: &ConvWeights,
        spec: &ConvSpec,
        at: ConvRegions<'_>,
    ) -> Result<ConvCall> {
        if !weights.variant().direct_layout() {
            return Err(invalid(format!(
                "weights packed for {}, not the direct layout",
                weights.variant().name()
            )));
        }
        let d = ConvDims::check(self.precision, weights, spec)?;
        d.check_regions(self.precision, self.max_binding, &at)?;
        let max_dim = ctx.limits.max_compute_workgroups_per_dimension as usize;
        let m_tiles = (d.oh * d.ow).div_ceil(TILE_PIXELS);
        let n_tiles = d.out_blocks.div_ceil(TILE_CHANNELS / 4);
        let y = m_tiles.min(max_dim);
        let z = m_tiles.div_ceil(y);
        if n_tiles > max_dim || z > max_dim {
            return Err(invalid("output too large for the dispatch grid"));
        }
        // The K loop runs over taps × octets (8 input channel blocks = STEP_K channels per step).
        let octets = d.in_blocks.div_ceil(STEP_K / 4);
        let k_steps = weights.kernel() * weights.kernel() * octets;
        let params = d.params(spec, weights, (m_tiles, y), (k_steps, octets));
        let uniform = ctx.uniform("conv_coop params", &params);
        let pipeline = &self.pipelines[usize::from(weights.kernel() == 3) * 2 + (spec.stride - 1)];
        let layout = pipeline.get_bind_group_layout(0);
        let bind_group = conv_bind_group(ctx, &layout, &uniform, weights, &d, &at)?;
        let flops = ConvPipelines::flops(
            d.oh,
            d.ow,
            spec.out_channels.1,
            spec.in_channels.1,
            weights.kernel(),
        );
        Ok(ConvCall::from_parts(
            pipeline.clone(),
            bind_group,
            uniform,
            [n_tiles as u32, y as u32, z as u32],
            flops,
            (d.oh, d.ow),
        ))
    }
}

/// The self-check's convolutions, one per shape class: (name, cin, cout, kernel, stride, h, w).
pub const SELF_CHECK_SHAPES: [(&str, usize, usize, usize, usize, usize, usize); 3] = [
    ("1x1", 40, 72, 1, 1, 9, 23),
    ("3x3 s1", 24, 72, 3, 1, 9, 23),
    ("3x3 s2", 24, 40, 3, 2, 13, 21),
];

/// Fault injection for the tests: the candidate gets negated weights, so that it must fail.
#[derive(Clone, Copy, Debug, Default)]
pub struct SelfCheckOptions {
    /// Negate the candidate's weights.
    pub corrupt_candidate: bool,
}

/// One shape class's comparison.
#[derive(Clone, Debug)]
pub struct ShapeCheck {
    /// The shape class (`1x1`, `3x3 s1`, `3x3 s2`).
    pub shape: &'static str,
    /// max |candidate − plain|.
    pub max_err: f32,
    /// The allowed error: [`F16_TOLERANCE`] · (1 + max |plain|).
    pub tolerance: f32,
}

impl ShapeCheck {
    /// Within the tolerance (and not NaN).
    pub fn passed(&self) -> bool {
        self.max_err <= self.tolerance
    }
}

/// The outcome of a self-check on one adapter.
#[derive(Clone, Debug)]
pub struct SelfCheck {
    /// Adapter name.
    pub adapter: String,
    /// Driver name and version.
    pub driver: String,
    /// Per shape class.
    pub shapes: Vec<ShapeCheck>,
}

impl SelfCheck {
    /// Every shape class agreed.
    pub fn passed(&self) -> bool {
        self.shapes.iter().all(ShapeCheck::passed)
    }

    /// The fallback warning (one line naming the adapter and driver), when a shape disagreed.
    pub fn warning(&self) -> Option<String> {
        let bad = self.shapes.iter().find(|s| !s.passed())?;
        Some(format!(
            "warning: cooperative-matrix conv disabled on {} (driver {}): self-check {} max|err| {:.3e} > tolerance {:.3e}; using the plain conv kernel",
            self.adapter, self.driver, bad.shape, bad.max_err, bad.tolerance
        ))
    }
}

/// Runs `candidate` and `plain` on one small convolution per shape class (bias, residual and
/// LeakyReLU on, f16-rounded data) and compares the outputs within [`F16_TOLERANCE`].
pub fn self_check(
    ctx: &GpuContext,
    candidate: &dyn ConvKernel,
    plain: &ConvPipelines,
    opts: SelfCheckOptions,
) -> Result<SelfCheck> {
    let (adapter, driver) = adapter_and_driver(ctx);
    let shapes = SELF_CHECK_SHAPES
        .iter()
        .enumerate()
        .map(|(i, &shape)| check_shape(ctx, candidate, plain, shape, i as u64, opts))
        .collect::<Result<Vec<_>>>()?;
    Ok(SelfCheck {
        adapter,
        driver,
        shapes,
    })
}

type Shape = (&'static str, usize, usize, usize, usize, usize, usize);

fn check_shape(
    ctx: &GpuContext,
    candidate: &dyn ConvKernel,
    plain: &ConvPipelines,
    (shape, cin, cout, k, s, h, w): Shape,
    seed: u64,
    opts: SelfCheckOptions,
) -> Result<ShapeCheck> {
    let p = plain.precision();
    let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = |n: usize, scale: f32| -> Vec<f32> {
        (0..n)
            .map(|_| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                let v = ((rng >> 40) as f32 / (1u64 << 23) as f32 - 1.0) * scale;
                half::f16::from_f32(v).to_f32()
            })
            .collect()
    };
    let (oh, ow) = (conv_out_size(h, k, s), conv_out_size(w, k, s));
    let input = next(cin * h * w, 1.0);
    let weight = next(cout * cin * k * k, 1.0 / ((cin * k * k) as f32).sqrt());
    let bias = next(cout, 0.5);
    let residual = next(cout * oh * ow, 1.0);
    let run = |kernel: &dyn ConvKernel, weight: &[f32]| -> Result<Vec<f32>> {
        let wts = ConvWeights::upload(ctx, p, weight, Some(&bias), cout, cin, k)?;
        run_once(ctx, kernel, &wts, (&input, h, w), &residual, s)
    };
    let reference = run(plain, &weight)?;
    let cand_weight: Vec<f32> = if opts.corrupt_candidate {
        weight.iter().map(|v| -v).collect()
    } else {
        weight.clone()
    };
    let got = run(candidate, &cand_weight)?;
    let scale = reference.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let max_err = got
        .iter()
        .zip(&reference)
        .map(|(a, b)| (a - b).abs())
        .fold(
            0.0f32,
            |m, e| if e.is_nan() { f32::INFINITY } else { m.max(e) },
        );
    Ok(ShapeCheck {
        shape,
        max_err,
        tolerance: F16_TOLERANCE * (1.0 + scale),
    })
}

/// One conv of planar `input` (`h`×`w`) with bias, `residual` and LeakyReLU, on the GPU; returns the
/// planar output.
pub fn run_once(
    ctx: &GpuContext,
    kernel: &dyn ConvKernel,
    weights: &ConvWeights,
    (input, h, w): (&[f32], usize, usize),
    residual: &[f32],
    stride: usize,
) -> Result<Vec<f32>> {
    let p = kernel.precision();
    let (cin, cout, k) = (weights.cin(), weights.cout(), weights.kernel());
    let (oh, ow) = (conv_out_size(h, k, stride), conv_out_size(w, k, stride));
    let inp = upload_blocked(ctx, "self-check input", p, &to_blocked(input, cin, h, w));
    let res = upload_blocked(
        ctx,
        "self-check residual",
        p,
        &to_blocked(residual, cout, oh, ow),
    );
    let floats = cout.div_ceil(4) * 4 * oh * ow;
    let out = upload_blocked(ctx, "self-check output", p, &vec![0.0; floats]);
    let call = kernel.prepare(
        ctx,
        weights,
        &ConvArgs {
            input: &inp,
            in_channels: (0, cin),
            in_h: h,
            in_w: w,
            output: &out,
            out_channels: (0, cout),
            residual: Some(&res),
            stride,
            leaky: true,
            accumulate: false,
            epilogue: true,
        },
    )?;
    ctx.submit_pass("conv self-check", |pass| call.encode(pass));
    let blocked = read_blocked(ctx, p, &out, floats)?;
    Ok(from_blocked(&blocked, cout, oh, ow))
}

/// The conv kernel a device uses after [`select`].
#[derive(Debug)]
pub enum Selected {
    /// The tensor-core kernel (its self-check passed).
    Coop(ConvCoop),
    /// The plain kernel: why the other is not used.
    Plain(String),
}

/// Self-check results by adapter and precision: the check runs before first use on an adapter only.
static CHECKED: Mutex<Option<HashMap<(String, Precision), bool>>> = Mutex::new(None);

/// Whether [`crate::gpu::conv::ConvVariant::Coop`] can run on `ctx` with `precision` activations:
/// cooperative matrices are available and [`select`] chose them (its self-check passed).
pub fn usable(ctx: &GpuContext, precision: Precision) -> bool {
    availability(ctx).is_ok() && matches!(select(ctx, precision), Ok(Selected::Coop(_)))
}

/// Chooses the conv kernel for `ctx`: the cooperative-matrix one where it is available and its
/// self-check (run once per adapter and precision) passed, else the plain one. A failed self-check
/// prints one warning naming the adapter and driver.
pub fn select(ctx: &GpuContext, precision: Precision) -> Result<Selected> {
    let coop = match ConvCoop::new(ctx, precision) {
        Ok(c) => c,
        Err(e) => return Ok(Selected::Plain(e.to_string())),
    };
    let key = (ctx.describe(), precision);
    let known = CHECKED
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .get_or_insert_with(HashMap::new)
        .get(&key)
        .copied();
    let passed = match known {
        Some(p) => p,
        None => {
            let plain = ConvPipelines::new(ctx, precision)?;
            let (chosen, _) = select_with(ctx, coop, &plain, SelfCheckOptions::default())?;
            let passed = matches!(chosen, Selected::Coop(_));
            CHECKED
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get_or_insert_with(HashMap::new)
                .insert(key, passed);
            return Ok(chosen);
        }
    };
    Ok(if passed {
        Selected::Coop(coop)
    } else {
        Selected::Plain("its self-check failed on this adapter".into())
    })
}

/// [`select`]'s decision for a given candidate (the tests pass the emulated kernel or inject a
/// fault): runs [`self_check`], prints the warning and falls back when it fails.
pub fn select_with(
    ctx: &GpuContext,
    candidate: ConvCoop,
    plain: &ConvPipelines,
    opts: SelfCheckOptions,
) -> Result<(Selected, SelfCheck)> {
    let check = self_check(ctx, &candidate, plain, opts)?;
    match check.warning() {
        Some(w) => {
            eprintln!("{w}");
            Ok((Selected::Plain(w), check))
        }
        None => Ok((Selected::Coop(candidate), check)),
    }
}
