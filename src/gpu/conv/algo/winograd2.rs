//! Winograd F(2×2, 3×3) fused into one kernel (3×3 stride 1 only): the input transform in the A
//! loads, the output transform and the epilogue after the K loop, the weights transformed once at
//! load ([`pack_winograd_weights`]). Three kernels: `conv_winograd.wgsl` (32 tiles × 32 channels ×
//! 16 positions per workgroup in workgroup memory), `conv_winograd_reg.wgsl` (no workgroup memory,
//! one tile × 8 channels per invocation, uniform weight reads) and, for f16 activations,
//! `conv_winograd_f16.wgsl` (f16 tiles double-buffered, f16 products summed in f32). CPU twin:
//! [`crate::cpu::winograd::conv3x3_winograd_f2`].

use crate::gpu::conv::algorithm::{CallPlan, ConvAlgorithm, ConvEnv, WeightLayout};
use crate::gpu::conv::call::ConvCall;
use crate::gpu::conv::interface::{
    WINOGRAD_CHANNELS, WINOGRAD_REG_CHANNELS, WINOGRAD_REG_TILES, WINOGRAD_TILES,
};
use crate::gpu::conv::family::{checked_suffix, ConvShader, ConvShaderFamily, ConvShaderParams};
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::conv::weights::LayerWeights;
use crate::error::Result;
use crate::gpu::shader::kernels::{Kernel, WORKGROUP};
use crate::gpu::device::precision::Precision;

#[allow(non_upper_case_globals)]
impl ConvVariant {
    /// `conv_winograd.wgsl`: 32 tiles × 32 channels × 16 positions per workgroup.
    pub const Winograd2: ConvVariant = ConvVariant::named("winograd-f2");
    /// `conv_winograd_reg.wgsl`: without workgroup memory, one tile × 8 channels per invocation.
    pub const Winograd2Reg: ConvVariant = ConvVariant::named("winograd-f2-reg");
    /// `conv_winograd_f16.wgsl`: f16 workgroup tiles and f16 products summed into f32 (f16
    /// activations only).
    pub const Winograd2F16: ConvVariant = ConvVariant::named("winograd-f2-f16");
}

/// Which of the three kernels.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Form {
    Fused,
    Registers,
    F16Arithmetic,
}

/// One F(2×2) kernel.
pub(crate) struct WinogradF2 {
    variant: ConvVariant,
    form: Form,
}

pub(crate) static FUSED: WinogradF2 = WinogradF2::new(ConvVariant::Winograd2, Form::Fused);
pub(crate) static REGISTERS: WinogradF2 =
    WinogradF2::new(ConvVariant::Winograd2Reg, Form::Registers);
pub(crate) static F16_ARITHMETIC: WinogradF2 =
    WinogradF2::new(ConvVariant::Winograd2F16, Form::F16Arithmetic);

impl WinogradF2 {
    const fn new(variant: ConvVariant, form: Form) -> WinogradF2 {
        WinogradF2 { variant, form }
    }

    fn kernel(&self, env: &ConvEnv<'_>) -> Kernel {
        let shader = self.shader();
        let params = ConvShaderParams::of(3, 1, shader.precision_of(env.precision));
        Kernel::Conv(ConvShader::new(shader, params.checked(env.checked)))
    }

    fn shader(&self) -> &'static WinogradF2Shader {
        match self.form {
            Form::Fused => &FUSED_SHADER,
            Form::Registers => &REGISTERS_SHADER,
            Form::F16Arithmetic => &F16_SHADER,
        }
    }

    /// 2×2 tiles and output channels per workgroup.
    fn tile(&self) -> (usize, usize) {
        match self.form {
            Form::Fused | Form::F16Arithmetic => (WINOGRAD_TILES, WINOGRAD_CHANNELS),
            Form::Registers => (WINOGRAD_REG_TILES, WINOGRAD_REG_CHANNELS),
        }
    }
}

/// One of the three F(2×2) shaders.
pub(crate) struct WinogradF2Shader(Form);

static FUSED_SHADER: WinogradF2Shader = WinogradF2Shader(Form::Fused);
static REGISTERS_SHADER: WinogradF2Shader = WinogradF2Shader(Form::Registers);
static F16_SHADER: WinogradF2Shader = WinogradF2Shader(Form::F16Arithmetic);

impl WinogradF2Shader {
    /// The activations it stores: f16 for the f16-arithmetic kernel, else `precision`.
    fn precision_of(&self, precision: Precision) -> Precision {
        match self.0 {
            Form::F16Arithmetic => Precision::F16,
            _ => precision,
        }
    }
}

impl ConvShaderFamily for WinogradF2Shader {
    fn key(&self) -> &'static str {
        self.name()
    }

    fn name(&self) -> &'static str {
        match self.0 {
            Form::Fused => "conv_winograd",
            Form::Registers => "conv_winograd_reg",
            Form::F16Arithmetic => "conv_winograd_f16",
        }
    }

    fn all(&self) -> Vec<ConvShaderParams> {
        let precisions = match self.0 {
            Form::F16Arithmetic => &[Precision::F16][..],
            _ => &[Precision::F32, Precision::F16][..],
        };
        let mut out = vec![];
        for &precision in precisions {
            for checked in [false, true] {
                out.push(ConvShaderParams::of(3, 1, precision).checked(checked));
            }
        }
        out
    }

    fn roots(&self) -> &'static [&'static str] {
        match self.0 {
            Form::Fused => &["conv_winograd.wgsl"],
            Form::Registers => &["conv_winograd_reg.wgsl"],
            Form::F16Arithmetic => &["conv_winograd_f16.wgsl"],
        }
    }

    fn shared_constants(&self, _p: &ConvShaderParams) -> Vec<(&'static str, u32)> {
        match self.0 {
            Form::Fused | Form::F16Arithmetic => vec![
                ("WT", WINOGRAD_TILES as u32),
                ("WNB", (WINOGRAD_CHANNELS / 4) as u32),
            ],
            Form::Registers => vec![
                ("WRT", WINOGRAD_REG_TILES as u32),
                ("WRB", (WINOGRAD_REG_CHANNELS / 4) as u32),
            ],
        }
    }

    fn invocations(&self, _p: &ConvShaderParams) -> u32 {
        WORKGROUP
    }

    fn identity(&self, p: &ConvShaderParams) -> String {
        let (precision, checked) = (p.precision, p.checked);
        match self.0 {
            Form::Fused => format!("ConvWinograd {{ precision: {precision:?}, checked: {checked} }}"),
            Form::Registers => {
                format!("ConvWinogradReg {{ precision: {precision:?}, checked: {checked} }}")
            }
            Form::F16Arithmetic => format!("ConvWinogradF16 {{ checked: {checked} }}"),
        }
    }

    fn label(&self, p: &ConvShaderParams) -> String {
        let (precision, checked) = (p.precision, checked_suffix(p));
        match self.0 {
            Form::Fused => format!("conv winograd {precision:?}{checked}"),
            Form::Registers => format!("conv winograd reg {precision:?}{checked}"),
            Form::F16Arithmetic => format!("conv winograd f16-arithmetic{checked}"),
        }
    }

    fn precision(&self, p: &ConvShaderParams) -> Precision {
        self.precision_of(p.precision)
    }
}

impl ConvAlgorithm for WinogradF2 {
    fn variant(&self) -> ConvVariant {
        self.variant
    }

    fn supports(&self, kernel: usize, stride: usize) -> bool {
        kernel == 3 && stride == 1
    }

    fn supports_precision(&self, precision: Precision) -> bool {
        self.form != Form::F16Arithmetic || precision == Precision::F16
    }

    fn layout(&self) -> WeightLayout {
        WeightLayout::WinogradF2
    }

    fn pack(&self, l: &LayerWeights<'_>) -> Vec<f32> {
        pack_winograd_weights(l.weight_oihw, l.cout, l.cin)
    }

    fn shaders(&self) -> Vec<&'static dyn ConvShaderFamily> {
        vec![self.shader()]
    }

    fn kernels(&self, env: &ConvEnv<'_>, _k: usize, _stride: usize) -> Result<Vec<Kernel>> {
        Ok(vec![self.kernel(env)])
    }

    fn dispatches(&self, plan: &CallPlan<'_>) -> Result<ConvCall> {
        let (tiles, channels) = self.tile();
        let d = plan.dims;
        let grid = d.grid(plan.env.max_dim(), d.f2_tiles(), tiles, channels)?;
        // The K loop runs over the input channel blocks, one per step.
        plan.single(self.kernel(plan.env), grid, (d.in_blocks, 1))
    }
}

/// OIHW 3×3 → the Winograd F(2×2, 3×3) layout of `conv_winograd.wgsl`: `U = G g Gᵀ` (in f64, rounded
/// once), row `(f·⌈cin/4⌉ + ci/4)·4 + ci%4` for transform position f < 16, column `co/4`, lane
/// `co%4`; zero for padding channels.
pub fn pack_winograd_weights(weight_oihw: &[f32], cout: usize, cin: usize) -> Vec<f32> {
    use crate::cpu::winograd::{transform_kernel, F2};
    let (cbw, cols) = (cin.div_ceil(4), cout.div_ceil(4) * 4);
    let mut packed = vec![0.0f32; 16 * cbw * 4 * cols];
    for co in 0..cout {
        for ci in 0..cin {
            let g = &weight_oihw[(co * cin + ci) * 9..][..9];
            let u = transform_kernel::<F2>(g);
            for (f, &v) in u[..16].iter().enumerate() {
                let row = (f * cbw + ci / 4) * 4 + ci % 4;
                packed[row * cols + co] = v as f32;
            }
        }
    }
    packed
}
