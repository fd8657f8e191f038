//! import projection_params.wgsl
// Exact f32 arithmetic, so that GPU results are bit-identical to the CPU reference.
//
// Vulkan lets a driver fuse a*b+c into one fma and, without the NoContraction decoration (naga emits none),
// apply value-changing algebra such as c - (c - a) -> a. Every rounded result that matters therefore goes
// through `o()`: an XOR with `params.zero`, a storage-buffer value that is 0 but unknown to the compiler,
// so each + - * below is exactly one IEEE round-to-nearest f32 operation (which Vulkan guarantees for them).
// Division and sqrt carry no such guarantee (2.5 ulp / inherited from inversesqrt); `div_cr` and `sqrt_cr`
// correct the hardware result to the correctly rounded one with an exact residual.

fn o(v: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(v) ^ params.zero);
}
fn add(a: f32, b: f32) -> f32 {
    return o(a + b);
}
fn sub(a: f32, b: f32) -> f32 {
    return o(a - b);
}
fn mul(a: f32, b: f32) -> f32 {
    return o(a * b);
}

// Knuth's TwoSum: (s, e) with s = fl(a + b) and s + e = a + b exactly.
fn two_sum(a: f32, b: f32) -> vec2<f32> {
    let s = add(a, b);
    let bb = sub(s, a);
    return vec2<f32>(s, add(sub(a, sub(s, bb)), sub(b, bb)));
}

// Veltkamp split into two 12-bit halves.
fn split12(a: f32) -> vec2<f32> {
    let c = mul(4097.0, a);
    let hi = sub(c, sub(c, a));
    return vec2<f32>(hi, sub(a, hi));
}

// Dekker's product: (p, e) with p = fl(a · b) and p + e = a · b exactly (no fma needed).
fn two_prod(a: f32, b: f32) -> vec2<f32> {
    let p = mul(a, b);
    let sa = split12(a);
    let sb = split12(b);
    let e = add(add(add(sub(mul(sa.x, sb.x), p), mul(sa.x, sb.y)), mul(sa.y, sb.x)), mul(sa.y, sb.y));
    return vec2<f32>(p, e);
}

fn next_up_pos(v: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(v) + 1u);
}
fn next_down_pos(v: f32) -> f32 {
    return bitcast<f32>(bitcast<u32>(v) - 1u);
}

// r.x + r.y > t for a TwoSum pair (r.x = fl(r.x + r.y)) and a representable t.
fn pair_gt(r: vec2<f32>, t: f32) -> bool {
    return r.x > t || (r.x == t && r.y > 0.0);
}
fn pair_lt(r: vec2<f32>, t: f32) -> bool {
    return r.x < t || (r.x == t && r.y < 0.0);
}

// Correctly rounded a / b for finite b != 0 and normal operands and result (ties cannot occur in division).
fn div_cr(a: f32, b: f32) -> f32 {
    let sign = (bitcast<u32>(a) ^ bitcast<u32>(b)) & 0x80000000u;
    let n = abs(a);
    let d = abs(b);
    var q = o(n / d);
    if (n == 0.0 || q == 0.0) {
        return bitcast<f32>(bitcast<u32>(q) | sign);
    }
    for (var it = 0u; it < 4u; it++) {
        // Residual n - q·d, exact: p is within a factor 2 of n (Sterbenz) and e is the product's error.
        let pe = two_prod(q, d);
        let r = two_sum(sub(n, pe.x), -pe.y);
        let up = next_up_pos(q);
        if (pair_gt(r, mul(mul(0.5, sub(up, q)), d))) {
            q = up;
            continue;
        }
        let dn = next_down_pos(q);
        if (pair_lt(r, -mul(mul(0.5, sub(q, dn)), d))) {
            q = dn;
            continue;
        }
        break;
    }
    return bitcast<f32>(bitcast<u32>(q) | sign);
}

// Correctly rounded sqrt(a) for a normal, finite a > 0.
fn sqrt_cr(a: f32) -> f32 {
    var s = o(sqrt(a));
    for (var it = 0u; it < 4u; it++) {
        // r = a - s² exactly; it is a multiple of ulp(s)², so the midpoint tests reduce to r vs ±s·ulp.
        let pe = two_prod(s, s);
        let r = two_sum(sub(a, pe.x), -pe.y);
        let up = next_up_pos(s);
        if (pair_gt(r, mul(s, sub(up, s)))) {
            s = up;
            continue;
        }
        let dn = next_down_pos(s);
        if (!pair_gt(r, -mul(s, sub(s, dn)))) {
            s = dn;
            continue;
        }
        break;
    }
    return s;
}

// Round-to-odd a + b: exact sums stay, an inexact one becomes the neighbour with an odd last bit.
fn add_odd(a: f32, b: f32) -> f32 {
    let s = two_sum(a, b);
    let bits = bitcast<u32>(s.x);
    if (s.y == 0.0 || (bits & 1u) != 0u) {
        return s.x;
    }
    // s.x is even: step one ulp towards the exact sum (bits order like magnitudes).
    let grow = (s.y > 0.0) == (s.x > 0.0);
    return bitcast<f32>(select(bits - 1u, bits + 1u, grow));
}

// Correctly rounded a·b + c, whatever the driver does with WGSL `fma` (Vulkan allows it to be unfused):
// Boldo & Melquiond's emulation, RN(th + RO(tl + ul)) with a·b = uh + ul and c + uh = th + tl.
fn fma_exact(a: f32, b: f32, c: f32) -> f32 {
    let u = two_prod(a, b);
    let t = two_sum(c, u.x);
    return add(t.x, add_odd(t.y, u.y));
}
