// FID head, second half: acc ← LeakyReLU(acc + bias + Σ_k up_k(src_k)) where up_k is bilinear
// upsampling with align_corners=True of a coarse partial sum src_k = W_k · x_k (the head's 1×1 conv
// applied to the coarse FID slice before upsampling; both are linear, so this equals the conv of the
// upsampled concatenation). One invocation per output element (vec4 of 4 channels of one pixel).
// CPU twin: `fidnet::cpu::conv::upsample_bilinear_align_corners` + conv2d over the concatenation.
// The f16 variant replaces the ActVec alias.

alias ActVec = vec4<f32>;

struct Source {
    h: u32,
    w: u32,
    // (in − 1)/(out − 1) per axis, computed on the CPU in f32 (exact division, as the CPU twin does).
    scale_y: f32,
    scale_x: f32,
}

struct Params {
    out_h: u32,
    out_w: u32,
    // Channel blocks in this chunk, and the chunk's first global block (for the bias).
    blocks: u32,
    block0: u32,
    n_sources: u32,
    flags: u32, // 1 = add bias, 2 = LeakyReLU
    row_len: u32,
    // The accumulator holds output rows row0 .. row0 + out_h of the full image (the head runs in row
    // bands); the sources' taps are taken at the full-image row.
    row0: u32,
    src: array<Source, 3>,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read_write> acc: array<ActVec>;
@group(0) @binding(2) var<storage, read> bias: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> src0: array<ActVec>;
@group(0) @binding(4) var<storage, read> src1: array<ActVec>;
@group(0) @binding(5) var<storage, read> src2: array<ActVec>;

struct Tap {
    i00: u32,
    i01: u32,
    i10: u32,
    i11: u32,
    ly: f32,
    lx: f32,
}

// PyTorch upsample_bilinear2d (align_corners=True) source taps of output pixel (oy, ox) in block b.
fn taps(s: Source, b: u32, oy: u32, ox: u32) -> Tap {
    let sy = f32(oy) * s.scale_y;
    let sx = f32(ox) * s.scale_x;
    let y0 = min(u32(floor(sy)), s.h - 1u);
    let x0 = min(u32(floor(sx)), s.w - 1u);
    let y1 = min(y0 + 1u, s.h - 1u);
    let x1 = min(x0 + 1u, s.w - 1u);
    let base = b * s.h * s.w;
    var t: Tap;
    t.i00 = base + y0 * s.w + x0;
    t.i01 = base + y0 * s.w + x1;
    t.i10 = base + y1 * s.w + x0;
    t.i11 = base + y1 * s.w + x1;
    t.ly = sy - f32(y0);
    t.lx = sx - f32(x0);
    return t;
}

fn blend(t: Tap, v00: vec4<f32>, v01: vec4<f32>, v10: vec4<f32>, v11: vec4<f32>) -> vec4<f32> {
    let wy0 = 1.0 - t.ly;
    let wx0 = 1.0 - t.lx;
    return wy0 * (wx0 * v00 + t.lx * v01) + t.ly * (wx0 * v10 + t.lx * v11);
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    let hw = P.out_h * P.out_w;
    if i >= hw * P.blocks {
        return;
    }
    let b = i / hw;
    let p = i - b * hw;
    let oy_band = p / P.out_w;
    let ox = p - oy_band * P.out_w;
    let oy = oy_band + P.row0;
    var v = vec4<f32>(acc[i]);
    if P.n_sources > 0u {
        let t = taps(P.src[0], b, oy, ox);
        v += blend(t, vec4<f32>(src0[t.i00]), vec4<f32>(src0[t.i01]), vec4<f32>(src0[t.i10]), vec4<f32>(src0[t.i11]));
    }
    if P.n_sources > 1u {
        let t = taps(P.src[1], b, oy, ox);
        v += blend(t, vec4<f32>(src1[t.i00]), vec4<f32>(src1[t.i01]), vec4<f32>(src1[t.i10]), vec4<f32>(src1[t.i11]));
    }
    if P.n_sources > 2u {
        let t = taps(P.src[2], b, oy, ox);
        v += blend(t, vec4<f32>(src2[t.i00]), vec4<f32>(src2[t.i01]), vec4<f32>(src2[t.i10]), vec4<f32>(src2[t.i11]));
    }
    if (P.flags & 1u) != 0u {
        v += bias[P.block0 + b];
    }
    if (P.flags & 2u) != 0u {
        v = select(v, v * 0.01, v < vec4<f32>(0.0));
    }
    acc[i] = ActVec(v);
}
