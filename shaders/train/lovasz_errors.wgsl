//! import train/lovasz_common.wgsl
// The sort's input: for each class row and pixel, the key of its error |fg − p_c| (`IGNORED_KEY` for
// a pixel labelled 0) and the pixel's index as the payload. CPU twin: `train::lovasz`.

@group(0) @binding(1) var<storage, read> probs: array<f32>;
@group(0) @binding(2) var<storage, read> labels: array<u32>;
@group(0) @binding(3) var<storage, read_write> keys: array<u32>;
@group(0) @binding(4) var<storage, read_write> pixels: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let p = wid.x * 256u + lid;
    let c = wid.y;
    if p >= P.n {
        return;
    }
    let image = p / P.plane;
    let label = labels[p];
    let fg = select(0.0, 1.0, label == c);
    let error = abs(fg - probs[(image * P.classes + c) * P.plane + p % P.plane]);
    let at = c * P.n + p;
    keys[at] = select(~bitcast<u32>(error), IGNORED_KEY, label == IGNORED_LABEL);
    pixels[at] = p;
}
