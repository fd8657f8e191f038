// What the train-mode convolution's kernels (its forward and both gradients) share: the parameter
// block of one convolution over a batch of planar tensors (`x` `[batch][cin][in_h][in_w]`, `y` and
// `dy` `[batch][cout][out_h][out_w]`, OIHW weights, padding `(kernel − 1)/2` with zeros) and the tap
// arithmetic: which input position a tap of an output position reads. All three are implicit GEMMs in GRAD_TILE × GRAD_TILE workgroup tiles, 4 × 4 outputs
// per invocation, the reduction staged GRAD_STEP deep in workgroup memory.

struct Params {
    batch: u32,
    cin: u32,
    cout: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    kernel: u32,
    stride: u32,
    pad: u32,
    // The weight gradient's reduction over output pixels, in `chunks` chunks of `chunk` pixels.
    chunk: u32,
    chunks: u32,
    // Add to the gradient instead of writing it.
    accumulate: u32,
    row_len: u32,
    // The forward adds the bias.
    has_bias: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;

// The staged operands of one reduction step: [step][tile / 4] as vec4.
var<workgroup> a_tile: array<vec4<f32>, 256>;
var<workgroup> b_tile: array<vec4<f32>, 256>;

// The input coordinate tap `t` of output coordinate `o` reads (may be outside 0 .. len).
fn tap_source(o: u32, t: u32) -> i32 {
    return i32(P.stride * o + t) - i32(P.pad);
}

// One step of the 4 × 4 register tile: rows `row` (4 values of A) times columns `col` (4 of B).
fn multiply_step(acc: ptr<function, array<vec4<f32>, 4>>, row: u32, col: u32) {
    for (var k = 0u; k < GRAD_STEP; k++) {
        let a = a_tile[k * 16u + row];
        let b = b_tile[k * 16u + col];
        (*acc)[0] += a.x * b;
        (*acc)[1] += a.y * b;
        (*acc)[2] += a.z * b;
        (*acc)[3] += a.w * b;
    }
}
