//! import train/bn_common.wgsl
// Train-mode BatchNorm's output: y = (x − mean) · (γ / √(var + ε)) + β with the batch's statistics.
// CPU twin: `train::batchnorm::batch_norm_train_forward`.

@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> stats: array<ChannelStats>;
@group(0) @binding(3) var<storage, read> gamma: array<f32>;
@group(0) @binding(4) var<storage, read> beta: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    if i >= P.batch * P.channels * P.plane {
        return;
    }
    let c = channel_of(i);
    let s = stats[c];
    y[i] = (x[i] - s.mean) * (s.inv_std * gamma[c]) + beta[c];
}
