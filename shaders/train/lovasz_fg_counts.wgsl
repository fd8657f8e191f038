//! import train/lovasz_common.wgsl
// After the sort: how many entries of each block of a class's sorted row are pixels of that class
// (none in the ignored label's row), for the prefix count of the foreground along the order. CPU
// twin: `train::lovasz`.

@group(0) @binding(1) var<storage, read> labels: array<u32>;
@group(0) @binding(2) var<storage, read> pixels: array<u32>;
@group(0) @binding(3) var<storage, read_write> fg_counts: array<u32>;

var<workgroup> fg_in_block: atomic<u32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = wid.x;
    let c = wid.y;
    // Workgroup memory starts undefined (the library compiles without its zero-initialisation).
    if lid == 0u {
        atomicStore(&fg_in_block, 0u);
    }
    workgroupBarrier();
    let i = block * 256u + lid;
    if i < P.n && c != IGNORED_LABEL && labels[pixels[c * P.n + i]] == c {
        atomicAdd(&fg_in_block, 1u);
    }
    workgroupBarrier();
    if lid == 0u {
        fg_counts[c * P.blocks + block] = atomicLoad(&fg_in_block);
    }
}
