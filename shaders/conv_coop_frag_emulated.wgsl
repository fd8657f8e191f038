//! enable f16
// `conv_coop_frag.wgsl` without cooperative matrices, for checking `conv_coop.wgsl` against the CPU
// twin on devices that lack them (lavapipe). Invocations 32·s .. 32·s + 31 act as subgroup s (the
// host sets FPS = 2 for it); like a real fragment, a C fragment is spread over the 32 lanes: lane i
// holds elements 8i .. 8i + 7 (row-major, element (m, n) = 16m + n). An A or B "fragment" is its
// offset in As / Bs, which stay unchanged from the load to the product (both lie between the same
// two barriers). Same rounding as the real one: f16 A and B values, f32 products and sums.

alias FragA = u32;
alias FragB = u32;
alias FragC = array<f32, 8>;

var<private> emu_lane: u32;

fn frag_a(off: u32) -> FragA {
    return off;
}

fn frag_b(off: u32) -> FragB {
    return off;
}

// This lane's 8 elements of C + A × B: A (m, k) at As[a + m·CKS + k], B (k, n) at Bs[b + k·CBN + n].
fn frag_mma(a: FragA, b: FragB, c: FragC) -> FragC {
    var r = c;
    for (var j = 0u; j < 8u; j++) {
        let e = emu_lane * 8u + j;
        let m = e >> 4u;
        let n = e & 15u;
        var s = r[j];
        for (var k = 0u; k < 16u; k++) {
            let x = f32(As[min(a + m * CKS + k, 2047u)]);
            let y = f32(Bs[min(b + k * CBN + n, 2047u)]);
            s = fma(x, y, s);
        }
        r[j] = s;
    }
    return r;
}

// This lane's elements (m, n) to Cs[off + 16m + n].
fn frag_store(c: FragC, off: u32) {
    var cc = c;
    for (var j = 0u; j < 8u; j++) {
        Cs[min(off + emu_lane * 8u + j, 2047u)] = cc[j];
    }
}

fn subgroup_index(l: u32, sg_id: u32) -> u32 {
    emu_lane = l & 31u;
    return l >> 5u;
}
