//! import train/hardest_common.wgsl
// The ties before each block: an exclusive prefix sum of the blocks' tie counts. One workgroup:
// each invocation sums a run of blocks, the runs' sums are scanned in workgroup memory, then each
// run is written. CPU twin: `train::cross_entropy::hardest`.

@group(0) @binding(1) var<storage, read> tie_counts: array<u32>;
@group(0) @binding(2) var<storage, read_write> tie_offsets: array<u32>;

var<workgroup> run_sums: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32) {
    let run = (P.blocks + 255u) / 256u;
    let first = lid * run;
    let end = min(first + run, P.blocks);
    var sum = 0u;
    for (var b = first; b < end; b++) {
        sum += tie_counts[b];
    }
    run_sums[lid] = sum;
    // Hillis–Steele inclusive scan of the 256 run sums.
    for (var step = 1u; step < 256u; step <<= 1u) {
        workgroupBarrier();
        let add = select(0u, run_sums[lid - step], lid >= step);
        workgroupBarrier();
        run_sums[lid] += add;
    }
    workgroupBarrier();
    var offset = run_sums[lid] - sum;
    for (var b = first; b < end; b++) {
        tie_offsets[b] = offset;
        offset += tie_counts[b];
    }
}
