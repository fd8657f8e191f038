// A 256-wide workgroup's sum of one vec2 per invocation, in a fixed tree order (no atomics, the same
// result on every run). Call it from uniform control flow; every invocation gets the total.

var<workgroup> partial_sums: array<vec2<f32>, 256>;

fn workgroup_sum(lid: u32, v: vec2<f32>) -> vec2<f32> {
    // Earlier readers of the previous total are done before it is overwritten.
    workgroupBarrier();
    partial_sums[lid] = v;
    for (var half = 128u; half > 0u; half >>= 1u) {
        workgroupBarrier();
        if lid < half {
            partial_sums[lid] += partial_sums[lid + half];
        }
    }
    workgroupBarrier();
    return partial_sums[0];
}
