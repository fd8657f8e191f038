// A gradient handed on unchanged: the residual add's backward (dy reaches both summands) and any
// tensor read twice, whose gradient is the sum of its readers'. `dst = src`, or `dst += src` when
// `accumulate` is set. CPU twin: `train::pointwise::residual_add_backward`, plus the tape's sum.

struct Params {
    n: u32,
    row_len: u32,
    accumulate: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    if i >= P.n {
        return;
    }
    var g = src[i];
    if P.accumulate != 0u {
        g = dst[i] + g;
    }
    dst[i] = g;
}
