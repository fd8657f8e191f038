//! The convolution on cooperative matrices (tensor cores, `coop-64x64`): `shaders/conv_coop.wgsl`,
//! an implicit GEMM with f16 A/B fragments, f32 accumulation and the same fused epilogue as
//! `shaders/conv.wgsl`, on the same tensors, packed weights (the direct layout) and bind-group
//! layout.
//!
//! It is offered only where [`availability`] finds a matching configuration (16×16×16, f16 A/B, f32
//! C, a fixed subgroup size of 32 or 64). Drivers have shipped broken cooperative matrices, so before
//! first use on a device [`select`] runs [`self_check`] (one small convolution per shape class on
//! both kernels, compared within the f16 tolerance) and records the outcome on the context; a failed
//! check prints one warning naming the adapter and driver, and the variant's calls then run the
//! plain kernel on the same weights. Asking whether the variant is available runs nothing.
//!
//! The fragment operations live in `shaders/conv_coop_frag.wgsl`; `conv_coop_frag_emulated.wgsl`
//! defines them in plain WGSL, so that [`ConvCoop::new_emulated`] runs the rest of the kernel on any
//! device with subgroups and f16 (lavapipe), where the tests compare it with the CPU twin.

use std::sync::OnceLock;

use crate::gpu::conv::algorithm::{prepare_with, with_plan, CallPlan, ConvAlgorithm, ConvEnv, WeightLayout};
use crate::gpu::conv::call::{invalid, ConvArgs, ConvCall, ConvKernel, ConvRequest};
use crate::gpu::conv::algo::direct;
use crate::gpu::conv::interface::{COOP_STEP_K, COOP_TILE_CHANNELS, COOP_TILE_PIXELS};
use crate::gpu::conv::family::{ConvShader, ConvShaderFamily, ConvShaderParams};
use crate::model::shape::{conv_out_size, ConvShape};
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::{from_blocked, pack_weights, read_blocked, to_blocked, upload_blocked};
use crate::gpu::conv::weights::{ConvWeights, LayerWeights};
use crate::error::{Error, Result};
use crate::gpu::shader::kernels::{Kernel, WORKGROUP};
use crate::gpu::device::precision::Precision;
use crate::gpu::GpuContext;

/// Output pixels per workgroup tile (`CBM` in the shader).
pub const TILE_PIXELS: usize = COOP_TILE_PIXELS;
/// Output channels per workgroup tile (`CBN`).
pub const TILE_CHANNELS: usize = COOP_TILE_CHANNELS;
/// K (tap × input channel) per step: 8 input channel blocks of one tap (`CKS`).
pub const STEP_K: usize = COOP_STEP_K;
/// The f16 tolerance of `fidnet verify`: outputs agree when max |a − b| ≤ tol · (1 + max |b|).
pub const F16_TOLERANCE: f32 = 5e-2;

#[allow(non_upper_case_globals)]
impl ConvVariant {
    /// `conv_coop.wgsl` on cooperative matrices (f16 A/B, f32 sums), with the direct weight layout
    /// (f16 activations only: its f16 products are within f16's tolerance, not f32's).
    pub const Coop: ConvVariant = ConvVariant::named("coop-64x64");
}

/// The `coop-64x64` algorithm.
pub(crate) struct Coop;

pub(crate) static COOP: Coop = Coop;

impl ConvAlgorithm for Coop {
    fn variant(&self) -> ConvVariant {
        ConvVariant::Coop
    }

    fn supports_precision(&self, precision: Precision) -> bool {
        precision == Precision::F16
    }

    /// Cooperative matrices are available and the self-check has not failed on this context.
    fn runs_on(&self, ctx: &GpuContext) -> bool {
        availability(ctx).is_ok() && ctx.coop_self_check(Precision::F16) != Some(false)
    }

    fn layout(&self) -> WeightLayout {
        WeightLayout::Direct
    }

    fn pack(&self, l: &LayerWeights<'_>) -> Vec<f32> {
        pack_weights(l.weight_oihw, l.cout, l.cin, l.kernel)
    }

    fn shaders(&self) -> Vec<&'static dyn ConvShaderFamily> {
        vec![&NATIVE, &EMULATED]
    }

    fn kernels(&self, env: &ConvEnv<'_>, k: usize, stride: usize) -> Result<Vec<Kernel>> {
        let config = availability(env.ctx).map_err(invalid)?;
        Ok(vec![coop_kernel(
            env.precision,
            config.subgroup,
            false,
            k,
            stride,
        )])
    }

    /// The tensor-core kernel once [`select`] chose it, else the plain kernel on the same weights.
    fn dispatches(&self, plan: &CallPlan<'_>) -> Result<ConvCall> {
        match select(plan.env.ctx, plan.env.precision)? {
            Selected::Coop(coop) => coop.dispatches(plan),
            Selected::Plain(_) => direct::WIDE.dispatches(plan),
        }
    }
}

/// `conv_coop.wgsl` for `kernel` × `stride` with `precision` activations, its fragments assigned
/// for `subgroup` lanes, on cooperative matrices or (`emulated`) their plain-WGSL twin.
pub fn coop_kernel(
    precision: Precision,
    subgroup: u32,
    emulated: bool,
    kernel: usize,
    stride: usize,
) -> Kernel {
    let shader = if emulated { &EMULATED } else { &NATIVE };
    let params = ConvShaderParams::of(kernel, stride, precision).subgroup(subgroup);
    Kernel::Conv(ConvShader::new(shader, params))
}

/// `conv_coop.wgsl` with the fragment operations of cooperative matrices or of their emulation
/// (the test twin on devices without them).
pub(crate) struct CoopShader {
    emulated: bool,
}

static NATIVE: CoopShader = CoopShader { emulated: false };
static EMULATED: CoopShader = CoopShader { emulated: true };

impl ConvShaderFamily for CoopShader {
    fn key(&self) -> &'static str {
        if self.emulated {
            "conv_coop emulated"
        } else {
            "conv_coop"
        }
    }

    fn name(&self) -> &'static str {
        "conv_coop"
    }

    fn all(&self) -> Vec<ConvShaderParams> {
        let subgroups: &[u32] = if self.emulated { &[32] } else { &[32, 64] };
        let mut out = vec![];
        for precision in [Precision::F32, Precision::F16] {
            for (size, stride) in ConvShaderParams::SHAPES {
                for &subgroup in subgroups {
                    out.push(ConvShaderParams::of(size, stride, precision).subgroup(subgroup));
                }
            }
        }
        out
    }

    /// The body expects the fragment operations from one of two files.
    fn roots(&self) -> &'static [&'static str] {
        if self.emulated {
            &["conv_coop_frag_emulated.wgsl", "conv_coop.wgsl"]
        } else {
            &["conv_coop_frag.wgsl", "conv_coop.wgsl"]
        }
    }

    fn shared_constants(&self, _p: &ConvShaderParams) -> Vec<(&'static str, u32)> {
        vec![
            ("CBM", COOP_TILE_PIXELS as u32),
            ("CBN", COOP_TILE_CHANNELS as u32),
            ("CKS", COOP_STEP_K as u32),
        ]
    }

    fn invocations(&self, _p: &ConvShaderParams) -> u32 {
        WORKGROUP
    }

    fn constants(&self, p: &ConvShaderParams) -> Vec<(&'static str, f64)> {
        vec![
            ("KSIZE", f64::from(p.size)),
            ("STRIDE", f64::from(p.stride)),
            ("FPS", f64::from(p.subgroup / 16)),
        ]
    }

    fn runtime_checks(&self, _p: &ConvShaderParams) -> wgpu::ShaderRuntimeChecks {
        wgpu::ShaderRuntimeChecks::checked()
    }

    fn identity(&self, p: &ConvShaderParams) -> String {
        let (size, stride, precision, subgroup) = (p.size, p.stride, p.precision, p.subgroup);
        let emulated = self.emulated;
        format!("ConvCoop {{ size: {size}, stride: {stride}, precision: {precision:?}, subgroup: {subgroup}, emulated: {emulated} }}")
    }

    fn label(&self, p: &ConvShaderParams) -> String {
        let (size, stride, precision, sg) = (p.size, p.stride, p.precision, p.subgroup);
        let emulated = if self.emulated { " emulated" } else { "" };
        format!("conv_coop k{size} s{stride} {precision:?} sg{sg}{emulated}")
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

/// A throw-away environment (no runtime checks, its own scratch) for `f`.
fn in_env<T>(ctx: &GpuContext, precision: Precision, f: impl FnOnce(&ConvEnv<'_>) -> T) -> T {
    let scratch = OnceLock::new();
    f(&ConvEnv {
        ctx,
        precision,
        checked: false,
        scratch: &scratch,
    })
}

/// The plain kernel (`direct-128x128`) as a [`ConvKernel`]: the self-check's reference.
struct Plain(Precision);

impl ConvKernel for Plain {
    fn precision(&self) -> Precision {
        self.0
    }
    fn prepare_in(&self, ctx: &GpuContext, call: ConvRequest<'_>) -> Result<ConvCall> {
        in_env(ctx, self.0, |env| prepare_with(&direct::WIDE, env, &call))
    }
}

/// The cooperative-matrix conv for one precision and device (its pipelines are compiled when it is
/// made, through the context's cache).
#[derive(Debug)]
pub struct ConvCoop {
    precision: Precision,
    emulated: bool,
    subgroup: u32,
}

impl ConvKernel for ConvCoop {
    fn precision(&self) -> Precision {
        self.precision
    }

    /// The plain kernel's arguments and checks, on weights in the direct layout.
    fn prepare_in(&self, ctx: &GpuContext, call: ConvRequest<'_>) -> Result<ConvCall> {
        let variant = call.weights.variant();
        if !variant.direct_layout() {
            return Err(invalid(format!(
                "conv_coop: weights packed for {}, not the direct layout",
                variant.name()
            )));
        }
        in_env(ctx, self.precision, |env| {
            with_plan(env, &call, |plan| self.dispatches(plan))
        })
    }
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
        for (k, s) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
            ctx.kernel(coop_kernel(precision, subgroup, emulated, k, s))?;
        }
        Ok(ConvCoop {
            precision,
            emulated,
            subgroup,
        })
    }

    /// True for the plain-WGSL twin.
    pub fn is_emulated(&self) -> bool {
        self.emulated
    }

    fn dispatches(&self, plan: &CallPlan<'_>) -> Result<ConvCall> {
        let k = plan.weights.kernel();
        let kernel = coop_kernel(
            self.precision,
            self.subgroup,
            self.emulated,
            k,
            plan.spec.stride,
        );
        // K-steps of STEP_K input channels (8 blocks) of one tap.
        plan.implicit_gemm(kernel, (TILE_PIXELS, TILE_CHANNELS), STEP_K / 4)
    }
}

/// The self-check's convolutions, one per shape class.
pub const SELF_CHECK_SHAPES: [(&str, ConvShape); 3] = [
    ("1x1", shape(40, 72, 1, 1, 9, 23)),
    ("3x3 s1", shape(24, 72, 3, 1, 9, 23)),
    ("3x3 s2", shape(24, 40, 3, 2, 13, 21)),
];

const fn shape(
    cin: usize,
    cout: usize,
    kernel: usize,
    stride: usize,
    in_h: usize,
    in_w: usize,
) -> ConvShape {
    ConvShape {
        cin,
        cout,
        kernel,
        stride,
        in_h,
        in_w,
    }
}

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
    plain: &dyn ConvKernel,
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

fn check_shape(
    ctx: &GpuContext,
    candidate: &dyn ConvKernel,
    plain: &dyn ConvKernel,
    (name, s): (&'static str, ConvShape),
    seed: u64,
    opts: SelfCheckOptions,
) -> Result<ShapeCheck> {
    let mut next = f16_data(seed);
    let input = next(s.input_len(), 1.0);
    let weight = next(s.weight_len(), 1.0 / ((s.cin * s.taps()) as f32).sqrt());
    let bias = next(s.cout, 0.5);
    let residual = next(s.output_len(), 1.0);
    let run = |kernel: &dyn ConvKernel, weight: &[f32]| -> Result<Vec<f32>> {
        let layer = LayerWeights {
            weight_oihw: weight,
            bias: Some(&bias),
            cout: s.cout,
            cin: s.cin,
            kernel: s.kernel,
        };
        let packed = pack_weights(weight, s.cout, s.cin, s.kernel);
        let p = plain.precision();
        let wts = ConvWeights::from_packed(ctx, p, ConvVariant::Direct, &layer, &packed)?;
        let input = (input.as_slice(), s.in_h, s.in_w);
        run_once(ctx, kernel, &wts, input, &residual, s.stride)
    };
    let reference = run(plain, &weight)?;
    let sign = if opts.corrupt_candidate { -1.0 } else { 1.0 };
    let got = run(
        candidate,
        &weight.iter().map(|v| sign * v).collect::<Vec<_>>(),
    )?;
    if got.len() != reference.len() {
        return Err(invalid(format!(
            "self-check {name}: {} outputs against {}",
            got.len(),
            reference.len()
        )));
    }
    let scale = reference.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let max_err = got.iter().zip(&reference).map(|(a, b)| (a - b).abs());
    let max_err = max_err.fold(
        0.0f32,
        |m, e| if e.is_nan() { f32::INFINITY } else { m.max(e) },
    );
    Ok(ShapeCheck {
        shape: name,
        max_err,
        tolerance: F16_TOLERANCE * (1.0 + scale),
    })
}

/// Deterministic f16-representable data (xorshift64): `next(n, scale)` gives `n` values in
/// `[-scale, scale)`.
fn f16_data(seed: u64) -> impl FnMut(usize, f32) -> Vec<f32> {
    let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    move |n, scale| {
        (0..n)
            .map(|_| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                let v = ((rng >> 40) as f32 / (1u64 << 23) as f32 - 1.0) * scale;
                half::f16::from_f32(v).to_f32()
            })
            .collect()
    }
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

/// Whether [`ConvVariant::Coop`] can run on `ctx` with `precision` activations: cooperative
/// matrices are available and the self-check has not failed on this context (runs nothing).
pub fn usable(ctx: &GpuContext, precision: Precision) -> bool {
    ConvVariant::Coop.available_on(ctx, precision)
}

/// Chooses the conv kernel for `ctx`: the cooperative-matrix one where it is available and its
/// self-check (run once per context's device and precision, the outcome kept on the context)
/// passed, else the plain one. A failed self-check prints one warning naming the adapter and driver.
pub fn select(ctx: &GpuContext, precision: Precision) -> Result<Selected> {
    let coop = match ConvCoop::new(ctx, precision) {
        Ok(c) => c,
        Err(e) => return Ok(Selected::Plain(e.to_string())),
    };
    match ctx.coop_self_check(precision) {
        Some(true) => Ok(Selected::Coop(coop)),
        Some(false) => Ok(Selected::Plain(
            "its self-check failed on this adapter".into(),
        )),
        None => {
            let (chosen, _) = select_with(ctx, coop, SelfCheckOptions::default())?;
            ctx.record_coop_self_check(precision, matches!(chosen, Selected::Coop(_)));
            Ok(chosen)
        }
    }
}

/// [`select`]'s decision for a given candidate (the tests pass the emulated kernel or inject a
/// fault): runs [`self_check`] against the plain kernel, prints the warning and falls back when it
/// fails.
pub fn select_with(
    ctx: &GpuContext,
    candidate: ConvCoop,
    opts: SelfCheckOptions,
) -> Result<(Selected, SelfCheck)> {
    let plain = Plain(candidate.precision);
    let check = self_check(ctx, &candidate, &plain, opts)?;
    match check.warning() {
        Some(w) => {
            eprintln!("{w}");
            Ok((Selected::Plain(w), check))
        }
        None => Ok((Selected::Coop(candidate), check)),
    }
}
