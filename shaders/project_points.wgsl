// Per point: depth, pixel and the first z-buffer pass (docs/reference.md §1, `projection::project`).
//
// Every quantity is bit-identical to the CPU reference: depth = sqrt((x² + y²) + z²) with exact ops and a
// correctly rounded sqrt; yaw = -atan2f(y, x) with glibc's variant of the Sun fdlibm algorithm (what Rust's
// f32::atan2 calls on Linux), on exact ops; the column and row come from step tables the CPU built by bisection
// over the reference's own f32 formulas (column from yaw, row from z/depth), so no GPU asin or floor
// rounding can move a point to a neighbouring pixel.
// Then the depth's bits (positive floats order like u32) are folded into the pixel with atomicMax of the
// complement, so that a zero-cleared buffer means "empty" and the closest point wins.

@group(0) @binding(1) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> rings: array<u32>;
@group(0) @binding(3) var<storage, read> tables: array<u32>;
@group(0) @binding(4) var<storage, read_write> pixel: array<u32>;
@group(0) @binding(5) var<storage, read_write> unproj: array<f32>;
@group(0) @binding(6) var<storage, read_write> zdepth: array<atomic<u32>>;

const NOT_PROJECTED: u32 = 0xffffffffu;

fn is_finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

// Monotone map of f32 onto u32 (-0 sorts just below +0).
fn ordered_key(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    return select(b | 0x80000000u, ~b, (b & 0x80000000u) != 0u);
}

// Value of a step function: the entry of the last threshold <= key, `base` below the first.
fn step_lookup(off: u32, count: u32, base: u32, key: u32) -> u32 {
    var lo = 0u;
    var hi = count;
    while (lo < hi) {
        let mid = (lo + hi) / 2u;
        if (tables[off + 2u * mid] <= key) {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    if (lo == 0u) {
        return base;
    }
    return tables[off + 2u * (lo - 1u) + 1u];
}

// fdlibm atanf (the glibc flavour with the 11-term polynomial), on exact ops.
fn atanf_fd(x0: f32) -> f32 {
    let hx = bitcast<u32>(x0);
    let ix = hx & 0x7fffffffu;
    let neg = (hx >> 31u) != 0u;
    if (ix >= 0x4c000000u) {
        // |x| >= 2^25 (NaN never reaches here)
        let r = add(bitcast<f32>(0x3fc90fdau), bitcast<f32>(0x33a22168u));
        return select(r, -r, neg);
    }
    var x = x0;
    var id = -1;
    if (ix < 0x3ee00000u) {
        // |x| < 0.4375
        if (ix < 0x31000000u) {
            return x0;
        }
    } else {
        x = abs(x0);
        if (ix < 0x3f980000u) {
            if (ix < 0x3f300000u) {
                id = 0;
                x = div_cr(sub(mul(2.0, x), 1.0), add(2.0, x));
            } else {
                id = 1;
                x = div_cr(sub(x, 1.0), add(x, 1.0));
            }
        } else {
            if (ix < 0x401c0000u) {
                id = 2;
                x = div_cr(sub(x, 1.5), add(1.0, mul(1.5, x)));
            } else {
                id = 3;
                x = div_cr(-1.0, x);
            }
        }
    }
    let z = mul(x, x);
    let w = mul(z, z);
    let a0 = bitcast<f32>(0x3eaaaaabu);
    let a1 = bitcast<f32>(0xbe4ccccdu);
    let a2 = bitcast<f32>(0x3e124925u);
    let a3 = bitcast<f32>(0xbde38e38u);
    let a4 = bitcast<f32>(0x3dba2e6eu);
    let a5 = bitcast<f32>(0xbd9d8795u);
    let a6 = bitcast<f32>(0x3d886b35u);
    let a7 = bitcast<f32>(0xbd6ef16bu);
    let a8 = bitcast<f32>(0x3d4bda59u);
    let a9 = bitcast<f32>(0xbd15a221u);
    let a10 = bitcast<f32>(0x3c8569d7u);
    let s1 = mul(z, add(a0, mul(w, add(a2, mul(w, add(a4, mul(w, add(a6, mul(w, add(a8, mul(w, a10)))))))))));
    let s2 = mul(w, add(a1, mul(w, add(a3, mul(w, add(a5, mul(w, add(a7, mul(w, a9)))))))));
    if (id < 0) {
        return sub(x, mul(x, add(s1, s2)));
    }
    var hi = 0.0;
    var lo = 0.0;
    switch (id) {
        case 0: {
            hi = bitcast<f32>(0x3eed6338u);
            lo = bitcast<f32>(0x31ac3769u);
        }
        case 1: {
            hi = bitcast<f32>(0x3f490fdau);
            lo = bitcast<f32>(0x33222168u);
        }
        case 2: {
            hi = bitcast<f32>(0x3f7b985eu);
            lo = bitcast<f32>(0x33140fb4u);
        }
        default: {
            hi = bitcast<f32>(0x3fc90fdau);
            lo = bitcast<f32>(0x33a22168u);
        }
    }
    let r = sub(hi, sub(sub(mul(x, add(s1, s2)), lo), x));
    return select(r, -r, neg);
}

// fdlibm atan2f for finite x, y.
fn atan2f_fd(y: f32, x: f32) -> f32 {
    let pi = bitcast<f32>(0x40490fdbu);
    let pi_o_2 = bitcast<f32>(0x3fc90fdbu);
    let pi_lo = bitcast<f32>(0xb3bbbd2eu);
    let hx = bitcast<u32>(x);
    let hy = bitcast<u32>(y);
    let ix = hx & 0x7fffffffu;
    let iy = hy & 0x7fffffffu;
    if (hx == 0x3f800000u) {
        return atanf_fd(y);
    }
    let m = ((hy >> 31u) & 1u) | ((hx >> 30u) & 2u);
    if (iy == 0u) {
        if (m < 2u) {
            return y;
        }
        return select(-pi, pi, m == 2u);
    }
    if (ix == 0u) {
        return select(pi_o_2, -pi_o_2, (hy >> 31u) != 0u);
    }
    let k = (i32(iy) - i32(ix)) >> 23u;
    var z = 0.0;
    if (k > 60) {
        z = add(pi_o_2, mul(0.5, pi_lo));
    } else if ((hx >> 31u) != 0u && k < -60) {
        z = 0.0;
    } else {
        z = atanf_fd(abs(div_cr(y, x)));
    }
    switch (m) {
        case 0u: {
            return z;
        }
        case 1u: {
            return -z;
        }
        case 2u: {
            return sub(pi, sub(z, pi_lo));
        }
        default: {
            return sub(sub(z, pi_lo), pi);
        }
    }
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if (i >= params.n_points) {
        return;
    }
    let p = points[i];
    var pix = NOT_PROJECTED;
    var depth = 0.0;
    if (is_finite(p.x) && is_finite(p.y) && is_finite(p.z)) {
        let d2 = add(add(mul(p.x, p.x), mul(p.y, p.y)), mul(p.z, p.z));
        if (d2 > 0.0 && is_finite(d2)) {
            let d = sqrt_cr(d2);
            var row = 0u;
            var usable = true;
            if (params.row_mode == 1u) {
                let r = rings[i];
                usable = r < params.height;
                row = select(params.height - 1u - r, r, params.ring0_top != 0u);
            } else {
                let s = div_cr(p.z, d);
                row = step_lookup(params.row_off, params.row_count, params.row_base, ordered_key(s));
            }
            if (usable) {
                let yaw = -atan2f_fd(p.y, p.x);
                let col = step_lookup(params.col_off, params.col_count, params.col_base, ordered_key(yaw));
                pix = row * params.width + col;
                depth = d;
                atomicMax(&zdepth[pix], ~bitcast<u32>(d));
            }
        }
    }
    pixel[i] = pix;
    unproj[i] = depth;
}
