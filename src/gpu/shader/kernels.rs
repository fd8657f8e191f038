//! The closed set of GPU kernels and how their WGSL is composed.
//!
//! Each [`Kernel`] names its root file(s) in `shaders/`, its override specialisation, entry point,
//! precision and bindings. Its source is composed without editing any text:
//! - each WGSL file declares what it needs in header lines, `//! import other.wgsl` (resolved
//!   depth-first, each file once, imports before importers) and `//! enable f16` (hoisted to the top,
//!   as WGSL requires of directives);
//! - a generated prelude, written from Rust constants, comes first: the activation types
//!   (`alias ActVec = vec4<f16>;` and the conv interface's `InVec` / `OutVec`), the epilogue flags and
//!   the host constants (tile sizes, limits) — defined once, here or in the leaf modules named below.
//!
//! `FIDNET_DUMP_SHADERS=dir` writes every composed source as it is compiled (`dir/<label>.wgsl`).
//! The pipeline cache on the context compiles each kernel once per device (`crate::gpu::device::compile`).

use std::collections::HashMap;
use std::sync::Mutex;

use crate::gpu::conv::interface::BINDINGS;
use crate::gpu::conv::family::ConvShader;
use crate::gpu::network::plan::FID_SOURCES;
use crate::gpu::train::kernels::TrainKernel;
use crate::gpu::device::precision::Precision;
use crate::error::{Error, Result};
use crate::stages::projection::NOT_PROJECTED;

/// `(name, text)` of one file in `shaders/`.
macro_rules! shader {
    ($name:literal) => {
        ($name, include_str!(concat!("../../../shaders/", $name)))
    };
}

/// Every WGSL file, by name (what `//! import` lines and [`Kernel::roots`] name).
const FILES: [(&str, &str); 72] = [
    shader!("argmax.wgsl"),
    shader!("blur7.wgsl"),
    shader!("conv.wgsl"),
    shader!("conv_coop.wgsl"),
    shader!("conv_coop_frag.wgsl"),
    shader!("conv_coop_frag_emulated.wgsl"),
    shader!("conv_io.wgsl"),
    shader!("conv_subgroup.wgsl"),
    shader!("conv_taps.wgsl"),
    shader!("conv_winograd.wgsl"),
    shader!("conv_winograd_f16.wgsl"),
    shader!("conv_winograd_reg.wgsl"),
    shader!("copy_rows.wgsl"),
    shader!("exact_f32.wgsl"),
    shader!("fid_upsample_add.wgsl"),
    shader!("fill_lookup.wgsl"),
    shader!("fill_rows.wgsl"),
    shader!("fill_seeds.wgsl"),
    shader!("fill_table.wgsl"),
    shader!("gather_pixels.wgsl"),
    shader!("knn.wgsl"),
    shader!("nla.wgsl"),
    shader!("normals.wgsl"),
    shader!("pack_input.wgsl"),
    shader!("project_points.wgsl"),
    shader!("projection_params.wgsl"),
    shader!("winograd_f2.wgsl"),
    shader!("winograd_f2_tiles.wgsl"),
    shader!("winograd_f4_input.wgsl"),
    shader!("winograd_f4_output.wgsl"),
    shader!("winograd_f4_slab.wgsl"),
    shader!("zbuffer_resolve.wgsl"),
    shader!("train/adamw.wgsl"),
    shader!("train/add_into.wgsl"),
    shader!("train/bn_common.wgsl"),
    shader!("train/bn_grad_merge.wgsl"),
    shader!("train/bn_grad_tiles.wgsl"),
    shader!("train/bn_input_grad.wgsl"),
    shader!("train/bn_normalise.wgsl"),
    shader!("train/workgroup_sum.wgsl"),
    shader!("train/bn_running_stats.wgsl"),
    shader!("train/bn_stats_merge.wgsl"),
    shader!("train/bn_stats_tiles.wgsl"),
    shader!("train/channel_slice.wgsl"),
    shader!("train/channel_sum.wgsl"),
    shader!("train/conv_data_grad.wgsl"),
    shader!("train/conv_forward.wgsl"),
    shader!("train/conv_grad.wgsl"),
    shader!("train/conv_weight_grad.wgsl"),
    shader!("train/conv_weight_grad_sum.wgsl"),
    shader!("train/hardest_apply.wgsl"),
    shader!("train/hardest_choose.wgsl"),
    shader!("train/hardest_common.wgsl"),
    shader!("train/hardest_digit.wgsl"),
    shader!("train/hardest_histogram.wgsl"),
    shader!("train/hardest_loss.wgsl"),
    shader!("train/hardest_offsets.wgsl"),
    shader!("train/hardest_ties.wgsl"),
    shader!("train/leaky_relu_backward.wgsl"),
    shader!("train/lovasz_common.wgsl"),
    shader!("train/lovasz_digit_counts.wgsl"),
    shader!("train/lovasz_digits.wgsl"),
    shader!("train/lovasz_errors.wgsl"),
    shader!("train/lovasz_fg_counts.wgsl"),
    shader!("train/lovasz_grad.wgsl"),
    shader!("train/lovasz_loss.wgsl"),
    shader!("train/lovasz_scan.wgsl"),
    shader!("train/lovasz_scatter.wgsl"),
    shader!("train/sgd.wgsl"),
    shader!("train/softmax_backward.wgsl"),
    shader!("train/softmax_cross_entropy.wgsl"),
    shader!("train/upsample_backward.wgsl"),
];

/// Invocations per workgroup of every kernel but two conv tiles ([`Kernel::invocations`])
/// (`@workgroup_size` in each file, the `WG` override of the fill kernels; checked by
/// `tests/shaders_validate.rs`).
pub const WORKGROUP: u32 = 256;

/// Most neighbours the GPU KNN post-processing takes (`MAX_K` in `knn.wgsl`; its per-invocation
/// arrays are this long).
pub const GPU_MAX_KNN_K: usize = 64;

/// `fid_upsample_add.wgsl`'s flag: add the bias.
pub const FID_FLAG_BIAS: u32 = 1;
/// `fid_upsample_add.wgsl`'s flag: LeakyReLU last.
pub const FID_FLAG_LEAKY: u32 = 2;

/// The text of the WGSL file `name`.
pub fn shader_file(name: &str) -> Result<&'static str> {
    FILES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| Error::Internal(format!("no shader file {name}")))
}

/// Every WGSL file's name.
pub fn shader_files() -> impl Iterator<Item = &'static str> {
    FILES.iter().map(|(n, _)| *n)
}

/// The values of a file's `//! <what> VALUE` header lines.
fn declared<'a>(text: &'a str, what: &'a str) -> impl Iterator<Item = &'a str> + 'a {
    text.lines()
        .filter_map(move |l| l.strip_prefix("//! ")?.strip_prefix(what))
        .filter_map(|rest| rest.strip_prefix(' '))
        .map(str::trim)
}

/// The files `roots` need, each once, every file after the files it imports.
pub fn resolve(roots: &[&str]) -> Result<Vec<&'static str>> {
    fn visit(name: &str, stack: &mut Vec<String>, out: &mut Vec<&'static str>) -> Result<()> {
        if out.contains(&name) {
            return Ok(());
        }
        if stack.iter().any(|s| s == name) {
            return Err(Error::Internal(format!(
                "shader import cycle: {} -> {name}",
                stack.join(" -> ")
            )));
        }
        let (file, _) = FILES
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| Error::Internal(format!("no shader file {name}")))?;
        stack.push(name.to_string());
        for import in declared(shader_file(file)?, "import") {
            visit(import, stack, out)?;
        }
        stack.pop();
        out.push(file);
        Ok(())
    }
    let mut out = vec![];
    for root in roots {
        visit(root, &mut vec![], &mut out)?;
    }
    Ok(out)
}

/// One GPU kernel: a WGSL source, its specialisation and precision.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// A convolution kernel: written by the algorithm file that owns its shader (see
    /// [`crate::gpu::conv::family`]).
    Conv(ConvShader),
    /// `pack_input.wgsl`.
    PackInput(Precision),
    /// `fid_upsample_add.wgsl`.
    FidUpsampleAdd(Precision),
    /// `copy_rows.wgsl`.
    CopyRows(Precision),
    /// `argmax.wgsl`.
    Argmax(Precision),
    /// `project_points.wgsl`.
    ProjectPoints,
    /// `zbuffer_resolve.wgsl`.
    ZbufferResolve,
    /// `gather_pixels.wgsl`.
    GatherPixels,
    /// `fill_seeds.wgsl`.
    FillSeeds,
    /// `fill_rows.wgsl`.
    FillRows,
    /// `fill_table.wgsl`.
    FillTable,
    /// `fill_lookup.wgsl`.
    FillLookup,
    /// `blur7.wgsl` along rows.
    Blur7Rows,
    /// `blur7.wgsl` along columns.
    Blur7Cols,
    /// `normals.wgsl`.
    Normals,
    /// `nla.wgsl`, entry `main`.
    Nla,
    /// `nla.wgsl`, entry `x80_image`.
    NlaX80,
    /// `knn.wgsl`.
    Knn,
    /// A training kernel (`shaders/train/`, named in [`crate::gpu::train::kernels`]).
    Train(TrainKernel),
}

impl Kernel {
    /// Every kernel but the convolutions (which [`Kernel::all`], in `conv/registry.rs`, adds from
    /// the conv algorithms' own lists).
    pub fn all_but_conv() -> Vec<Kernel> {
        let mut out = vec![];
        for precision in [Precision::F32, Precision::F16] {
            out.extend([
                Kernel::PackInput(precision),
                Kernel::FidUpsampleAdd(precision),
                Kernel::CopyRows(precision),
                Kernel::Argmax(precision),
            ]);
        }
        out.extend(Self::projection());
        out.extend([Kernel::Nla, Kernel::NlaX80, Kernel::Knn]);
        out.extend(TrainKernel::ALL.map(Kernel::Train));
        out
    }

    /// The projection stage's kernels, in dispatch order.
    pub fn projection() -> [Kernel; 10] {
        [
            Kernel::ProjectPoints,
            Kernel::ZbufferResolve,
            Kernel::GatherPixels,
            Kernel::FillSeeds,
            Kernel::FillRows,
            Kernel::FillTable,
            Kernel::FillLookup,
            Kernel::Blur7Rows,
            Kernel::Blur7Cols,
            Kernel::Normals,
        ]
    }

    /// The kernel's name (also its pipeline label).
    pub fn name(&self) -> &'static str {
        match self {
            Kernel::Conv(c) => c.family.name(),
            Kernel::PackInput(_) => "pack_input",
            Kernel::FidUpsampleAdd(_) => "fid_upsample_add",
            Kernel::CopyRows(_) => "copy_rows",
            Kernel::Argmax(_) => "argmax",
            Kernel::ProjectPoints => "project_points",
            Kernel::ZbufferResolve => "zbuffer_resolve",
            Kernel::GatherPixels => "gather_pixels",
            Kernel::FillSeeds => "fill_seeds",
            Kernel::FillRows => "fill_rows",
            Kernel::FillTable => "fill_table",
            Kernel::FillLookup => "fill_lookup",
            Kernel::Blur7Rows => "blur7_rows",
            Kernel::Blur7Cols => "blur7_cols",
            Kernel::Normals => "normals",
            Kernel::Nla => "nla",
            Kernel::NlaX80 => "nla x80",
            Kernel::Knn => "knn",
            Kernel::Train(t) => t.name(),
        }
    }

    /// The activation precision of a network kernel.
    pub fn precision(&self) -> Option<Precision> {
        match *self {
            Kernel::Conv(c) => Some(c.family.precision(&c.params)),
            Kernel::PackInput(precision)
            | Kernel::FidUpsampleAdd(precision)
            | Kernel::CopyRows(precision)
            | Kernel::Argmax(precision) => Some(precision),
            _ => None,
        }
    }

    /// The kernel's root files in `shaders/` (each with its imports; the last is the kernel's own).
    pub fn roots(&self) -> &'static [&'static str] {
        match self {
            Kernel::Conv(c) => c.family.roots(),
            Kernel::PackInput(_) => &["pack_input.wgsl"],
            Kernel::FidUpsampleAdd(_) => &["fid_upsample_add.wgsl"],
            Kernel::CopyRows(_) => &["copy_rows.wgsl"],
            Kernel::Argmax(_) => &["argmax.wgsl"],
            Kernel::ProjectPoints => &["project_points.wgsl"],
            Kernel::ZbufferResolve => &["zbuffer_resolve.wgsl"],
            Kernel::GatherPixels => &["gather_pixels.wgsl"],
            Kernel::FillSeeds => &["fill_seeds.wgsl"],
            Kernel::FillRows => &["fill_rows.wgsl"],
            Kernel::FillTable => &["fill_table.wgsl"],
            Kernel::FillLookup => &["fill_lookup.wgsl"],
            Kernel::Blur7Rows | Kernel::Blur7Cols => &["blur7.wgsl"],
            Kernel::Normals => &["normals.wgsl"],
            Kernel::Nla | Kernel::NlaX80 => &["nla.wgsl"],
            Kernel::Knn => &["knn.wgsl"],
            Kernel::Train(t) => t.roots(),
        }
    }

    /// Constants the host shares with the kernel, generated into its prelude.
    pub fn shared_constants(&self) -> Vec<(&'static str, u32)> {
        match self {
            Kernel::Conv(c) => c.shared_constants(),
            Kernel::FidUpsampleAdd(_) => vec![
                ("FID_SOURCES", FID_SOURCES as u32),
                ("FID_FLAG_BIAS", FID_FLAG_BIAS),
                ("FID_FLAG_LEAKY", FID_FLAG_LEAKY),
            ],
            Kernel::Knn => vec![("MAX_K", GPU_MAX_KNN_K as u32)],
            Kernel::ProjectPoints => vec![("NOT_PROJECTED", NOT_PROJECTED)],
            Kernel::Train(t) => t.shared_constants(),
            _ => vec![],
        }
    }

    /// Invocations per workgroup: [`WORKGROUP`], except where a conv family says otherwise.
    pub fn invocations(&self) -> u32 {
        match self {
            Kernel::Conv(c) => c.family.invocations(&c.params),
            _ => WORKGROUP,
        }
    }

    /// A convolution kernel: the interface of `conv_io.wgsl` and the shared bind-group layout.
    pub fn is_conv(&self) -> bool {
        matches!(self, Kernel::Conv(_))
    }

    /// The element types of a conv-interface kernel's input and output bindings (`conv_io.wgsl`'s
    /// `InVec`, `OutVec`): the activations, except the F(4×4) transforms' f32 scratch side.
    fn conv_io(&self) -> Option<(&'static str, &'static str)> {
        match self {
            Kernel::Conv(c) => Some(c.family.io()),
            _ => None,
        }
    }

    /// The generated prelude: activation types and host constants.
    pub fn prelude(&self) -> String {
        // The spelling of before the module moved into `shader/`: exported plans stay byte-identical.
        let mut out = format!(
            "// Generated by fidnet::gpu::shader::kernels for {}.\n",
            self.label()
        );
        if let Some(p) = self.precision() {
            out.push_str(&format!("alias ActVec = {};\n", p.wgsl_vec4()));
        }
        if let Some((input, output)) = self.conv_io() {
            out.push_str(&format!(
                "alias InVec = {input};\nalias OutVec = {output};\n"
            ));
        }
        for (name, value) in self.shared_constants() {
            out.push_str(&format!("const {name}: u32 = {value}u;\n"));
        }
        out
    }

    /// The complete WGSL as compiled: the enable directives the files declare (and f16 for f16
    /// activations), the prelude, then every file the roots need, imports first.
    pub fn source(&self) -> String {
        // The roots and their imports are fixed names: a unit test composes every kernel.
        let files = resolve(self.roots()).unwrap_or_default();
        let texts: Vec<&str> = files.iter().filter_map(|f| shader_file(f).ok()).collect();
        let mut enables: Vec<&str> = vec![];
        if self.precision() == Some(Precision::F16) {
            enables.push("f16");
        }
        for t in &texts {
            for e in declared(t, "enable") {
                if !enables.contains(&e) {
                    enables.push(e);
                }
            }
        }
        let mut src: String = enables.iter().map(|e| format!("enable {e};\n")).collect();
        src.push_str(&self.prelude());
        for (name, text) in files.iter().zip(texts) {
            src.push_str(&format!("\n// ---- {name}\n{text}"));
        }
        src
    }

    /// Override constants the pipeline is created with.
    pub fn constants(&self) -> Vec<(&'static str, f64)> {
        match *self {
            Kernel::Conv(c) => c.family.constants(&c.params),
            Kernel::FillSeeds | Kernel::FillRows => vec![("WG", f64::from(WORKGROUP))],
            Kernel::Blur7Rows => vec![("AXIS", 0.0)],
            Kernel::Blur7Cols => vec![("AXIS", 1.0)],
            _ => vec![],
        }
    }

    /// The names of the kernel's bindings (group 0) by binding number, as its WGSL declares them
    /// (checked by `tests/shaders_validate.rs`); the host binds by these names.
    pub fn bindings(&self) -> &'static [&'static str] {
        match self {
            Kernel::Conv(_) => &BINDINGS,
            Kernel::PackInput(_) => &["P", "planar", "blocked"],
            Kernel::FidUpsampleAdd(_) => &["P", "acc", "bias", "src0", "src1", "src2"],
            Kernel::CopyRows(_) => &["P", "src", "dst"],
            Kernel::Argmax(_) => &["P", "logits", "labels"],
            Kernel::ProjectPoints => &[
                "params", "points", "rings", "tables", "pixel", "unproj", "zdepth",
            ],
            Kernel::ZbufferResolve => &["params", "pixel", "unproj", "zdepth", "zidx"],
            Kernel::GatherPixels => &[
                "params",
                "points",
                "unproj",
                "zidx",
                "range_img",
                "idx_img",
                "input",
            ],
            Kernel::FillSeeds => &[
                "params",
                "range_img",
                "dist",
                "labels",
                "vrank",
                "row_totals",
            ],
            Kernel::FillRows => &["params", "row_totals", "row_offsets", "dist", "labels"],
            Kernel::FillTable => &["params", "range_img", "vrank", "row_offsets", "dtable"],
            Kernel::FillLookup => &["params", "labels", "row_offsets", "dtable", "nearest"],
            Kernel::Blur7Rows | Kernel::Blur7Cols => &["params", "src", "dst"],
            Kernel::Normals => &[
                "params",
                "range_img",
                "idx_img",
                "blurred",
                "tables",
                "input",
            ],
            Kernel::Nla | Kernel::NlaX80 => &[
                "params",
                "pixel",
                "unproj",
                "range_img",
                "range80",
                "pred",
                "labels",
                "range80_out",
            ],
            Kernel::Knn => &[
                "params",
                "pixel",
                "unproj",
                "range_img",
                "pred",
                "inv_gauss",
                "labels",
            ],
            Kernel::Train(t) => t.bindings(),
        }
    }

    /// The binding number of `name`.
    pub fn binding(&self, name: &str) -> Result<u32> {
        self.bindings()
            .iter()
            .position(|n| *n == name)
            .map(|i| i as u32)
            .ok_or_else(|| Error::Internal(format!("{} has no binding named {name}", self.name())))
    }

    /// The entry point.
    pub fn entry(&self) -> &'static str {
        match self {
            Kernel::NlaX80 => "x80_image",
            _ => "main",
        }
    }

    /// The runtime checks wgpu compiles into this kernel's module. Two kernels leave some out:
    /// - the unchecked convolution variants (`conv.wgsl`, `conv_winograd*.wgsl`) and
    ///   `conv_subgroup.wgsl` (its private arrays are indexed by constants only) clamp every storage
    ///   index into its bound range and every loop has a uniform finite trip count (see
    ///   `crate::gpu::conv::ConvPipelines::new`);
    /// - `argmax.wgsl` keeps its bounds checks but not naga's loop-bounding counter: its loops run
    ///   ⌈classes / 4⌉ and 4 times, and with that counter lavapipe (Mesa 22.3) kept ~145 KiB per
    ///   dispatch that it never freed, the whole per-frame growth `benches/soak.py` measured.
    pub fn runtime_checks(&self) -> wgpu::ShaderRuntimeChecks {
        match self {
            Kernel::Conv(c) => c.family.runtime_checks(&c.params),
            Kernel::Argmax(_) => wgpu::ShaderRuntimeChecks {
                force_loop_bounding: false,
                ..wgpu::ShaderRuntimeChecks::checked()
            },
            _ => wgpu::ShaderRuntimeChecks::checked(),
        }
    }

    /// The pipeline label.
    pub fn label(&self) -> String {
        match self {
            Kernel::Conv(c) => c.family.label(&c.params),
            k => match k.precision() {
                Some(p) => format!("{} {p:?}", k.name()),
                None => k.name().to_string(),
            },
        }
    }
}

/// The kernel's identity as the exported plan and the kernel set name it: the variant (with its
/// precision), a conv family's own spelling for a convolution ([`crate::gpu::conv::family`]).
impl std::fmt::Debug for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = match self {
            Kernel::Conv(c) => return write!(f, "{c:?}"),
            Kernel::PackInput(p) => return write!(f, "PackInput({p:?})"),
            Kernel::FidUpsampleAdd(p) => return write!(f, "FidUpsampleAdd({p:?})"),
            Kernel::CopyRows(p) => return write!(f, "CopyRows({p:?})"),
            Kernel::Argmax(p) => return write!(f, "Argmax({p:?})"),
            Kernel::ProjectPoints => "ProjectPoints",
            Kernel::ZbufferResolve => "ZbufferResolve",
            Kernel::GatherPixels => "GatherPixels",
            Kernel::FillSeeds => "FillSeeds",
            Kernel::FillRows => "FillRows",
            Kernel::FillTable => "FillTable",
            Kernel::FillLookup => "FillLookup",
            Kernel::Blur7Rows => "Blur7Rows",
            Kernel::Blur7Cols => "Blur7Cols",
            Kernel::Normals => "Normals",
            Kernel::Nla => "Nla",
            Kernel::NlaX80 => "NlaX80",
            Kernel::Knn => "Knn",
            Kernel::Train(t) => return write!(f, "Train({t:?})"),
        };
        f.write_str(name)
    }
}

/// What the context keeps per device, shared by its clones: compiled pipelines by kernel, the conv
/// kernels' shared pipeline layout, and the cooperative-matrix self-check's outcome per precision
/// (see [`crate::gpu::conv::algo::coop::select`]).
#[derive(Debug, Default)]
pub struct PipelineCache {
    pub(crate) pipelines: Mutex<HashMap<Kernel, wgpu::ComputePipeline>>,
    pub(crate) conv_layout: Mutex<Option<wgpu::PipelineLayout>>,
    pub(crate) coop_self_checks: Mutex<HashMap<Precision, bool>>,
}

impl PipelineCache {
    /// An empty cache.
    pub fn new() -> std::sync::Arc<PipelineCache> {
        std::sync::Arc::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kernel_resolves_its_imports_and_every_file_is_used() {
        let mut used = std::collections::HashSet::new();
        for k in Kernel::all() {
            let files = resolve(k.roots()).unwrap_or_else(|e| panic!("{k:?}: {e}"));
            assert_eq!(
                files.last(),
                k.roots().last(),
                "{k:?}: the kernel's file comes last"
            );
            used.extend(files);
        }
        for f in shader_files() {
            assert!(used.contains(f), "{f} is part of no kernel");
        }
        // conv.wgsl → conv_taps.wgsl → conv_io.wgsl, each once, imports first.
        assert_eq!(
            resolve(&["conv.wgsl", "conv_subgroup.wgsl"]).unwrap(),
            [
                "conv_io.wgsl",
                "conv_taps.wgsl",
                "conv.wgsl",
                "conv_subgroup.wgsl"
            ]
        );
        assert!(resolve(&["missing.wgsl"]).is_err());
    }
}
