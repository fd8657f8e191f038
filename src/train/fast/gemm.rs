//! The one GEMM both convolution forms (`conv`'s tap convolution, `winograd`'s products) run: the
//! fast executor's microkernel over a packed panel, in reduction chunks (a leaf over `cpu::fast`).

use crate::cpu::fast::gemm::{gemm_panels, NR};

/// Rows of the packed im2col panel one GEMM call reduces over (8 KiB of the panel). Each chunk's
/// sums are added to the tile apart, so no f32 sum runs longer than this: with 256 the released
/// network's f32 gradients at 64×512 were 1.6× further from float64 PyTorch's than PyTorch's own
/// f32 step (median relative L2 8.6e-3 against 5.5e-3, `tests/train_twin.rs`); with 64, level
/// (5.3e-3), at no measurable cost.
pub const REDUCTION_CHUNK: usize = 64;

/// `tile[rows × NR] = a[rows × k] · panel[k × NR]` (`a`: the values and the distance between its
/// rows), summed in chunks of `REDUCTION_CHUNK` (64) of the reduction (each chunk's slice of the
/// panel stays in L1 while every block of 12 rows of `a` passes over it), each chunk's sums added
/// to the tile apart (`part` holds them). With `accumulate` the first chunk's sums are added to
/// the tile too, so that a reduction split in runs of whole chunks sums as one call would.
pub fn gemm_chunked(
    rows: usize,
    (a, lda): (&[f32], usize),
    panel: &[f32],
    k: usize,
    tile: &mut [f32],
    part: &mut [f32],
    accumulate: bool,
) {
    assert!(rows == 0 || (lda >= k && a.len() >= (rows - 1) * lda + k));
    assert!(panel.len() >= k * NR);
    assert!(tile.len() >= rows * NR && part.len() >= rows * NR);
    for k0 in (0..k).step_by(REDUCTION_CHUNK) {
        let kc = REDUCTION_CHUNK.min(k - k0);
        let added = k0 > 0 || accumulate;
        let into = if added { &mut *part } else { &mut *tile };
        // SAFETY: `a` holds `rows` rows of k floats `lda` apart (columns k0..k0 + kc read), the
        // panel k·NR floats and each tile rows·NR floats (checked above).
        unsafe {
            gemm_panels(
                rows,
                (a.as_ptr().add(k0), lda),
                panel.as_ptr().add(k0 * NR),
                (kc, NR),
                (into.as_mut_ptr(), NR),
                false,
            )
        };
        if added {
            tile[..rows * NR]
                .iter_mut()
                .zip(&part[..rows * NR])
                .for_each(|(t, &p)| *t += p);
        }
    }
}
