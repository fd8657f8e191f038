//! import train/hardest_common.wgsl
// One pass of the radix select, decided: from the top digit down, the digit whose bucket holds the
// `remaining`-th largest key (k on the first pass); the keys above it are all chosen, so `remaining`
// drops by their count. One workgroup; it clears the histogram for the next pass. CPU twin:
// `train::cross_entropy::hardest`.

@group(0) @binding(1) var<storage, read_write> histogram: array<atomic<u32>, 256>;
@group(0) @binding(2) var<storage, read_write> state: SelectState;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32) {
    if lid == 0u {
        var remaining = select(state.remaining, P.k, P.shift == 24u);
        var digit = 0u;
        for (var d = 255i; d >= 0; d--) {
            let count = atomicLoad(&histogram[d]);
            if count >= remaining {
                digit = u32(d);
                break;
            }
            remaining -= count;
        }
        let prefix = select(state.prefix & decided_mask(P.shift), 0u, P.shift == 24u);
        state = SelectState(prefix | (digit << P.shift), remaining);
    }
    storageBarrier();
    workgroupBarrier();
    atomicStore(&histogram[lid], 0u);
}
