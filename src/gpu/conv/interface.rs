//! The host side of the conv kernels' WGSL interface (`shaders/conv_io.wgsl`): the uniform block
//! [`Params`], the epilogue flags, the binding names, and the tile constants that
//! [`crate::gpu::shader::kernels`] writes into each conv kernel's generated prelude. A leaf: it imports
//! nothing from `gpu`, so that both the kernel registry and every variant can use it.

use bytemuck::{Pod, Zeroable};

/// The uniform block of one dispatch of any conv kernel (`Params` in `conv_io.wgsl`; its layout is
/// compared with the WGSL's by `tests/shaders_validate.rs`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
pub struct Params {
    pub(crate) in_h: u32,
    pub(crate) in_w: u32,
    pub(crate) out_h: u32,
    pub(crate) out_w: u32,
    pub(crate) in_blocks: u32,
    pub(crate) in_block0: u32,
    pub(crate) w_blocks: u32,
    pub(crate) w_cols: u32,
    pub(crate) out_block0: u32,
    pub(crate) out_blocks: u32,
    pub(crate) m_tiles: u32,
    pub(crate) grid_y: u32,
    pub(crate) flags: u32,
    pub(crate) k_steps: u32,
    pub(crate) pairs: u32,
    pub(crate) _pad: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    params_layout,
    Params {
        in_h,
        in_w,
        out_h,
        out_w,
        in_blocks,
        in_block0,
        w_blocks,
        w_cols,
        out_block0,
        out_blocks,
        m_tiles,
        grid_y,
        flags,
        k_steps,
        pairs,
        _pad
    }
);

/// Epilogue flag: `output += result`.
pub const FLAG_ACCUMULATE: u32 = 1;
/// Epilogue flag: add the bias (then the residual and LeakyReLU flags apply).
pub const FLAG_EPILOGUE: u32 = 2;
/// Epilogue flag: add the residual.
pub const FLAG_RESIDUAL: u32 = 4;
/// Epilogue flag: LeakyReLU last.
pub const FLAG_LEAKY: u32 = 8;
/// The flags as the prelude names them.
pub const FLAGS: [(&str, u32); 4] = [
    ("FLAG_ACCUMULATE", FLAG_ACCUMULATE),
    ("FLAG_EPILOGUE", FLAG_EPILOGUE),
    ("FLAG_RESIDUAL", FLAG_RESIDUAL),
    ("FLAG_LEAKY", FLAG_LEAKY),
];

/// The bindings of every conv kernel, in binding order as `conv_io.wgsl` declares them: the uniform
/// block, input chunk, packed weights, bias, residual (the input or another read-only region when
/// there is none) and output chunk.
pub const BINDINGS: [&str; 6] = ["P", "inp", "wts", "bias", "res", "outp"];

/// Output pixels per workgroup tile of `conv.wgsl` (the prelude's `BM`).
pub const TILE_PIXELS: usize = 128;
/// Output channels per workgroup tile of the widest `conv.wgsl` tile (`BNB` = this / 4).
pub const TILE_CHANNELS: usize = 128;

/// The workgroup tile of a `conv.wgsl` specialisation: [`TILE_PIXELS`] pixels × this many output
/// channels (the prelude's `BNB`, `WG`, `TM`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DirectTile {
    /// 128 channels, 256 invocations with an 8×8 register tile (`direct-128x128`).
    Wide,
    /// 64 channels, 256 invocations with an 8×4 register tile (`direct-128x64`).
    Half,
    /// 32 channels, 128 invocations with an 8×4 register tile (`direct-128x32`): for layers of few
    /// output channels (the classifier), which a wider tile mostly pads.
    Quarter,
    /// 128 channels, 128 invocations with a 16×8 register tile (`direct-128x128-16x8`): half the
    /// workgroup-memory reads per FMA of [`DirectTile::Wide`], for twice the accumulators.
    Tall,
}

impl DirectTile {
    /// Every tile.
    pub const ALL: [DirectTile; 4] = [
        DirectTile::Wide,
        DirectTile::Half,
        DirectTile::Quarter,
        DirectTile::Tall,
    ];

    /// Output channels per workgroup.
    pub fn channels(self) -> usize {
        match self {
            DirectTile::Wide | DirectTile::Tall => TILE_CHANNELS,
            DirectTile::Half => TILE_CHANNELS / 2,
            DirectTile::Quarter => TILE_CHANNELS / 4,
        }
    }

    /// Invocations per workgroup: pixel lanes ([`TILE_PIXELS`] / [`DirectTile::pixels`]) × one
    /// per channel block, except the 128-channel tiles, whose invocations own two blocks each.
    pub fn invocations(self) -> u32 {
        match self {
            DirectTile::Wide | DirectTile::Half => 256,
            DirectTile::Quarter | DirectTile::Tall => 128,
        }
    }

    /// Pixels per invocation (the register tile's rows).
    pub fn pixels(self) -> u32 {
        match self {
            DirectTile::Wide | DirectTile::Half | DirectTile::Quarter => 8,
            DirectTile::Tall => 16,
        }
    }

    /// The pipeline label's suffix.
    pub(crate) fn label(self) -> &'static str {
        match self {
            DirectTile::Wide => "",
            DirectTile::Half => " 128x64",
            DirectTile::Quarter => " 128x32",
            DirectTile::Tall => " 16x8",
        }
    }
}

/// Pixels per lane of `conv_subgroup.wgsl` (the prelude's `SP`; its body is written for 4).
pub const SUBGROUP_LANE_PIXELS: usize = 4;
/// Output channel blocks per workgroup of `conv_subgroup.wgsl` (`SNB`; written for 8).
pub const SUBGROUP_BLOCKS: usize = 8;
// `conv_subgroup.wgsl` writes its calls out for these two values.
const _: () = assert!(SUBGROUP_LANE_PIXELS == 4 && SUBGROUP_BLOCKS == 8);
/// The fixed subgroup sizes `conv_subgroup.wgsl` is built for.
pub const SUBGROUP_SIZES: [u32; 4] = [8, 16, 32, 64];

/// 2×2 output tiles per workgroup of `conv_winograd.wgsl` / `conv_winograd_f16.wgsl` (`WT`).
pub const WINOGRAD_TILES: usize = 32;
/// Output channels per workgroup of those two (`WNB` = this / 4).
pub const WINOGRAD_CHANNELS: usize = 32;
/// 2×2 output tiles per workgroup (one per invocation) of `conv_winograd_reg.wgsl` (`WRT`).
pub const WINOGRAD_REG_TILES: usize = 256;
/// Output channels per invocation of `conv_winograd_reg.wgsl` (`WRB` = this / 4).
pub const WINOGRAD_REG_CHANNELS: usize = 8;

/// Output tile side of the F(4×4) transforms (`WM`; their input tile is `WM + 2`).
pub const F4_OUT_TILE: usize = 4;

/// Output pixels per workgroup tile of `conv_coop.wgsl` (`CBM`).
pub const COOP_TILE_PIXELS: usize = 64;
/// Output channels per workgroup tile of `conv_coop.wgsl` (`CBN`).
pub const COOP_TILE_CHANNELS: usize = 64;
/// K (tap × input channel) per step of `conv_coop.wgsl`: 8 input channel blocks of one tap (`CKS`).
pub const COOP_STEP_K: usize = 32;
