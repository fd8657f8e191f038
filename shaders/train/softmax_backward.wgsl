// The softmax's backward per pixel, scaled and written or added into the logits' gradient:
// grad_c (+)= weight · p_c · (dp_c − Σ_k p_k · dp_k), from the softmax output p (the authors' Lovász
// term, weighted 3, joins the cross-entropy's gradient this way). CPU twin:
// `train::softmax::softmax_backward`.

struct Params {
    batch: u32,
    classes: u32,
    plane: u32,
    row_len: u32,
    weight: f32,
    // 1: add into `grad`; 0: overwrite it.
    accumulate: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> probs: array<f32>;
@group(0) @binding(2) var<storage, read> dprobs: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.y * P.row_len + gid.x;
    if p >= P.batch * P.plane {
        return;
    }
    let n = p / P.plane;
    // Channel c of this pixel is at first + c · plane.
    let first = n * P.classes * P.plane + (p - n * P.plane);
    var weighted = 0.0;
    for (var c = 0u; c < P.classes; c++) {
        let at = first + c * P.plane;
        weighted += probs[at] * dprobs[at];
    }
    for (var c = 0u; c < P.classes; c++) {
        let at = first + c * P.plane;
        let g = P.weight * probs[at] * (dprobs[at] - weighted);
        grad[at] = select(g, grad[at] + g, P.accumulate != 0u);
    }
}
