//! import train/lovasz_common.wgsl
// An exclusive prefix sum, in place, of each row of `scan_len` counts (workgroup_id.x the row), and
// each row's total. One workgroup a row: each invocation sums a run of counts, the runs' sums are
// scanned in workgroup memory, then each run is rewritten. Used for the radix passes' digit counts
// and for the sorted rows' foreground counts (whose totals are each class's pixel count). CPU twin:
// `train::lovasz`.

@group(0) @binding(1) var<storage, read_write> values: array<u32>;
@group(0) @binding(2) var<storage, read_write> totals: array<u32>;

var<workgroup> run_sums: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = wid.x * P.scan_len;
    let run = (P.scan_len + 255u) / 256u;
    let first = min(lid * run, P.scan_len);
    let end = min(first + run, P.scan_len);
    var sum = 0u;
    for (var i = first; i < end; i++) {
        sum += values[row + i];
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
    for (var i = first; i < end; i++) {
        let count = values[row + i];
        values[row + i] = offset;
        offset += count;
    }
    if lid == 255u {
        totals[wid.x] = run_sums[255];
    }
}
