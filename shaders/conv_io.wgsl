// What every convolution kernel shares (not a kernel itself): its uniform block (twin of `Params`
// in fidnet::gpu::conv::interface, one host struct for all of them; the layouts are compared by
// tests/shaders_validate.rs), its bindings (`interface::BINDINGS`) and its fused epilogue.
//
// From the generated prelude: `ActVec` (the activations), `InVec` and `OutVec` (the input and output
// bindings' elements: activations, except in the F(4×4) transforms, whose V and M stay f32 with f16
// activations) and the epilogue flags `FLAG_*`.

struct Params {
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    // Channel blocks held by the input chunk buffer (≥ 1).
    in_blocks: u32,
    // Global channel block (of the whole weight's input channels) where the chunk starts.
    in_block0: u32,
    // Input channel blocks of the whole weight (weight rows per tap / 4).
    w_blocks: u32,
    // Output channel blocks of the whole weight (weight/bias row length in vec4).
    w_cols: u32,
    // Global output channel block of this dispatch's first channel (= the output buffer's first).
    out_block0: u32,
    // Output channel blocks this dispatch writes (≤ what the output buffer holds).
    out_blocks: u32,
    // Pixel tiles in M; the grid is (n tiles, grid_y, ⌈m_tiles / grid_y⌉).
    m_tiles: u32,
    grid_y: u32,
    // FLAG_ACCUMULATE (out += result), FLAG_EPILOGUE (bias, then FLAG_RESIDUAL, FLAG_LEAKY).
    flags: u32,
    // The K loop: `conv.wgsl` runs taps × pairs steps of 2 input channel blocks (pairs =
    // ⌈in_blocks / 2⌉); each other kernel says what it keeps here.
    k_steps: u32,
    pairs: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> inp: array<InVec>;
// Packed weights, element (r, c) at r·w_cols + c, a vec4 over 4 output channels of column c = output
// channel block (zero beyond cout / cin); each kernel states its rows r.
@group(0) @binding(2) var<storage, read> wts: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> res: array<ActVec>;
@group(0) @binding(5) var<storage, read_write> outp: array<OutVec>;

// Epilogue for one pixel × one output block: accumulate, bias, residual, LeakyReLU, store.
fn store(p: u32, nb: u32, ohw: u32, acc: vec4<f32>) {
    if p >= ohw || nb >= P.out_blocks {
        return;
    }
    let idx = nb * ohw + p;
    var v = acc;
    if (P.flags & FLAG_ACCUMULATE) != 0u {
        v += vec4<f32>(outp[idx]);
    }
    if (P.flags & FLAG_EPILOGUE) != 0u {
        v += bias[P.out_block0 + nb];
        if (P.flags & FLAG_RESIDUAL) != 0u {
            v += vec4<f32>(res[idx]);
        }
        if (P.flags & FLAG_LEAKY) != 0u {
            v = select(v, v * 0.01, v < vec4<f32>(0.0));
        }
    }
    outp[idx] = OutVec(v);
}
