// One AdamW step in place on a flat f32 weight buffer and its two moments, in PyTorch's order
// (decoupled decay first, then Adam's step with the bias corrections). The host works the step's
// scalars out in f64 and rounds each to f32, as PyTorch does with Python floats. CPU twin:
// `train::optim::AdamW::step`.

struct Params {
    n: u32,
    row_len: u32,
    // 1 − lr · weight_decay.
    decay: f32,
    // 1 − β1, 1 − β2, β2.
    w1: f32,
    w2: f32,
    beta2: f32,
    // lr / (1 − β1^t), √(1 − β2^t).
    step_size: f32,
    correction2_sqrt: f32,
    eps: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> grad: array<f32>;
@group(0) @binding(2) var<storage, read_write> param: array<f32>;
@group(0) @binding(3) var<storage, read_write> exp_avg: array<f32>;
@group(0) @binding(4) var<storage, read_write> exp_avg_sq: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    if i >= P.n {
        return;
    }
    let g = grad[i];
    let p = param[i] * P.decay;
    let m = exp_avg[i] + P.w1 * (g - exp_avg[i]);
    let v = exp_avg_sq[i] * P.beta2 + P.w2 * g * g;
    exp_avg[i] = m;
    exp_avg_sq[i] = v;
    param[i] = p - P.step_size * (m / (sqrt(v) / P.correction2_sqrt + P.eps));
}
