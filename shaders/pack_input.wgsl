// Planar input tensor [C][H][W] f32 (what projection writes and `--save-input` shows) → the network's
// channel-blocked C4HW4 layout ([C/4][H][W] of vec4), zero channels appended up to a multiple of 4.
// CPU twin: `fidnet::gpu::conv::to_blocked`. `ActVec` (the activation type) comes from the generated prelude.

struct Params {
    hw: u32,
    channels: u32,
    blocks: u32,
    row_len: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> planar: array<f32>;
@group(0) @binding(2) var<storage, read_write> blocked: array<ActVec>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    // 2-D grid: row_len = 256 · workgroups in x (keeps each dimension under 65535 workgroups).
    let i = gid.y * P.row_len + gid.x;
    if i >= P.hw * P.blocks {
        return;
    }
    let b = i / P.hw;
    let p = i - b * P.hw;
    var v = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let c = b * 4u + j;
        if c < P.channels {
            v[j] = planar[c * P.hw + p];
        }
    }
    blocked[i] = ActVec(v);
}
