// One SGD step in place, as `torch.optim.SGD`: the L2 decay added to the gradient, then (with
// SGD_FLAG_MOMENTUM) the momentum buffer — this gradient on the first step (SGD_FLAG_FIRST), else
// μ·buffer + (1 − dampening)·d — and d replaced by the buffer (or d + μ·buffer, SGD_FLAG_NESTEROV);
// then p ← p − lr·d. Without momentum the buffer binding is a placeholder never read. CPU twin:
// `train::optim::Sgd::step`.

struct Params {
    n: u32,
    row_len: u32,
    flags: u32,
    _pad: u32,
    lr: f32,
    weight_decay: f32,
    momentum: f32,
    // 1 − dampening.
    keep: f32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> grad: array<f32>;
@group(0) @binding(2) var<storage, read_write> param: array<f32>;
@group(0) @binding(3) var<storage, read_write> momentum_buffer: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    if i >= P.n {
        return;
    }
    let p = param[i];
    var d = grad[i] + P.weight_decay * p;
    if (P.flags & SGD_FLAG_MOMENTUM) != 0u {
        var b = d;
        if (P.flags & SGD_FLAG_FIRST) == 0u {
            b = momentum_buffer[i] * P.momentum + P.keep * d;
        }
        momentum_buffer[i] = b;
        d = select(b, d + P.momentum * b, (P.flags & SGD_FLAG_NESTEROV) != 0u);
    }
    param[i] = p - P.lr * d;
}
