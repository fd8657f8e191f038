// Convolution (1×1 pad 0 or 3×3 pad 1, stride 1 or 2, dilation 1, groups 1) as an implicit GEMM with a
// fused epilogue, on channel-blocked C4HW4 tensors (`[C/4][H][W]` of vec4: channels 4b..4b+3 of one pixel).
// CPU twin: `fidnet::cpu::conv::conv2d` (+ `add_inplace`, `leaky_relu_inplace`); host side: `src/gpu/conv.rs`.
//
// GEMM view: M = output pixels (linear y·W+x), N = output channels, K = taps × input channels.
// K is walked as (tap, input channel block): one K "group" is the vec4 of 4 input channels of one
// pixel at one tap, so an A element is a single vec4 load and im2col is only address arithmetic.
//
// Workgroup tile 128 pixels × 128 output channels (32 blocks), 256 invocations, each owning
// 8 pixels × 2 channel blocks = 64 f32 accumulators (8×8 register tile). One K-step = 2 groups = 8
// scalar k; the A and B step tiles (4 KiB each) are double-buffered (16 KiB of workgroup memory in
// all, the WebGPU default limit) so there is one barrier per step and the next step's global loads
// are in flight during the FMAs. Per step every invocation issues exactly one A and one B vec4 load.
//
// Bounds: every storage index is clamped into range (the A loader clamps the pixel, channel block and
// tap position and zeroes padding with `select`; the B loader clamps row and column), the epilogue
// store is predicated, and workgroup indices are in range by construction (see the per-line notes),
// which is what allows the host to create this module without runtime checks.
//
// The host creates the f16 variant by prepending `enable f16;` and replacing the `ActVec` alias with
// `vec4<f16>` (activations stored as f16; weights, bias, workgroup tiles and arithmetic stay f32).

alias ActVec = vec4<f32>;

// Kernel size (1 or 3) and stride (1 or 2): pipeline specialisations.
override KSIZE: u32 = 3u;
override STRIDE: u32 = 1u;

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
    // 1 accumulate (out += result), 2 epilogue (bias, then residual/leaky), 4 residual, 8 leaky.
    flags: u32,
    // K-steps = taps × pairs; pairs = ⌈in_blocks / 2⌉.
    k_steps: u32,
    pairs: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> inp: array<ActVec>;
// Packed weights: row r = (tap·w_blocks + cin_block)·4 + (cin % 4), column = output channel block,
// element (r, c) at r·w_cols + c, a vec4 over 4 output channels (zero beyond cout / cin).
@group(0) @binding(2) var<storage, read> wts: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> res: array<ActVec>;
@group(0) @binding(5) var<storage, read_write> outp: array<ActVec>;

const BM: u32 = 128u; // pixels per workgroup tile
const BNB: u32 = 32u; // output channel blocks per workgroup tile
const STEP: u32 = 256u; // vec4 per step tile (A: 2 groups × 128 pixels; B: 8 rows × 32 blocks)

// [buffer 0/1][step tile] — index = buf·256 + (A: group·128 + pixel | B: row·32 + block).
var<workgroup> As: array<vec4<f32>, 512>;
var<workgroup> Bs: array<vec4<f32>, 512>;

// acc + Σ_k b_k · a[k]: one K group (4 input channels) for one pixel × one output block.
fn mac(acc: vec4<f32>, a: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> vec4<f32> {
    return fma(b3, vec4<f32>(a.w), fma(b2, vec4<f32>(a.z), fma(b1, vec4<f32>(a.y), fma(b0, vec4<f32>(a.x), acc))));
}

// Where one invocation's A pixel reads at one tap: element offset inside a channel plane + validity.
struct TapPos {
    base: u32,
    valid: bool,
}

fn tap_pos(tap: u32, iy0: i32, ix0: i32) -> TapPos {
    let ky = tap / KSIZE;
    let kx = tap - ky * KSIZE;
    let iy = iy0 + i32(ky);
    let ix = ix0 + i32(kx);
    let h = i32(P.in_h);
    let w = i32(P.in_w);
    let valid = iy >= 0 && iy < h && ix >= 0 && ix < w;
    // Clamped so that the load is in bounds even where `valid` is false (its value is then dropped).
    let cy = u32(clamp(iy, 0, h - 1));
    let cx = u32(clamp(ix, 0, w - 1));
    return TapPos(cy * P.in_w + cx, valid);
}

// The A vec4 of channel block `2·pair + g` at position `tp` (zero for padding / blocks past the chunk).
fn load_a(tp: TapPos, pair: u32, g: u32, ihw: u32) -> vec4<f32> {
    let cb = pair * 2u + g;
    let ok = tp.valid && cb < P.in_blocks;
    let idx = min(cb, P.in_blocks - 1u) * ihw + tp.base;
    return select(vec4<f32>(0.0), vec4<f32>(inp[idx]), ok);
}

// The B vec4 of K row `4·(2·pair + g) + j` of tap `tap`, output block `col` (global, clamped).
fn load_b(tap: u32, pair: u32, g: u32, j: u32, col: u32) -> vec4<f32> {
    let cb = pair * 2u + g;
    let ok = cb < P.in_blocks;
    let row = (tap * P.w_blocks + P.in_block0 + min(cb, P.in_blocks - 1u)) * 4u + j;
    return select(vec4<f32>(0.0), wts[row * P.w_cols + col], ok);
}

// Epilogue for one pixel × one output block: accumulate, bias, residual, LeakyReLU, store.
fn store(p: u32, nb: u32, ohw: u32, acc: vec4<f32>) {
    if p >= ohw || nb >= P.out_blocks {
        return;
    }
    let idx = nb * ohw + p;
    var v = acc;
    if (P.flags & 1u) != 0u {
        v += vec4<f32>(outp[idx]);
    }
    if (P.flags & 2u) != 0u {
        v += bias[P.out_block0 + nb];
        if (P.flags & 4u) != 0u {
            v += vec4<f32>(res[idx]);
        }
        if (P.flags & 8u) != 0u {
            v = select(v, v * 0.01, v < vec4<f32>(0.0));
        }
    }
    outp[idx] = ActVec(v);
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) l: u32) {
    let m_tile = wg.y + wg.z * P.grid_y;
    // Uniform per workgroup (only the last z-slice of a very large grid has idle workgroups).
    if m_tile >= P.m_tiles {
        return;
    }
    let ohw = P.out_h * P.out_w;
    let ihw = P.in_h * P.in_w;
    let p0 = m_tile * BM;
    let nb0 = wg.x * BNB; // first output block of the tile, relative to out_block0

    // ---- loader roles (fixed for the whole K loop) ----
    // A: pixel l % 128 of the tile, group l / 128 of the step. Pixels past the image are clamped
    // to the last pixel: their results are computed but never stored.
    let la_g = l >> 7u;
    let lp = min(p0 + (l & 127u), ohw - 1u);
    let loy = lp / P.out_w;
    let lox = lp - loy * P.out_w;
    let pad = i32((KSIZE - 1u) / 2u);
    let iy0 = i32(loy * STRIDE) - pad;
    let ix0 = i32(lox * STRIDE) - pad;
    // B: row l / 32 of the step (group (l/32)/4, channel (l/32)%4), column block l % 32 of the tile,
    // clamped to the weight's last column (columns past out_blocks are computed, never stored).
    let lb_r = l >> 5u;
    let lb_g = lb_r >> 2u;
    let lb_j = lb_r & 3u;
    let lb_col = min(P.out_block0 + nb0 + (l & 31u), P.w_cols - 1u);

    // ---- compute roles: pixels tm + 16·i (i < 8), output blocks tn + 16·j (j < 2) ----
    // Consecutive invocations take consecutive pixels: conflict-free A reads, coalesced stores.
    let tm = l & 15u;
    let tn = l >> 4u;

    var tap = 0u;
    var pair = 0u;
    var tp = tap_pos(0u, iy0, ix0);
    var a_reg = load_a(tp, 0u, la_g, ihw);
    var b_reg = load_b(0u, 0u, lb_g, lb_j, lb_col);
    // Step tile slot of invocation l: A group·128 + pixel = l, B row·32 + block = l (l < 256).
    As[l] = a_reg;
    Bs[l] = b_reg;
    workgroupBarrier();

    var c00 = vec4<f32>(0.0);
    var c01 = vec4<f32>(0.0);
    var c10 = vec4<f32>(0.0);
    var c11 = vec4<f32>(0.0);
    var c20 = vec4<f32>(0.0);
    var c21 = vec4<f32>(0.0);
    var c30 = vec4<f32>(0.0);
    var c31 = vec4<f32>(0.0);
    var c40 = vec4<f32>(0.0);
    var c41 = vec4<f32>(0.0);
    var c50 = vec4<f32>(0.0);
    var c51 = vec4<f32>(0.0);
    var c60 = vec4<f32>(0.0);
    var c61 = vec4<f32>(0.0);
    var c70 = vec4<f32>(0.0);
    var c71 = vec4<f32>(0.0);

    for (var s = 0u; s < P.k_steps; s++) {
        // cur ∈ {0, 256}; all workgroup indices below are cur + (< 256).
        let cur = (s & 1u) * STEP;
        let more = s + 1u < P.k_steps;
        if more {
            // Advance to the next step (uniform branch) and start its global loads.
            pair += 1u;
            if pair == P.pairs {
                pair = 0u;
                tap += 1u;
                tp = tap_pos(tap, iy0, ix0);
            }
            a_reg = load_a(tp, pair, la_g, ihw);
            b_reg = load_b(tap, pair, lb_g, lb_j, lb_col);
        }

        // Group 0 of the step: B rows 0..3, A pixels at cur + tm + 16·i (≤ cur + 127).
        {
            let b00 = Bs[cur + tn];
            let b01 = Bs[cur + 32u + tn];
            let b02 = Bs[cur + 64u + tn];
            let b03 = Bs[cur + 96u + tn];
            let b10 = Bs[cur + 16u + tn];
            let b11 = Bs[cur + 48u + tn];
            let b12 = Bs[cur + 80u + tn];
            let b13 = Bs[cur + 112u + tn];
            var a = As[cur + tm];
            c00 = mac(c00, a, b00, b01, b02, b03);
            c01 = mac(c01, a, b10, b11, b12, b13);
            a = As[cur + 16u + tm];
            c10 = mac(c10, a, b00, b01, b02, b03);
            c11 = mac(c11, a, b10, b11, b12, b13);
            a = As[cur + 32u + tm];
            c20 = mac(c20, a, b00, b01, b02, b03);
            c21 = mac(c21, a, b10, b11, b12, b13);
            a = As[cur + 48u + tm];
            c30 = mac(c30, a, b00, b01, b02, b03);
            c31 = mac(c31, a, b10, b11, b12, b13);
            a = As[cur + 64u + tm];
            c40 = mac(c40, a, b00, b01, b02, b03);
            c41 = mac(c41, a, b10, b11, b12, b13);
            a = As[cur + 80u + tm];
            c50 = mac(c50, a, b00, b01, b02, b03);
            c51 = mac(c51, a, b10, b11, b12, b13);
            a = As[cur + 96u + tm];
            c60 = mac(c60, a, b00, b01, b02, b03);
            c61 = mac(c61, a, b10, b11, b12, b13);
            a = As[cur + 112u + tm];
            c70 = mac(c70, a, b00, b01, b02, b03);
            c71 = mac(c71, a, b10, b11, b12, b13);
        }
        // Group 1: B rows 4..7 (cur + 128 + ...), A pixels at cur + 128 + tm + 16·i (≤ cur + 255).
        {
            let b00 = Bs[cur + 128u + tn];
            let b01 = Bs[cur + 160u + tn];
            let b02 = Bs[cur + 192u + tn];
            let b03 = Bs[cur + 224u + tn];
            let b10 = Bs[cur + 144u + tn];
            let b11 = Bs[cur + 176u + tn];
            let b12 = Bs[cur + 208u + tn];
            let b13 = Bs[cur + 240u + tn];
            var a = As[cur + 128u + tm];
            c00 = mac(c00, a, b00, b01, b02, b03);
            c01 = mac(c01, a, b10, b11, b12, b13);
            a = As[cur + 144u + tm];
            c10 = mac(c10, a, b00, b01, b02, b03);
            c11 = mac(c11, a, b10, b11, b12, b13);
            a = As[cur + 160u + tm];
            c20 = mac(c20, a, b00, b01, b02, b03);
            c21 = mac(c21, a, b10, b11, b12, b13);
            a = As[cur + 176u + tm];
            c30 = mac(c30, a, b00, b01, b02, b03);
            c31 = mac(c31, a, b10, b11, b12, b13);
            a = As[cur + 192u + tm];
            c40 = mac(c40, a, b00, b01, b02, b03);
            c41 = mac(c41, a, b10, b11, b12, b13);
            a = As[cur + 208u + tm];
            c50 = mac(c50, a, b00, b01, b02, b03);
            c51 = mac(c51, a, b10, b11, b12, b13);
            a = As[cur + 224u + tm];
            c60 = mac(c60, a, b00, b01, b02, b03);
            c61 = mac(c61, a, b10, b11, b12, b13);
            a = As[cur + 240u + tm];
            c70 = mac(c70, a, b00, b01, b02, b03);
            c71 = mac(c71, a, b10, b11, b12, b13);
        }

        if more {
            // The other buffer was last read in step s−1, which every invocation finished before
            // passing that step's barrier.
            let nxt = STEP - cur;
            As[nxt + l] = a_reg;
            Bs[nxt + l] = b_reg;
        }
        workgroupBarrier();
    }

    let nb_0 = nb0 + tn;
    let nb_1 = nb0 + tn + 16u;
    let pp = p0 + tm;
    store(pp, nb_0, ohw, c00);
    store(pp, nb_1, ohw, c01);
    store(pp + 16u, nb_0, ohw, c10);
    store(pp + 16u, nb_1, ohw, c11);
    store(pp + 32u, nb_0, ohw, c20);
    store(pp + 32u, nb_1, ohw, c21);
    store(pp + 48u, nb_0, ohw, c30);
    store(pp + 48u, nb_1, ohw, c31);
    store(pp + 64u, nb_0, ohw, c40);
    store(pp + 64u, nb_1, ohw, c41);
    store(pp + 80u, nb_0, ohw, c50);
    store(pp + 80u, nb_1, ohw, c51);
    store(pp + 96u, nb_0, ohw, c60);
    store(pp + 96u, nb_1, ohw, c61);
    store(pp + 112u, nb_0, ohw, c70);
    store(pp + 112u, nb_1, ohw, c71);
}
