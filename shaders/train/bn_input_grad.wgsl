//! import train/bn_common.wgsl
// Train-mode BatchNorm's input gradient (the batch statistics depend on x too):
// dx = γ · inv_std / n · (n · dy − Σ dy − x̂ · Σ dy · x̂), with the sums `bn_grad_merge.wgsl` wrote
// as dβ and dγ. CPU twin: `train::batchnorm::batch_norm_train_backward`.

@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> dy: array<f32>;
@group(0) @binding(3) var<storage, read> stats: array<ChannelStats>;
@group(0) @binding(4) var<storage, read> gamma: array<f32>;
@group(0) @binding(5) var<storage, read> dgamma: array<f32>;
@group(0) @binding(6) var<storage, read> dbeta: array<f32>;
@group(0) @binding(7) var<storage, read_write> dx: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.y * P.row_len + gid.x;
    if i >= P.batch * P.channels * P.plane {
        return;
    }
    let c = channel_of(i);
    let s = stats[c];
    let n = f32(P.count);
    let xhat = (x[i] - s.mean) * s.inv_std;
    let scale = gamma[c] * s.inv_std / n;
    dx[i] = scale * (n * dy[i] - dbeta[c] - xhat * dgamma[c]);
}
