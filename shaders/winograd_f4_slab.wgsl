//! import conv_io.wgsl
// What the two F(4×4) transforms (`winograd_f4_input.wgsl`, `winograd_f4_output.wgsl`) share: the
// transformed tile side, and which (channel block, tile) an
// invocation handles. Invocation x of a slab of n = P.pairs tiles from tile P.k_steps on (tiles
// numbered row-major, P.m_tiles per row) takes block x / n and the slab's tile x % n, so that
// consecutive invocations take consecutive tiles.

// The transformed (input) tile side: the output tile plus the 3×3 window's halo.
const WN: u32 = WM + 2u;

struct SlabTile {
    // Channel block.
    block: u32,
    // The tile's index in the slab.
    i: u32,
    // Tile row and column in the image.
    ty: u32,
    tx: u32,
}

fn slab_tile(x: u32) -> SlabTile {
    let block = x / P.pairs;
    let i = x - block * P.pairs;
    let t = P.k_steps + i;
    let ty = t / P.m_tiles;
    return SlabTile(block, i, ty, t - ty * P.m_tiles);
}
