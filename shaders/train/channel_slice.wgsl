// The concatenation's backward: one input's channels `first .. first + channels` of the output's
// gradient (`[batch][src_channels][plane]`), written (or added, with `accumulate`) as that input's
// gradient `[batch][channels][plane]`. CPU twin: `train::fid::concat_backward`.

struct Params {
    batch: u32,
    channels: u32,
    src_channels: u32,
    first: u32,
    plane: u32,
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
    let image = P.channels * P.plane;
    if i >= P.batch * image {
        return;
    }
    let n = i / image;
    let within = i - n * image;
    var g = src[(n * P.src_channels + P.first) * P.plane + within];
    if P.accumulate != 0u {
        g = dst[i] + g;
    }
    dst[i] = g;
}
