// Argmax over the logits' channels per pixel, lowest index wins ties (torch.argmax), on a C4HW4
// logits tensor. CPU twin: `fidnet::cpu::conv::argmax_channels`. `ActVec` (the activation type) comes from the generated prelude.
// A non-finite logit sets the flag word `labels[hw]` (cleared by the host before the frame), so that
// a frame whose network overflowed is an error instead of all-0 labels; CPU twin: the finiteness
// check of `fidnet::pipeline::run_cpu`.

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
    var non_finite = false;
    var best = 0u;
    var best_v = f32(logits[p].x);
    let blocks = (P.classes + 3u) / 4u;
    for (var b = 0u; b < blocks; b++) {
        let v = vec4<f32>(logits[b * P.hw + p]);
        for (var j = 0u; j < 4u; j++) {
            let c = b * 4u + j;
            // WGSL has no isNan/isInf: an all-ones exponent is NaN or ±∞.
            non_finite = non_finite || (c < P.classes && (bitcast<u32>(v[j]) & 0x7f800000u) == 0x7f800000u);
            // Strictly greater: the first maximum wins.
            if c < P.classes && v[j] > best_v {
                best_v = v[j];
                best = c;
            }
        }
    }
    labels[p] = best;
    if non_finite {
        // Every writer stores the same value: no atomic needed.
        labels[P.hw] = 1u;
    }
}
