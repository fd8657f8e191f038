// LeakyReLU's backward: dx = dy where the saved output is positive, slope · dy elsewhere (PyTorch's
// rule, x > 0; the output has the sign of the input, so the saved output serves). The slope is the
// host's (`fidnet::train::pointwise::LEAKY_SLOPE`). CPU twin: `train::pointwise::leaky_relu_backward`.

struct Params {
    n: u32,
    row_len: u32,
    slope: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> y: array<f32>;
@group(0) @binding(2) var<storage, read> dy: array<f32>;
@group(0) @binding(3) var<storage, read_write> dx: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    if i >= P.n {
        return;
    }
    let d = dy[i];
    dx[i] = select(d * P.slope, d, y[i] > 0.0);
}
