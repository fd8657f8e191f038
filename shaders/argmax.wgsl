// Argmax over the logits' channels per pixel, lowest index wins ties (torch.argmax), on a C4HW4
// logits tensor. CPU twin: `fidnet::cpu::conv::argmax_channels`. The f16 variant replaces ActVec.

alias ActVec = vec4<f32>;

struct Params {
    hw: u32,
    classes: u32,
    row_len: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> logits: array<ActVec>;
@group(0) @binding(2) var<storage, read_write> labels: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.y * P.row_len + gid.x;
    if p >= P.hw {
        return;
    }
    var best = 0u;
    var best_v = f32(logits[p].x);
    let blocks = (P.classes + 3u) / 4u;
    for (var b = 0u; b < blocks; b++) {
        let v = vec4<f32>(logits[b * P.hw + p]);
        for (var j = 0u; j < 4u; j++) {
            let c = b * 4u + j;
            // Strictly greater: the first maximum wins.
            if c < P.classes && v[j] > best_v {
                best_v = v[j];
                best = c;
            }
        }
    }
    labels[p] = best;
}
