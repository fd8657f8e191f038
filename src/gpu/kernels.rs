//! The closed set of GPU kernels: each [`Kernel`] names its WGSL source (from `shaders/`), the
//! constants the host shares with it (generated into the source as a prelude, so they are defined
//! once, here), its override specialisation, entry point and precision. [`GpuContext::kernel`]
//! compiles each kernel once per device (a pipeline cache on the context).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::conv::{
    DirectTile, Precision, SUBGROUP_BLOCKS, SUBGROUP_LANE_PIXELS, TILE_PIXELS, WINOGRAD_CHANNELS,
    WINOGRAD_REG_CHANNELS, WINOGRAD_REG_TILES, WINOGRAD_TILES,
};
use super::plan::FID_SOURCES;
use super::postprocess::GPU_MAX_KNN_K;
use super::{GpuContext, Region};
use crate::error::{Error, Result};
use crate::projection::NOT_PROJECTED;

/// The interface of every conv kernel (ActVec, Params, bindings), put before each one's source.
pub(crate) const CONV_IO: &str = include_str!("../../shaders/conv_io.wgsl");
const CONV: &str = include_str!("../../shaders/conv.wgsl");
const CONV_SUBGROUP: &str = include_str!("../../shaders/conv_subgroup.wgsl");
/// What the implicit-GEMM conv kernels share (KSIZE, STRIDE, `tap_pos`), put after [`CONV_IO`].
pub(crate) const CONV_TAPS: &str = include_str!("../../shaders/conv_taps.wgsl");
/// The F(2×2, 3×3) pieces the Winograd kernels share, put after [`CONV_IO`].
const WINOGRAD_F2: &str = include_str!("../../shaders/winograd_f2.wgsl");
const WINOGRAD_F2_TILES: &str = include_str!("../../shaders/winograd_f2_tiles.wgsl");
const CONV_WINOGRAD: &str = include_str!("../../shaders/conv_winograd.wgsl");
const CONV_WINOGRAD_REG: &str = include_str!("../../shaders/conv_winograd_reg.wgsl");
const CONV_WINOGRAD_F16: &str = include_str!("../../shaders/conv_winograd_f16.wgsl");
const WINOGRAD_F4_INPUT: &str = include_str!("../../shaders/winograd_f4_input.wgsl");
const WINOGRAD_F4_OUTPUT: &str = include_str!("../../shaders/winograd_f4_output.wgsl");
/// What the two F(4×4) transforms share (tile side, slab indexing), put after [`CONV_IO`].
const WINOGRAD_F4_SLAB: &str = include_str!("../../shaders/winograd_f4_slab.wgsl");
const PACK_INPUT: &str = include_str!("../../shaders/pack_input.wgsl");
const FID_UPSAMPLE_ADD: &str = include_str!("../../shaders/fid_upsample_add.wgsl");
const ARGMAX: &str = include_str!("../../shaders/argmax.wgsl");
const COPY_ROWS: &str = include_str!("../../shaders/copy_rows.wgsl");
const PROJECTION_PARAMS: &str = include_str!("../../shaders/projection_params.wgsl");
const EXACT_F32: &str = include_str!("../../shaders/exact_f32.wgsl");
const PROJECT_POINTS: &str = include_str!("../../shaders/project_points.wgsl");
const ZBUFFER_RESOLVE: &str = include_str!("../../shaders/zbuffer_resolve.wgsl");
const GATHER_PIXELS: &str = include_str!("../../shaders/gather_pixels.wgsl");
const FILL_SEEDS: &str = include_str!("../../shaders/fill_seeds.wgsl");
const FILL_ROWS: &str = include_str!("../../shaders/fill_rows.wgsl");
const FILL_TABLE: &str = include_str!("../../shaders/fill_table.wgsl");
const FILL_LOOKUP: &str = include_str!("../../shaders/fill_lookup.wgsl");
const BLUR7: &str = include_str!("../../shaders/blur7.wgsl");
const NORMALS: &str = include_str!("../../shaders/normals.wgsl");
const NLA: &str = include_str!("../../shaders/nla.wgsl");
const KNN: &str = include_str!("../../shaders/knn.wgsl");

/// Invocations per workgroup of every kernel but two conv tiles ([`Kernel::invocations`])
/// (`@workgroup_size` in each file, the `WG` override of the fill kernels; checked by
/// `tests/shaders_validate.rs`).
pub const WORKGROUP: u32 = 256;

/// The f32 activation alias line the f16 variants replace.
const ALIAS_F32: &str = "alias ActVec = vec4<f32>;";

/// One GPU kernel: a WGSL source, its specialisation and precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// `conv.wgsl`: `size`×`size` kernel (1 or 3), stride 1 or 2; `checked` keeps wgpu's runtime
    /// bounds checks (the default pipeline is created without them, see [`super::conv`]).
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
    /// `conv_coop.wgsl` on cooperative matrices (see [`super::coop`]): `size`, `stride` and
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
    /// precision to f32 V (see [`super::winograd4`]).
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

/// `src` with its activation type set for `precision` (the f16 variant enables `f16`).
pub fn with_precision(src: &str, precision: Precision) -> String {
    match precision {
        Precision::F32 => src.to_string(),
        Precision::F16 => {
            assert!(src.contains(ALIAS_F32), "kernel lost its ActVec alias");
            format!(
                "enable f16;\n{}",
                src.replace(ALIAS_F32, "alias ActVec = vec4<f16>;")
            )
        }
    }
}

/// The alias lines of `conv_io.wgsl` for its input and output bindings' element types.
const ALIAS_IN: &str = "alias InVec = ActVec;";
const ALIAS_OUT: &str = "alias OutVec = ActVec;";

/// `src` with the binding of alias line `alias` (one of [`ALIAS_IN`], [`ALIAS_OUT`]) holding f32.
fn with_scratch(src: &str, alias: &str) -> String {
    assert!(src.contains(alias), "kernel lost its {alias} line");
    src.replace(alias, &alias.replace("ActVec", "vec4<f32>"))
}

/// `const NAME: u32 = V;` lines.
fn prelude(constants: &[(&str, u32)]) -> String {
    constants
        .iter()
        .map(|(n, v)| format!("const {n}: u32 = {v}u;\n"))
        .collect()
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
                for subgroup in super::conv::SUBGROUP_SIZES {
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
            out.extend(super::coop::kernels(precision));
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

    /// The kernel's file in `shaders/`, and for the projection kernels whether it needs
    /// `exact_f32.wgsl`.
    fn body(&self) -> (&'static str, bool) {
        match self {
            Kernel::Conv { .. } => (CONV, false),
            Kernel::ConvSubgroup { .. } => (CONV_SUBGROUP, false),
            Kernel::ConvCoop { .. } => (super::coop::BODY, false),
            Kernel::ConvWinograd { .. } => (CONV_WINOGRAD, false),
            Kernel::ConvWinogradReg { .. } => (CONV_WINOGRAD_REG, false),
            Kernel::ConvWinogradF16 { .. } => (CONV_WINOGRAD_F16, false),
            Kernel::WinogradF4Input(_) => (WINOGRAD_F4_INPUT, false),
            Kernel::WinogradF4Output(_) => (WINOGRAD_F4_OUTPUT, false),
            Kernel::PackInput(_) => (PACK_INPUT, false),
            Kernel::FidUpsampleAdd(_) => (FID_UPSAMPLE_ADD, false),
            Kernel::CopyRows(_) => (COPY_ROWS, false),
            Kernel::Argmax(_) => (ARGMAX, false),
            Kernel::ProjectPoints => (PROJECT_POINTS, true),
            Kernel::ZbufferResolve => (ZBUFFER_RESOLVE, false),
            Kernel::GatherPixels => (GATHER_PIXELS, true),
            Kernel::FillSeeds => (FILL_SEEDS, true),
            Kernel::FillRows => (FILL_ROWS, false),
            Kernel::FillTable => (FILL_TABLE, false),
            Kernel::FillLookup => (FILL_LOOKUP, false),
            Kernel::Blur7Rows | Kernel::Blur7Cols => (BLUR7, true),
            Kernel::Normals => (NORMALS, true),
            Kernel::Nla | Kernel::NlaX80 => (NLA, false),
            Kernel::Knn => (KNN, false),
        }
    }

    /// Constants the host shares with the kernel, generated into its source.
    pub fn shared_constants(&self) -> Vec<(&'static str, u32)> {
        match self {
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
            Kernel::ConvCoop { .. } => super::coop::shared_constants(),
            Kernel::WinogradF4Input(_) | Kernel::WinogradF4Output(_) => {
                vec![("WM", super::winograd4::OUT_TILE as u32)]
            }
            Kernel::FidUpsampleAdd(_) => vec![("FID_SOURCES", FID_SOURCES as u32)],
            Kernel::Knn => vec![("MAX_K", GPU_MAX_KNN_K as u32)],
            Kernel::ProjectPoints => vec![("NOT_PROJECTED", NOT_PROJECTED)],
            _ => vec![],
        }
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

    /// A Winograd F(2×2, 3×3) conv kernel (with `winograd_f2.wgsl`).
    fn is_winograd(&self) -> bool {
        matches!(
            self,
            Kernel::ConvWinograd { .. }
                | Kernel::ConvWinogradReg { .. }
                | Kernel::ConvWinogradF16 { .. }
        )
    }

    /// The complete WGSL as compiled.
    pub fn source(&self) -> String {
        let (body, exact) = self.body();
        let shared = prelude(&self.shared_constants());
        let is_projection = Self::projection().contains(self);
        let src = match (is_projection, exact) {
            _ if matches!(self, Kernel::ConvCoop { .. }) => super::coop::compose(self, &shared),
            (true, true) => format!("{PROJECTION_PARAMS}\n{EXACT_F32}\n{shared}{body}"),
            (true, false) => format!("{PROJECTION_PARAMS}\n{shared}{body}"),
            (false, _) if self.is_winograd() => {
                let tiles = match self {
                    Kernel::ConvWinogradReg { .. } => "",
                    _ => WINOGRAD_F2_TILES,
                };
                format!("{shared}{CONV_IO}\n{WINOGRAD_F2}\n{tiles}\n{body}")
            }
            _ if matches!(
                self,
                Kernel::WinogradF4Input(_) | Kernel::WinogradF4Output(_)
            ) =>
            {
                format!("{shared}{CONV_IO}\n{WINOGRAD_F4_SLAB}\n{body}")
            }
            _ if matches!(self, Kernel::Conv { .. } | Kernel::ConvSubgroup { .. }) => {
                format!("{shared}{CONV_IO}\n{CONV_TAPS}\n{body}")
            }
            (false, _) if self.is_conv() => format!("{shared}{CONV_IO}\n{body}"),
            (false, _) => format!("{shared}{body}"),
        };
        let src = match self.precision() {
            Some(p) => with_precision(&src, p),
            None => src,
        };
        // The F(4×4) transforms read or write the f32 scratch whatever the activations are.
        match self {
            Kernel::WinogradF4Input(_) => with_scratch(&src, ALIAS_OUT),
            Kernel::WinogradF4Output(_) => with_scratch(&src, ALIAS_IN),
            _ => src,
        }
    }

    /// Override constants the pipeline is created with.
    pub fn constants(&self) -> Vec<(&'static str, f64)> {
        match self {
            Kernel::Conv { size, stride, .. } | Kernel::ConvSubgroup { size, stride, .. } => {
                vec![("KSIZE", f64::from(*size)), ("STRIDE", f64::from(*stride))]
            }
            Kernel::ConvCoop { .. } => super::coop::overrides(self),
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
            | Kernel::WinogradF4Output(_) => &super::conv::binding::NAMES,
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
    fn label(&self) -> String {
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
            Kernel::ConvCoop { .. } => super::coop::label(self),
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

/// Compiled pipelines by kernel, shared by clones of one [`GpuContext`].
#[derive(Debug, Default)]
pub struct PipelineCache {
    pipelines: Mutex<HashMap<Kernel, wgpu::ComputePipeline>>,
    conv_layout: Mutex<Option<wgpu::PipelineLayout>>,
}

impl PipelineCache {
    /// An empty cache.
    pub fn new() -> Arc<PipelineCache> {
        Arc::default()
    }
}

impl GpuContext {
    /// The pipeline of `kernel`, compiled on first use.
    pub fn kernel(&self, kernel: Kernel) -> Result<wgpu::ComputePipeline> {
        let mut cache = self
            .cache
            .pipelines
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        if let Some(p) = cache.get(&kernel) {
            return Ok(p.clone());
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = self.compile(kernel);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::wgpu(format!("compiling {}", kernel.label()), e));
        }
        cache.insert(kernel, pipeline.clone());
        Ok(pipeline)
    }

    /// A bind group for `pipeline` (of `kernel`) with each region at the binding of that name.
    pub fn bind_named(
        &self,
        kernel: Kernel,
        pipeline: &wgpu::ComputePipeline,
        named: &[(&str, Region<'_>)],
    ) -> Result<wgpu::BindGroup> {
        let entries = named
            .iter()
            .map(|(name, r)| {
                Ok(wgpu::BindGroupEntry {
                    binding: kernel.binding(name)?,
                    resource: r.resource(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(kernel.name()),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        }))
    }

    /// [`GpuContext::bind_named`] with whole buffers.
    pub fn bind_named_buffers(
        &self,
        kernel: Kernel,
        pipeline: &wgpu::ComputePipeline,
        buffers: &[(&str, &wgpu::Buffer)],
    ) -> Result<wgpu::BindGroup> {
        let named: Vec<(&str, Region<'_>)> = buffers
            .iter()
            .map(|&(n, b)| (n, Region::whole(b)))
            .collect();
        self.bind_named(kernel, pipeline, &named)
    }

    fn compile(&self, kernel: Kernel) -> wgpu::ComputePipeline {
        let label = kernel.label();
        let desc = wgpu::ShaderModuleDescriptor {
            label: Some(&label),
            source: wgpu::ShaderSource::Wgsl(kernel.source().into()),
        };
        let checks = kernel.runtime_checks();
        let module = if checks.bounds_checks && checks.force_loop_bounding {
            self.device.create_shader_module(desc)
        } else {
            // SAFETY: `runtime_checks` leaves out only checks whose reasons are stated there.
            unsafe { self.device.create_shader_module_trusted(desc, checks) }
        };
        let layout = kernel.is_conv().then(|| self.conv_layout());
        let constants = kernel.constants();
        self.device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(&label),
                layout: layout.as_ref(),
                module: &module,
                entry_point: Some(kernel.entry()),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &constants,
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            })
    }

    /// The conv kernels' shared pipeline layout (explicit, so that one bind group fits all four).
    fn conv_layout(&self) -> wgpu::PipelineLayout {
        let mut slot = self
            .cache
            .conv_layout
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        slot.get_or_insert_with(|| super::conv::pipeline_layout(&self.device))
            .clone()
    }
}
