//! A convolution kernel as the rest of the GPU executor sees it ([`crate::gpu::shader::kernels::Kernel::Conv`]):
//! one [`ConvShaderFamily`] (a WGSL file and what its prelude, overrides and label are made of,
//! written in the algorithm file that owns the shader) and the [`ConvShaderParams`] it is
//! specialised with. Each algorithm lists the families it owns
//! ([`crate::gpu::conv::algorithm::ConvAlgorithm::shaders`]), so a new variant's kernels are written in its own
//! file and reach the kernel set through its one registry line.
//!
//! A leaf: the families' files import it and `kernels.rs`; it imports neither.

use std::hash::{Hash, Hasher};

use crate::gpu::conv::interface::FLAGS;
use crate::gpu::device::precision::Precision;

/// What one family's kernels are specialised by. A family reads the fields it needs; the others stay
/// at [`ConvShaderParams::of`]'s defaults (so that two equal kernels have equal parameters).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ConvShaderParams {
    /// Kernel side: 1 or 3.
    pub size: u8,
    /// 1 or 2.
    pub stride: u8,
    /// Activation storage.
    pub precision: Precision,
    /// With wgpu's runtime bounds checks.
    pub checked: bool,
    /// The device's fixed subgroup size the kernel is built for (0: none).
    pub subgroup: u8,
}

impl ConvShaderParams {
    /// A `size`×`size` stride-`stride` kernel on `precision`, unchecked, no subgroup size.
    pub fn of(size: usize, stride: usize, precision: Precision) -> ConvShaderParams {
        ConvShaderParams {
            size: size as u8,
            stride: stride as u8,
            precision,
            checked: false,
            subgroup: 0,
        }
    }

    /// With `checked` runtime checks.
    pub fn checked(self, checked: bool) -> ConvShaderParams {
        ConvShaderParams { checked, ..self }
    }

    /// For subgroups of `subgroup` lanes.
    pub fn subgroup(self, subgroup: u32) -> ConvShaderParams {
        ConvShaderParams {
            subgroup: subgroup as u8,
            ..self
        }
    }

    /// `(size, stride)` of every kernel shape the library compiles.
    pub const SHAPES: [(usize, usize); 4] = [(1, 1), (1, 2), (3, 1), (3, 2)];
}

/// The element types of the conv interface's input and output bindings (`conv_io.wgsl`'s `InVec`,
/// `OutVec`).
pub const ACTIVATIONS: &str = "ActVec";
/// See [`ACTIVATIONS`]: the F(4×4) transforms' f32 scratch side.
pub const F32_SCRATCH: &str = "vec4<f32>";

/// One convolution shader and its specialisations: everything `kernels.rs` composes, compiles and
/// labels a conv kernel with. Implemented by the algorithm file that owns the WGSL file.
pub trait ConvShaderFamily: Sync {
    /// Unique among families (the kernel cache's key, with the parameters).
    fn key(&self) -> &'static str;

    /// The kernel's name (the exporter's `name`; families of one WGSL body may share it).
    fn name(&self) -> &'static str;

    /// Every specialisation the library compiles (what `Kernel::all` lists).
    fn all(&self) -> Vec<ConvShaderParams>;

    /// Root files in `shaders/` (each with its imports; the last is the kernel's own).
    fn roots(&self) -> &'static [&'static str];

    /// Constants generated into the prelude, besides the conv interface's flags.
    fn shared_constants(&self, p: &ConvShaderParams) -> Vec<(&'static str, u32)>;

    /// Invocations per workgroup.
    fn invocations(&self, p: &ConvShaderParams) -> u32;

    /// Override constants the pipeline is created with.
    fn constants(&self, _p: &ConvShaderParams) -> Vec<(&'static str, f64)> {
        vec![]
    }

    /// The runtime checks wgpu compiles in (unchecked only where the shader clamps every index).
    fn runtime_checks(&self, p: &ConvShaderParams) -> wgpu::ShaderRuntimeChecks {
        if p.checked {
            wgpu::ShaderRuntimeChecks::checked()
        } else {
            wgpu::ShaderRuntimeChecks::unchecked()
        }
    }

    /// The pipeline label.
    fn label(&self, p: &ConvShaderParams) -> String;

    /// The kernel's identity as the exported plan and the kernel set spell it (`Kernel`'s `Debug`,
    /// e.g. `Conv { size: 1, stride: 1, precision: F32, checked: false, tile: Wide }`: the spelling of
    /// when each conv kernel was a variant of `Kernel`, kept so that exported plans do not change).
    fn identity(&self, p: &ConvShaderParams) -> String;

    /// `InVec` and `OutVec`: the activations on both sides, unless the kernel has a scratch side.
    fn io(&self) -> (&'static str, &'static str) {
        (ACTIVATIONS, ACTIVATIONS)
    }

    /// The activation precision (f16-arithmetic kernels are f16 whatever `p` says).
    fn precision(&self, p: &ConvShaderParams) -> Precision {
        p.precision
    }
}

/// ` checked` for checked kernels (the labels' suffix).
pub fn checked_suffix(p: &ConvShaderParams) -> &'static str {
    if p.checked {
        " checked"
    } else {
        ""
    }
}

/// A convolution kernel: its family and specialisation.
#[derive(Clone, Copy)]
pub struct ConvShader {
    /// The shader.
    pub family: &'static dyn ConvShaderFamily,
    /// Its specialisation.
    pub params: ConvShaderParams,
}

impl ConvShader {
    /// `family` specialised with `params`.
    pub fn new(family: &'static dyn ConvShaderFamily, params: ConvShaderParams) -> ConvShader {
        ConvShader { family, params }
    }

    /// Every constant of the prelude: the family's and the conv interface's flags.
    pub fn shared_constants(&self) -> Vec<(&'static str, u32)> {
        let mut out = self.family.shared_constants(&self.params);
        out.extend(FLAGS);
        out
    }
}

impl PartialEq for ConvShader {
    fn eq(&self, other: &ConvShader) -> bool {
        self.family.key() == other.family.key() && self.params == other.params
    }
}

impl Eq for ConvShader {}

impl Hash for ConvShader {
    fn hash<H: Hasher>(&self, state: &mut H) {
        self.family.key().hash(state);
        self.params.hash(state);
    }
}

impl std::fmt::Debug for ConvShader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.family.identity(&self.params))
    }
}
