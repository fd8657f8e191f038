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
//! The pipeline cache on the context compiles each kernel once per device (`super::compile`).

use std::collections::HashMap;
use std::sync::Mutex;

use super::conv::interface::{
    DirectTile, BINDINGS, COOP_STEP_K, COOP_TILE_CHANNELS, COOP_TILE_PIXELS, F4_OUT_TILE, FLAGS,
    SUBGROUP_BLOCKS, SUBGROUP_LANE_PIXELS, SUBGROUP_SIZES, TILE_PIXELS, WINOGRAD_CHANNELS,
    WINOGRAD_REG_CHANNELS, WINOGRAD_REG_TILES, WINOGRAD_TILES,
};
use super::plan::FID_SOURCES;
use super::precision::Precision;
use crate::error::{Error, Result};
use crate::projection::NOT_PROJECTED;

/// `(name, text)` of one file in `shaders/`.
macro_rules! shader {
    ($name:literal) => {
        ($name, include_str!(concat!("../../shaders/", $name)))
    };
}

/// Every WGSL file, by name (what `//! import` lines and [`Kernel::roots`] name).
const FILES: [(&str, &str); 32] = [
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

/// The element types of a conv-interface kernel's input and output bindings.
struct ConvIo {
    input: &'static str,
    output: &'static str,
}

/// One GPU kernel: a WGSL source, its specialisation and precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// `conv.wgsl`: `size`×`size` kernel (1 or 3), stride 1 or 2; `checked` keeps wgpu's runtime
    /// bounds checks (the default pipeline is created without them, see [`super::conv::ConvPipelines`]).
    Conv {
        /// 1 or 3.
        size: u8,
        /// 1 or 2.
        stride: u8,
        /// Activation storage.
        precision: Precision,
        /// With wgpu's runtime checks.
        checked: bool,
        /// The workgroup and register tile (`ConvVariant::Direct`, `Direct64`, `Direct32`,
        /// `Direct16x8`).
        tile: DirectTile,
    },
    /// `conv_subgroup.wgsl`: `size`, `stride`, `precision` as for `Conv`, one subgroup of `subgroup`
    /// lanes (the device's fixed size: 8, 16, 32 or 64) per workgroup, weights shared by shuffles.
    ConvSubgroup {
        /// 1 or 3.
        size: u8,
        /// 1 or 2.
        stride: u8,
        /// Activation storage.
        precision: Precision,
        /// The device's subgroup size.
        subgroup: u8,
    },
    /// `conv_winograd.wgsl`: 3×3 stride 1 by Winograd F(2×2, 3×3); `checked` as for `Conv`.
    ConvWinograd {
        /// Activation storage.
        precision: Precision,
        /// With wgpu's runtime checks.
        checked: bool,
    },
    /// `conv_winograd_reg.wgsl`: as `ConvWinograd`, register-resident.
    ConvWinogradReg {
        /// Activation storage.
        precision: Precision,
        /// With wgpu's runtime checks.
        checked: bool,
    },
    /// `conv_winograd_f16.wgsl`: as `ConvWinograd` with f16 arithmetic (f16 activations only).
    ConvWinogradF16 {
        /// With wgpu's runtime checks.
        checked: bool,
    },
    /// `conv_coop.wgsl` on cooperative matrices (see [`super::conv::coop`]): `size`, `stride` and
    /// `precision` as for `Conv`; `subgroup` is the device's fixed subgroup size (32 or 64); `emulated`
    /// swaps the fragment operations for plain WGSL (the test twin on devices without them).
    ConvCoop {
        /// 1 or 3.
        size: u8,
        /// 1 or 2.
        stride: u8,
        /// Activation storage.
        precision: Precision,
        /// Subgroup size the fragments are assigned for.
        subgroup: u8,
        /// Plain WGSL instead of cooperative matrices.
        emulated: bool,
    },
    /// `winograd_f4_input.wgsl`: the F(4×4, 3×3) input transform, from activations of this
    /// precision to f32 V (see [`super::conv::winograd4`]).
    WinogradF4Input(Precision),
    /// `winograd_f4_output.wgsl`: the F(4×4, 3×3) output transform and epilogue, from f32 M to
    /// activations of this precision.
    WinogradF4Output(Precision),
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
}

impl Kernel {
    /// Every kernel the library compiles.
    pub fn all() -> Vec<Kernel> {
        let mut out = vec![];
        for precision in [Precision::F32, Precision::F16] {
            for (size, stride) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
                for tile in DirectTile::ALL {
                    for checked in [false, true] {
                        out.push(Kernel::Conv {
                            size,
                            stride,
                            precision,
                            checked,
                            tile,
                        });
                    }
                }
            }
            for (size, stride) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
                for subgroup in SUBGROUP_SIZES {
                    out.push(Kernel::ConvSubgroup {
                        size,
                        stride,
                        precision,
                        subgroup: subgroup as u8,
                    });
                }
            }
            for checked in [false, true] {
                out.push(Kernel::ConvWinograd { precision, checked });
                out.push(Kernel::ConvWinogradReg { precision, checked });
            }
            for (size, stride) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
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
            out.extend([
                Kernel::PackInput(precision),
                Kernel::FidUpsampleAdd(precision),
                Kernel::CopyRows(precision),
                Kernel::Argmax(precision),
            ]);
        }
        for checked in [false, true] {
            out.push(Kernel::ConvWinogradF16 { checked });
        }
        for precision in [Precision::F32, Precision::F16] {
            out.extend([
                Kernel::WinogradF4Input(precision),
                Kernel::WinogradF4Output(precision),
            ]);
        }
        out.extend(Self::projection());
        out.extend([Kernel::Nla, Kernel::NlaX80, Kernel::Knn]);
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
            Kernel::Conv { .. } => "conv",
            Kernel::ConvSubgroup { .. } => "conv_subgroup",
            Kernel::ConvCoop { .. } => "conv_coop",
            Kernel::ConvWinograd { .. } => "conv_winograd",
            Kernel::ConvWinogradReg { .. } => "conv_winograd_reg",
            Kernel::ConvWinogradF16 { .. } => "conv_winograd_f16",
            Kernel::WinogradF4Input(_) => "winograd_f4_input",
            Kernel::WinogradF4Output(_) => "winograd_f4_output",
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
        }
    }

    /// The activation precision of a network kernel.
    pub fn precision(&self) -> Option<Precision> {
        match *self {
            Kernel::ConvWinogradF16 { .. } => Some(Precision::F16),
            Kernel::Conv { precision, .. }
            | Kernel::ConvSubgroup { precision, .. }
            | Kernel::ConvWinograd { precision, .. }
            | Kernel::ConvWinogradReg { precision, .. }
            | Kernel::ConvCoop { precision, .. }
            | Kernel::WinogradF4Input(precision)
            | Kernel::WinogradF4Output(precision)
            | Kernel::PackInput(precision)
            | Kernel::FidUpsampleAdd(precision)
            | Kernel::CopyRows(precision)
            | Kernel::Argmax(precision) => Some(precision),
            _ => None,
        }
    }

    /// The kernel's root files in `shaders/` (each with its imports; the last is the kernel's own).
    pub fn roots(&self) -> &'static [&'static str] {
        match self {
            Kernel::Conv { .. } => &["conv.wgsl"],
            Kernel::ConvSubgroup { .. } => &["conv_subgroup.wgsl"],
            // The body expects the fragment operations from one of two files.
            Kernel::ConvCoop {
                emulated: false, ..
            } => &["conv_coop_frag.wgsl", "conv_coop.wgsl"],
            Kernel::ConvCoop { emulated: true, .. } => {
                &["conv_coop_frag_emulated.wgsl", "conv_coop.wgsl"]
            }
            Kernel::ConvWinograd { .. } => &["conv_winograd.wgsl"],
            Kernel::ConvWinogradReg { .. } => &["conv_winograd_reg.wgsl"],
            Kernel::ConvWinogradF16 { .. } => &["conv_winograd_f16.wgsl"],
            Kernel::WinogradF4Input(_) => &["winograd_f4_input.wgsl"],
            Kernel::WinogradF4Output(_) => &["winograd_f4_output.wgsl"],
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
        }
    }

    /// Constants the host shares with the kernel, generated into its prelude.
    pub fn shared_constants(&self) -> Vec<(&'static str, u32)> {
        let mut out = match self {
            Kernel::Conv { tile, .. } => vec![
                ("BM", TILE_PIXELS as u32),
                ("BNB", (tile.channels() / 4) as u32),
                ("WG", tile.invocations()),
                ("TM", tile.pixels()),
            ],
            Kernel::ConvSubgroup { subgroup, .. } => vec![
                ("SG", u32::from(*subgroup)),
                ("SP", SUBGROUP_LANE_PIXELS as u32),
                ("SNB", SUBGROUP_BLOCKS as u32),
                (
                    "SQ",
                    (4 * SUBGROUP_BLOCKS as u32).div_ceil(u32::from(*subgroup)),
                ),
            ],
            Kernel::ConvWinograd { .. } | Kernel::ConvWinogradF16 { .. } => vec![
                ("WT", WINOGRAD_TILES as u32),
                ("WNB", (WINOGRAD_CHANNELS / 4) as u32),
            ],
            Kernel::ConvWinogradReg { .. } => vec![
                ("WRT", WINOGRAD_REG_TILES as u32),
                ("WRB", (WINOGRAD_REG_CHANNELS / 4) as u32),
            ],
            Kernel::ConvCoop { .. } => vec![
                ("CBM", COOP_TILE_PIXELS as u32),
                ("CBN", COOP_TILE_CHANNELS as u32),
                ("CKS", COOP_STEP_K as u32),
            ],
            Kernel::WinogradF4Input(_) | Kernel::WinogradF4Output(_) => {
                vec![("WM", F4_OUT_TILE as u32)]
            }
            Kernel::FidUpsampleAdd(_) => vec![
                ("FID_SOURCES", FID_SOURCES as u32),
                ("FID_FLAG_BIAS", FID_FLAG_BIAS),
                ("FID_FLAG_LEAKY", FID_FLAG_LEAKY),
            ],
            Kernel::Knn => vec![("MAX_K", GPU_MAX_KNN_K as u32)],
            Kernel::ProjectPoints => vec![("NOT_PROJECTED", NOT_PROJECTED)],
            _ => vec![],
        };
        if self.conv_io().is_some() {
            out.extend(FLAGS);
        }
        out
    }

    /// Invocations per workgroup: [`WORKGROUP`], except the 128-invocation conv tiles.
    pub fn invocations(&self) -> u32 {
        match self {
            Kernel::Conv { tile, .. } => tile.invocations(),
            Kernel::ConvSubgroup { subgroup, .. } => u32::from(*subgroup),
            _ => WORKGROUP,
        }
    }

    /// A convolution kernel: the interface of `conv_io.wgsl` and the shared bind-group layout.
    pub fn is_conv(&self) -> bool {
        matches!(
            self,
            Kernel::Conv { .. }
                | Kernel::ConvSubgroup { .. }
                | Kernel::ConvCoop { .. }
                | Kernel::ConvWinograd { .. }
                | Kernel::ConvWinogradReg { .. }
                | Kernel::ConvWinogradF16 { .. }
                | Kernel::WinogradF4Input(_)
                | Kernel::WinogradF4Output(_)
        )
    }

    /// The element types of a conv-interface kernel's input and output bindings (`conv_io.wgsl`'s
    /// `InVec`, `OutVec`): the activations, except the F(4×4) transforms' f32 scratch side.
    fn conv_io(&self) -> Option<ConvIo> {
        const ACT: &str = "ActVec";
        const F32: &str = "vec4<f32>";
        let (input, output) = match self {
            Kernel::WinogradF4Input(_) => (ACT, F32),
            Kernel::WinogradF4Output(_) => (F32, ACT),
            k if k.is_conv() => (ACT, ACT),
            _ => return None,
        };
        Some(ConvIo { input, output })
    }

    /// The generated prelude: activation types and host constants.
    pub fn prelude(&self) -> String {
        let mut out = format!(
            "// Generated by fidnet::gpu::kernels for {}.\n",
            self.label()
        );
        if let Some(p) = self.precision() {
            out.push_str(&format!("alias ActVec = {};\n", p.wgsl_vec4()));
        }
        if let Some(io) = self.conv_io() {
            out.push_str(&format!(
                "alias InVec = {};\nalias OutVec = {};\n",
                io.input, io.output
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
            Kernel::Conv { size, stride, .. } | Kernel::ConvSubgroup { size, stride, .. } => {
                vec![("KSIZE", f64::from(size)), ("STRIDE", f64::from(stride))]
            }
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
            Kernel::Conv { .. }
            | Kernel::ConvSubgroup { .. }
            | Kernel::ConvCoop { .. }
            | Kernel::ConvWinograd { .. }
            | Kernel::ConvWinogradReg { .. }
            | Kernel::ConvWinogradF16 { .. }
            | Kernel::WinogradF4Input(_)
            | Kernel::WinogradF4Output(_) => &BINDINGS,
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
    ///   `super::conv::ConvPipelines::new`);
    /// - `argmax.wgsl` keeps its bounds checks but not naga's loop-bounding counter: its loops run
    ///   ⌈classes / 4⌉ and 4 times, and with that counter lavapipe (Mesa 22.3) kept ~145 KiB per
    ///   dispatch that it never freed, the whole per-frame growth `benches/soak.py` measured.
    pub fn runtime_checks(&self) -> wgpu::ShaderRuntimeChecks {
        match self {
            Kernel::Conv { checked: false, .. }
            | Kernel::ConvSubgroup { .. }
            | Kernel::ConvWinograd { checked: false, .. }
            | Kernel::ConvWinogradReg { checked: false, .. }
            | Kernel::ConvWinogradF16 { checked: false } => wgpu::ShaderRuntimeChecks::unchecked(),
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
            Kernel::Conv {
                size,
                stride,
                precision,
                checked,
                tile,
            } => format!(
                "conv k{size} s{stride} {precision:?}{}{}",
                if *checked { " checked" } else { "" },
                tile.label()
            ),
            Kernel::ConvWinograd { precision, checked } => format!(
                "conv winograd {precision:?}{}",
                if *checked { " checked" } else { "" }
            ),
            Kernel::ConvWinogradReg { precision, checked } => format!(
                "conv winograd reg {precision:?}{}",
                if *checked { " checked" } else { "" }
            ),
            Kernel::ConvWinogradF16 { checked } => format!(
                "conv winograd f16-arithmetic{}",
                if *checked { " checked" } else { "" }
            ),
            Kernel::ConvCoop {
                size,
                stride,
                precision,
                subgroup,
                emulated,
            } => format!(
                "conv_coop k{size} s{stride} {precision:?} sg{subgroup}{}",
                if *emulated { " emulated" } else { "" }
            ),
            Kernel::ConvSubgroup {
                size,
                stride,
                precision,
                subgroup,
            } => format!("conv subgroup k{size} s{stride} {precision:?} sg{subgroup}"),
            k => match k.precision() {
                Some(p) => format!("{} {p:?}", k.name()),
                None => k.name().to_string(),
            },
        }
    }
}

/// What the context keeps per device, shared by its clones: compiled pipelines by kernel, the conv
/// kernels' shared pipeline layout, and the cooperative-matrix self-check's outcome per precision
/// (see [`super::conv::coop::select`]).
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

    #[test]
    fn the_prelude_sets_precision_and_scratch_types() {
        let f16 = Kernel::WinogradF4Input(Precision::F16).source();
        assert!(f16.starts_with("enable f16;\n"));
        assert!(f16.contains(
            "alias ActVec = vec4<f16>;\nalias InVec = ActVec;\nalias OutVec = vec4<f32>;\n"
        ));
        let coop = Kernel::ConvCoop {
            size: 1,
            stride: 1,
            precision: Precision::F32,
            subgroup: 32,
            emulated: false,
        }
        .source();
        assert!(coop.starts_with("enable f16;\nenable wgpu_cooperative_matrix;\n// Generated"));
        assert!(!Kernel::Knn.source().contains("alias ActVec"));
    }
}
