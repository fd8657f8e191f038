//! import train/hardest_common.wgsl
//! import train/workgroup_sum.wgsl
// The chosen pixels: every key above the k-th largest, and the first `remaining` of the pixels at it
// in pixel order (a tie's rank is its block's offset plus the ties before it in the block); each
// block's sum of the chosen losses for the mean. CPU twin: `train::cross_entropy::hardest`.

@group(0) @binding(1) var<storage, read> losses: array<f32>;
@group(0) @binding(2) var<storage, read> state: SelectState;
@group(0) @binding(3) var<storage, read> tie_offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> chosen: array<u32>;
@group(0) @binding(5) var<storage, read_write> loss_sums: array<f32>;

var<workgroup> tie_ranks: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = gid.y * P.row_len + gid.x;
    let block = i / 256u;
    let inside = i < P.n;
    var loss = 0.0;
    var key = 0u;
    if inside {
        loss = losses[i];
        key = order_key(loss);
    }
    let tie = inside && key == state.prefix;
    tie_ranks[lid] = u32(tie);
    // Hillis–Steele inclusive scan of the block's tie flags.
    for (var step = 1u; step < 256u; step <<= 1u) {
        workgroupBarrier();
        let add = select(0u, tie_ranks[lid - step], lid >= step);
        workgroupBarrier();
        tie_ranks[lid] += add;
    }
    workgroupBarrier();
    var pick = false;
    if inside {
        let rank = tie_offsets[block] + tie_ranks[lid] - u32(tie);
        pick = key > state.prefix || (tie && rank < state.remaining);
        chosen[i] = u32(pick);
    }
    let total = workgroup_sum(lid, vec2<f32>(select(0.0, loss, pick), 0.0)).x;
    if lid == 0u && block < P.blocks {
        loss_sums[block] = total;
    }
}
