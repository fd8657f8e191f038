//! import conv_taps.wgsl
// Convolution (1×1 pad 0 or 3×3 pad 1, stride 1 or 2) as an implicit GEMM without workgroup memory:
// the workgroup is one subgroup, and the weights reach its lanes by subgroup shuffles instead of
// workgroup-memory reads. Same function, layouts and fused epilogue as `conv.wgsl` (weights packed by
// `fidnet::gpu::conv::pack_weights`, C4HW4 activations); CPU twin `fidnet::cpu::conv::conv2d`; host
// side `fidnet::gpu::conv` (variant `ConvVariant::Subgroup`).
//
// Tile: SG lanes (the device's fixed subgroup size) × SP pixels each (lane l owns pixels
// p0 + l + SG·i) × SNB output channel blocks, SP·SNB vec4 accumulators per lane. Per input channel
// block of one tap the tile needs 4 K rows × SNB blocks = 4·SNB weight vec4; each lane loads SQ of
// them (value v = lane + SG·q) and value v reaches every lane as `subgroupShuffle(wq[v / SG], v % SG)`.
// Every loaded element is thus read once per subgroup (each A vec4 feeds 4·SNB FMAs, each weight
// vec4 SG·SP of them) and no barrier is needed. Why it exists: where workgroup-memory reads cost as
// much as global ones (a CPU Vulkan driver runs every lane-varying load as a loop over the lanes) or
// subgroup shuffles are cheap (Intel, Apple GPUs' simd broadcasts), it beats the shared-memory tiles;
// the tuner decides per adapter.
//
// Host constants (prelude): SG (8, 16, 32 or 64), SP (4), SNB (8), SQ = ⌈4·SNB / SG⌉ (4, 2 or 1). The
// calls below are written out for SP = 4 and SNB = 8, which the host asserts at compile time.
//
// Bounds: pixel, channel block and weight column are clamped before every load; padding taps are
// zeroed with `select`; the epilogue store is predicated. Every loop has a uniform trip count, so the
// shuffles run in uniform control flow with all lanes active.

// KSIZE, STRIDE, `window` and `tap_pos`: `conv_taps.wgsl`.

// Accumulators [pixel i][block b] at i·SNB + b, the tap's A vec4 per pixel, this lane's weight vec4s
// (slots q < SQ used). Every index below is a constant once `col` is inlined, so a compiler keeps
// all of them in registers (a loop over them would index them dynamically).
var<private> acc: array<vec4<f32>, 32>;
var<private> a: array<vec4<f32>, 4>;
var<private> wq: array<vec4<f32>, 4>;

// K row r (input channel 4·cb + r) × output block b: weight value v = r·SNB + b, shuffled from the lane
// that loaded it, times channel r of each pixel's A vec4.
fn col(r: u32, b: u32) {
    let v = r * SNB + b;
    let x = subgroupShuffle(wq[v / SG], v % SG);
    acc[b] = fma(x, vec4<f32>(a[0][r]), acc[b]);
    acc[SNB + b] = fma(x, vec4<f32>(a[1][r]), acc[SNB + b]);
    acc[2u * SNB + b] = fma(x, vec4<f32>(a[2][r]), acc[2u * SNB + b]);
    acc[3u * SNB + b] = fma(x, vec4<f32>(a[3][r]), acc[3u * SNB + b]);
}

// The SNB blocks of K row r.
fn row(r: u32) {
    col(r, 0u);
    col(r, 1u);
    col(r, 2u);
    col(r, 3u);
    col(r, 4u);
    col(r, 5u);
    col(r, 6u);
    col(r, 7u);
}

// Weight slot q of this lane: value v = lane + SG·q is K row v / SNB (rows ≥ 4 only when SG > 4·SNB:
// clamped, never shuffled), column block nb0 + v % SNB (clamped to the weight's last column).
fn load_w(row0: u32, lane: u32, nb0: u32, q: u32) -> vec4<f32> {
    let v = lane + SG * q;
    let r = min(v / SNB, 3u);
    let c = min(P.out_block0 + nb0 + v % SNB, P.w_cols - 1u);
    return wts[(row0 + r) * P.w_cols + c];
}

// Pixel i's SNB results through the epilogue.
fn store_pixel(p: u32, i: u32, nb0: u32, ohw: u32) {
    store(p, nb0, ohw, acc[i * SNB]);
    store(p, nb0 + 1u, ohw, acc[i * SNB + 1u]);
    store(p, nb0 + 2u, ohw, acc[i * SNB + 2u]);
    store(p, nb0 + 3u, ohw, acc[i * SNB + 3u]);
    store(p, nb0 + 4u, ohw, acc[i * SNB + 4u]);
    store(p, nb0 + 5u, ohw, acc[i * SNB + 5u]);
    store(p, nb0 + 6u, ohw, acc[i * SNB + 6u]);
    store(p, nb0 + 7u, ohw, acc[i * SNB + 7u]);
}

fn load_a(tp: TapPos, cb: u32, ihw: u32) -> vec4<f32> {
    let v = vec4<f32>(inp[cb * ihw + tp.base]);
    return select(vec4<f32>(0.0), v, tp.valid);
}

@compute @workgroup_size(SG)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(subgroup_invocation_id) lane: u32) {
    let m_tile = wg.y + wg.z * P.grid_y;
    // Uniform per workgroup (only the last z-slice of a very large grid has idle workgroups).
    if m_tile >= P.m_tiles {
        return;
    }
    let ohw = P.out_h * P.out_w;
    let ihw = P.in_h * P.in_w;
    let p0 = m_tile * SG * SP + lane;
    let nb0 = wg.x * SNB;
    // Pixels past the image are clamped to the last one: computed, never stored.
    let px0 = min(p0, ohw - 1u);
    let px1 = min(p0 + SG, ohw - 1u);
    let px2 = min(p0 + 2u * SG, ohw - 1u);
    let px3 = min(p0 + 3u * SG, ohw - 1u);
    let w0 = window(px0);
    let w1 = window(px1);
    let w2 = window(px2);
    let w3 = window(px3);
    acc = array<vec4<f32>, 32>();
    for (var tap = 0u; tap < KSIZE * KSIZE; tap++) {
        let t0 = tap_pos(tap, w0);
        let t1 = tap_pos(tap, w1);
        let t2 = tap_pos(tap, w2);
        let t3 = tap_pos(tap, w3);
        for (var cb = 0u; cb < P.in_blocks; cb++) {
            a[0] = load_a(t0, cb, ihw);
            a[1] = load_a(t1, cb, ihw);
            a[2] = load_a(t2, cb, ihw);
            a[3] = load_a(t3, cb, ihw);
            let row0 = (tap * P.w_blocks + P.in_block0 + cb) * 4u;
            wq[0] = load_w(row0, lane, nb0, 0u);
            if SQ > 1u {
                wq[1] = load_w(row0, lane, nb0, 1u);
            }
            if SQ > 2u {
                wq[2] = load_w(row0, lane, nb0, 2u);
                wq[3] = load_w(row0, lane, nb0, 3u);
            }
            row(0u);
            row(1u);
            row(2u);
            row(3u);
        }
    }
    store_pixel(p0, 0u, nb0, ohw);
    store_pixel(p0 + SG, 1u, nb0, ohw);
    store_pixel(p0 + 2u * SG, 2u, nb0, ohw);
    store_pixel(p0 + 3u * SG, 3u, nb0, ohw);
}
