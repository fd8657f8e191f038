//! import winograd_f2.wgsl
// The index roles and the output-transform rounds that the two workgroup-memory F(2×2, 3×3) kernels
// share (`conv_winograd.wgsl`, `conv_winograd_f16.wgsl`; not a kernel itself): 256 invocations, WT
// tiles × WNB output blocks × 16 transform positions per workgroup. Each kernel defines the exchange `put32` / `get32` on its workgroup memory.

const B0: u32 = 512u; // start of the B tile in a step buffer (A: [f][tile] 16 × 32; B: [f][j][block] 16 × 4 × 8)

// What one invocation loads, computes and stores (every index below is < 1024 by construction).
struct Roles {
    ohw: u32,
    ihw: u32,
    tiles_w: u32,
    nt: u32,
    t0: u32,
    nb0: u32,
    // A loader: tile l % 32, row combination ξ = (l / 32) % 4, column pair hp = l / 128.
    ra: PatchRow,
    rb: PatchRow,
    sa: f32,
    sb: f32,
    hp: u32,
    a_slot: u32,
    // B loader: elements l and l + 256 of the 512-vec4 tile (row e / 8 = 4f + j, block e % 8).
    e1: u32,
    bf0: u32,
    bj0: u32,
    bf1: u32,
    bj1: u32,
    bcol: u32,
    // Compute: position f = l / 16; tiles tm + 4·i (i < 8), blocks tn + 4·j (j < 2).
    f: u32,
    tm: u32,
    tn: u32,
    ao: u32,
    bo: u32,
}

fn roles(m_tile: u32, wg_x: u32, l: u32) -> Roles {
    let ohw = P.out_h * P.out_w;
    let ihw = P.in_h * P.in_w;
    let tiles_w = (P.out_w + 1u) / 2u;
    let nt = tiles_w * ((P.out_h + 1u) / 2u);
    let t0 = m_tile * WT;
    let nb0 = wg_x * WNB;

    let lt = l & 31u;
    let xi = (l >> 5u) & 3u;
    let hp = l >> 7u;
    let tile = min(t0 + lt, nt - 1u); // tiles past the image are clamped: computed, never stored
    let ty = tile / tiles_w;
    let tx = tile - ty * tiles_w;
    let y0 = i32(2u * ty) - 1;
    let x0 = i32(2u * tx + hp) - 1;
    // Bᵀ rows: ξ0 = d0 − d2, ξ1 = d1 + d2, ξ2 = d2 − d1, ξ3 = d1 − d3.
    let ra = patch_row(y0 + select(1, 0, xi == 0u), x0);
    let rb = patch_row(y0 + select(2, 3, xi == 3u), x0);
    let sa = select(1.0, -1.0, xi == 2u);
    let sb = select(1.0, -1.0, xi == 0u || xi == 3u);
    let a_slot = (xi * 4u + 2u * hp) * WT + lt; // ≤ 14·32 + 31; its pair partner is a_slot + 32 ≤ 511

    let e1 = l + 256u;
    let bcol = min(P.out_block0 + nb0 + (l & 7u), P.w_cols - 1u);

    let f = l >> 4u;
    let tm = l & 3u;
    let tn = (l >> 2u) & 3u;
    let ao = f * WT + tm; // A reads at ao + 4·i ≤ 15·32 + 3 + 28 = 511
    let bo = B0 + f * 4u * WNB + tn; // B reads at bo + 8·r + 4·j ≤ 512 + 15·32 + 3 + 24 + 4 = 1023
    return Roles(ohw, ihw, tiles_w, nt, t0, nb0, ra, rb, sa, sb, hp, a_slot,
        e1, l >> 5u, (l >> 3u) & 3u, e1 >> 5u, (e1 >> 3u) & 3u, bcol, f, tm, tn, ao, bo);
}

// Output round ρ: the accumulators of tiles i = 2ρ (p0, p1) and 2ρ + 1 (q0, q1) go through workgroup
// memory, X[f][u][block] at f·64 + u·8 + block (local tile u = tm + 4·(i − 2ρ)); every invocation then
// forms one output pixel of one tile and block (9 reads, Aᵀ · M · A) and stores it with the epilogue.
// Called in uniform control flow (it has barriers).
fn write_round(r: Roles, l: u32, rho: u32, p0: vec4<f32>, p1: vec4<f32>, q0: vec4<f32>, q1: vec4<f32>) {
    let xo = r.f * 64u + r.tm * 8u + r.tn;
    workgroupBarrier();
    put32(xo, p0);
    put32(xo + 4u, p1);
    put32(xo + 32u, q0);
    put32(xo + 36u, q1);
    workgroupBarrier();
    // Reader role: (u, block) = l / 4, output pixel (oy, ox) = l % 4 of the 2×2 tile; rows
    // ξ = oy .. oy + 2 of M, each reduced over η = ox .. ox + 2.
    let ru = l >> 5u;
    let rblk = (l >> 2u) & 7u;
    let oy = (l >> 1u) & 1u;
    let ox = l & 1u;
    let base = ru * 8u + rblk;
    var m: array<vec4<f32>, 3>;
    for (var k = 0u; k < 3u; k++) {
        let row = (oy + k) * 4u + ox; // f of (ξ, η = ox)
        m[k] = at_row(ox, get32(row * 64u + base), get32((row + 1u) * 64u + base), get32((row + 2u) * 64u + base));
    }
    let y = at_row(oy, m[0], m[1], m[2]);
    let t = r.t0 + 8u * rho + ru;
    if t < r.nt {
        let ty = t / r.tiles_w;
        let tx = t - ty * r.tiles_w;
        let py = 2u * ty + oy;
        let px = 2u * tx + ox;
        if py < P.out_h && px < P.out_w {
            store(py * P.out_w + px, r.nb0 + rblk, r.ohw, y);
        }
    }
}
