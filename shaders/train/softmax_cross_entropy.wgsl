// The authors' weighted, masked cross-entropy per pixel with its logits' gradient: loss[p] =
// w[y] · (log Σ_c exp z_c − z_y) · mask[p], and grad[c] = w[y] · mask[p] / k · (softmax_c − [c = y]),
// where k is the number of pixels the loss averages; the softmax itself is written too, for the
// Lovász term (`lovasz_*.wgsl`). The hardest-15 % selection (which zeroes the gradient of the pixels
// it leaves out, k being the chosen count) is a later pass. Labels are checked on the host before
// upload (`train::cross_entropy::check_labels`); one past the classes gives 0 here. CPU twins:
// `train::cross_entropy::pixel_losses` and `weighted_cross_entropy`, `train::softmax::softmax_forward`.

struct Params {
    batch: u32,
    classes: u32,
    plane: u32,
    row_len: u32,
    // The pixels the loss averages (as f32).
    k: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> logits: array<f32>;
@group(0) @binding(2) var<storage, read> labels: array<u32>;
@group(0) @binding(3) var<storage, read> mask: array<f32>;
@group(0) @binding(4) var<storage, read> weights: array<f32>;
@group(0) @binding(5) var<storage, read_write> losses: array<f32>;
@group(0) @binding(6) var<storage, read_write> grad: array<f32>;
@group(0) @binding(7) var<storage, read_write> probs: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let p = gid.y * P.row_len + gid.x;
    if p >= P.batch * P.plane {
        return;
    }
    let n = p / P.plane;
    // Channel c of this pixel is at first + c · plane.
    let first = n * P.classes * P.plane + (p - n * P.plane);
    var top = logits[first];
    for (var c = 1u; c < P.classes; c++) {
        top = max(top, logits[first + c * P.plane]);
    }
    var sum = 0.0;
    for (var c = 0u; c < P.classes; c++) {
        sum += exp(logits[first + c * P.plane] - top);
    }
    let lse = top + log(sum);
    let y = labels[p];
    let known = y < P.classes;
    let yc = select(0u, y, known);
    let w = select(0.0, weights[yc], known);
    losses[p] = w * (lse - logits[first + yc * P.plane]) * mask[p];
    let scale = w * mask[p] / P.k;
    for (var c = 0u; c < P.classes; c++) {
        let at = first + c * P.plane;
        let p = exp(logits[at] - lse);
        probs[at] = p;
        grad[at] = scale * (p - select(0.0, 1.0, c == yc));
    }
}
