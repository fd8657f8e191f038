// Copies a band of rows of some channel blocks between two C4HW4 tensors of the same width: the head
// runs in row bands (its layers are 1×1, so each band is independent), gathering the band of its
// full-resolution inputs and scattering the band of logits back. CPU twin: row slicing of a planar
// tensor (`fidnet::gpu::layers::copy_rows_cpu`). `ActVec` (the activation type) comes from the generated prelude.

struct Params {
    w: u32,
    rows: u32,
    blocks: u32,
    row_len: u32,
    // First channel block, total rows and first row, in the source buffer and in the destination.
    src_block0: u32,
    src_h: u32,
    src_row0: u32,
    dst_block0: u32,
    dst_h: u32,
    dst_row0: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<ActVec>;
@group(0) @binding(2) var<storage, read_write> dst: array<ActVec>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    let band = P.rows * P.w;
    if i >= band * P.blocks {
        return;
    }
    let b = i / band;
    let p = i - b * band;
    let y = p / P.w;
    let x = p - y * P.w;
    dst[((P.dst_block0 + b) * P.dst_h + P.dst_row0 + y) * P.w + x] = src[((P.src_block0 + b) * P.src_h + P.src_row0 + y) * P.w + x];
}
