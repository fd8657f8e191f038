//! import train/bn_common.wgsl
// The running statistics move towards the batch's (PyTorch): mean ← m·batch_mean + (1 − m)·mean,
// var ← m·(batch_var · n/(n − 1)) + (1 − m)·var, the unbiased batch variance. One invocation per
// channel. CPU twin: `train::batchnorm::update_running_stats`.

@group(0) @binding(1) var<storage, read> stats: array<ChannelStats>;
@group(0) @binding(2) var<storage, read_write> running_mean: array<f32>;
@group(0) @binding(3) var<storage, read_write> running_var: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.y * P.row_len + gid.x;
    if c >= P.channels {
        return;
    }
    let s = stats[c];
    running_mean[c] = P.momentum * s.mean + P.keep * running_mean[c];
    running_var[c] = P.momentum * (s.variance * P.unbias) + P.keep * running_var[c];
}
