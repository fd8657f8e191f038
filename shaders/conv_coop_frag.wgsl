//! enable f16
//! enable wgpu_cooperative_matrix
// The fragment operations of `conv_coop.wgsl` on cooperative matrices (`enable wgpu_cooperative_matrix;`,
// Vulkan `VK_KHR_cooperative_matrix`): 16 × 16 fragments, f16 A and B, f32 C, all row-major in
// workgroup memory. `conv_coop_frag_emulated.wgsl` defines the same names without cooperative matrices.

alias FragA = coop_mat16x16<f16, A>;
alias FragB = coop_mat16x16<f16, B>;
alias FragC = coop_mat16x16<f32, C>;

// A fragment: rows = 16 pixels, columns = 16 k, element (m, k) at As[off + m·CKS + k].
fn frag_a(off: u32) -> FragA {
    return coopLoadT<FragA>(&As[off], CKS);
}

// B fragment: rows = 16 k, columns = 16 channels, element (k, n) at Bs[off + k·CBN + n].
fn frag_b(off: u32) -> FragB {
    return coopLoadT<FragB>(&Bs[off], CBN);
}

fn frag_mma(a: FragA, b: FragB, c: FragC) -> FragC {
    return coopMultiplyAdd(a, b, c);
}

// C fragment to Cs[off + m·16 + n].
fn frag_store(c: FragC, off: u32) {
    coopStoreT(c, &Cs[off], 16u);
}

// The subgroup a fragment operation runs on.
fn subgroup_index(l: u32, sg_id: u32) -> u32 {
    return sg_id;
}
