// What the hardest-pixel selection shares (the authors' mean of the hardest 15 % of the pixel
// losses, `torch.topk`): a radix select of the k-th largest loss over the losses' order keys, 8 bits
// a pass from the top, then the ties at that key taken in pixel order (the earlier pixel first, as
// `train::cross_entropy::hardest`). `blocks` are the 256-pixel workgroups of the per-pixel passes.

struct Params {
    // Pixel losses.
    n: u32,
    row_len: u32,
    // The digit this pass decides: bits shift .. shift + 8 of the key.
    shift: u32,
    // Losses chosen.
    k: u32,
    blocks: u32,
    // The gradient's layout `[batch][classes][plane]` (`hardest_apply.wgsl`).
    classes: u32,
    plane: u32,
    _pad: u32,
}

// The selection so far: the key bits above `shift` decided, and how many of the pixels that share
// them are still to be chosen (after the last pass: the k-th largest key, and the ties to take).
struct SelectState {
    prefix: u32,
    remaining: u32,
}

@group(0) @binding(0) var<uniform> P: Params;

// A key whose u32 order is f32 `total_cmp`'s (NaN above +∞, as topk takes it).
fn order_key(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    return select(b | 0x80000000u, ~b, (b & 0x80000000u) != 0u);
}

// The key bits decided before the pass at `shift`.
fn decided_mask(shift: u32) -> u32 {
    return select(0u, 0xffffffffu << (shift + 8u), shift < 24u);
}
