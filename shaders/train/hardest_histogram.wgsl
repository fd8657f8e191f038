//! import train/hardest_common.wgsl
// One pass of the radix select: the histogram of digit `shift .. shift + 8` of the keys that share
// the bits decided so far (integer atomics: counts, the same on every run). CPU twin:
// `train::cross_entropy::hardest`.

@group(0) @binding(1) var<storage, read> losses: array<f32>;
@group(0) @binding(2) var<storage, read> state: SelectState;
@group(0) @binding(3) var<storage, read_write> histogram: array<atomic<u32>, 256>;

var<workgroup> local_histogram: array<atomic<u32>, 256>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    // Workgroup memory starts undefined (the library compiles without its zero-initialisation).
    atomicStore(&local_histogram[lid], 0u);
    workgroupBarrier();
    let i = gid.y * P.row_len + gid.x;
    let mask = decided_mask(P.shift);
    if i < P.n {
        let key = order_key(losses[i]);
        if (key & mask) == (state.prefix & mask) {
            atomicAdd(&local_histogram[(key >> P.shift) & 255u], 1u);
        }
    }
    workgroupBarrier();
    let count = atomicLoad(&local_histogram[lid]);
    if count != 0u {
        atomicAdd(&histogram[lid], count);
    }
}
