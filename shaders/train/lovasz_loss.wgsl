//! import train/lovasz_common.wgsl
//! import train/workgroup_sum.wgsl
// The loss: the blocks' shares of every class (0 for an absent one) added in a fixed order, over the
// number of present classes (0 when none is: the authors' code gives NaN there). One workgroup.
// CPU twin: `train::lovasz::lovasz_softmax`.

@group(0) @binding(1) var<storage, read> class_pixels: array<u32>;
@group(0) @binding(2) var<storage, read> loss_sums: array<f32>;
@group(0) @binding(3) var<storage, read_write> loss: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) lid: u32) {
    var s = 0.0;
    for (var b = lid; b < P.classes * P.blocks; b += 256u) {
        s += loss_sums[b];
    }
    let total = workgroup_sum(lid, vec2<f32>(s, 0.0)).x;
    var present = 0u;
    for (var c = 0u; c < P.classes; c++) {
        present += u32(c != IGNORED_LABEL && class_pixels[c] > 0u);
    }
    if lid == 0u {
        loss[0] = select(0.0, total / f32(present), present > 0u);
    }
}
