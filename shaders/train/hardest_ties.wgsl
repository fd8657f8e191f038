//! import train/hardest_common.wgsl
// After the radix select: how many pixels of each 256-pixel block have the k-th largest key, for
// the ties to be taken in pixel order. CPU twin: `train::cross_entropy::hardest`.

@group(0) @binding(1) var<storage, read> losses: array<f32>;
@group(0) @binding(2) var<storage, read> state: SelectState;
@group(0) @binding(3) var<storage, read_write> tie_counts: array<u32>;

var<workgroup> ties: atomic<u32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    // Workgroup memory starts undefined (the library compiles without its zero-initialisation).
    if lid == 0u {
        atomicStore(&ties, 0u);
    }
    workgroupBarrier();
    let i = gid.y * P.row_len + gid.x;
    if i < P.n && order_key(losses[i]) == state.prefix {
        atomicAdd(&ties, 1u);
    }
    workgroupBarrier();
    let block = i / 256u;
    if lid == 0u && block < P.blocks {
        tie_counts[block] = atomicLoad(&ties);
    }
}
