//! Lovász-Softmax (Berman et al., CVPR 2018) as the authors call it (`utils.Lovasz_softmax(ignore=0)`
//! with `classes='present'`, `per_image=False`): all pixels of the batch together, pixels labelled
//! 0 left out, the mean over the classes present among the rest of each class's Lovász extension of
//! the Jaccard loss on the errors `|fg − p_c|`.
//!
//! The extension is the dot product of the errors sorted in decreasing order with the increments of
//! the Jaccard loss along that order. Equal errors may be taken in any order without changing the
//! loss (their increments are summed with the same factor); here they keep the pixel order.

use crate::error::Result;
use crate::train::cross_entropy::{check_labels, LossGrad};
use crate::train::dims::{check_len, Dims};
use crate::train::float::Float;

/// The label the authors' Lovász term ignores (`unlabeled`).
pub const IGNORED_LABEL: u32 = 0;

/// One class's pixels: batch index of each valid pixel in `probs`, whether it is the class, its error.
struct ClassErrors<T> {
    index: Vec<usize>,
    foreground: Vec<bool>,
    error: Vec<T>,
}

/// `lovasz_grad`: `g_j = J_j − J_{j−1}` with `J_j = 1 − (gts − Σ_{≤j} fg) / (gts + Σ_{≤j} (1 − fg))`
/// over the foreground flags in sorted order.
pub fn jaccard_increments<T: Float>(fg_sorted: &[bool]) -> Vec<T> {
    let gts = T::from_usize(fg_sorted.iter().filter(|&&f| f).count());
    let (mut fg_seen, mut bg_seen) = (T::ZERO, T::ZERO);
    let mut previous = T::ZERO;
    fg_sorted
        .iter()
        .map(|&f| {
            if f {
                fg_seen += T::ONE;
            } else {
                bg_seen += T::ONE;
            }
            let jaccard = T::ONE - (gts - fg_seen) / (gts + bg_seen);
            let step = jaccard - previous;
            previous = jaccard;
            step
        })
        .collect()
}

/// `d|fg − p| / dp`: −1 below the target, +1 above, 0 on it (PyTorch's `abs` backward).
fn error_slope<T: Float>(fg: bool, p: T) -> T {
    let target = if fg { T::ONE } else { T::ZERO };
    if p < target {
        -T::ONE
    } else if p > target {
        T::ONE
    } else {
        T::ZERO
    }
}

fn class_errors<T: Float>(probs: &[T], labels: &[u32], dims: Dims, c: usize) -> ClassErrors<T> {
    let mut e = ClassErrors {
        index: vec![],
        foreground: vec![],
        error: vec![],
    };
    for (p, &label) in labels.iter().enumerate() {
        if label == IGNORED_LABEL {
            continue;
        }
        let (n, q) = (p / dims.plane(), p % dims.plane());
        let i = dims.plane_offset(n, c) + q;
        let fg = label as usize == c;
        e.index.push(i);
        e.foreground.push(fg);
        e.error
            .push((if fg { T::ONE } else { T::ZERO } - probs[i]).abs());
    }
    e
}

/// One class's Lovász extension; adds its gradient, scaled by `scale`, to `grad`.
fn class_loss<T: Float>(e: &ClassErrors<T>, probs: &[T], scale: T, grad: &mut [T]) -> T {
    let mut order: Vec<usize> = (0..e.error.len()).collect();
    order.sort_by(|&a, &b| e.error[b].to_f64().total_cmp(&e.error[a].to_f64()));
    let fg_sorted: Vec<bool> = order.iter().map(|&j| e.foreground[j]).collect();
    let increments = jaccard_increments::<T>(&fg_sorted);
    // The dot product summed in f64: in f32, a running sum over a batch's pixels drifted the
    // loss 2.8e-5 from float64's at a trained state (where the per-pixel terms are tiny).
    let mut loss = 0.0f64;
    for (&j, &g) in order.iter().zip(&increments) {
        loss += e.error[j].to_f64() * g.to_f64();
        let i = e.index[j];
        grad[i] += scale * g * error_slope(e.foreground[j], probs[i]);
    }
    T::from_f64(loss)
}

/// The Lovász-Softmax loss of the class probabilities `probs` (`[B][C][H][W]`, a softmax output)
/// against `labels` (`[B·H·W]`), and its gradient with respect to `probs`. A batch without a
/// labelled pixel has loss 0 and gradient 0 (the authors' code returns NaN there).
pub fn lovasz_softmax<T: Float>(probs: &[T], labels: &[u32], dims: Dims) -> Result<LossGrad<T>> {
    check_len("lovasz probabilities", dims.len(), probs.len())?;
    check_labels(labels, dims)?;
    let present: Vec<usize> = (0..dims.channels)
        .filter(|&c| c as u32 != IGNORED_LABEL && labels.contains(&(c as u32)))
        .collect();
    let mut grad = vec![T::ZERO; probs.len()];
    if present.is_empty() {
        return Ok(LossGrad {
            loss: T::ZERO,
            grad,
        });
    }
    let scale = T::ONE / T::from_usize(present.len());
    let mut total = T::ZERO;
    for &c in &present {
        let errors = class_errors(probs, labels, dims, c);
        total += class_loss(&errors, probs, scale, &mut grad);
    }
    Ok(LossGrad {
        loss: total * scale,
        grad,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A perfect prediction has loss 0; a uniform one over two present classes a known value.
    #[test]
    fn perfect_and_uniform_predictions() {
        let dims = Dims::new(1, 3, 1, 4);
        let labels = [1, 2, 0, 1];
        let mut perfect = vec![0.0f64; dims.len()];
        for (q, &l) in labels.iter().enumerate() {
            perfect[l as usize * 4 + q] = 1.0;
        }
        assert_eq!(lovasz_softmax(&perfect, &labels, dims).unwrap().loss, 0.0);
        // All probabilities 1/2 on the valid pixels' classes 1 and 2: every error is 1/2, and the
        // extension of a constant error e is e · J(all) = e · 1.
        let half = vec![0.5f64; dims.len()];
        assert!((lovasz_softmax(&half, &labels, dims).unwrap().loss - 0.5).abs() < 1e-15);
    }

    #[test]
    fn no_labelled_pixel_is_a_zero_loss() {
        let dims = Dims::new(1, 2, 1, 3);
        let r = lovasz_softmax(&[0.5f64; 6], &[0, 0, 0], dims).unwrap();
        assert_eq!((r.loss, r.grad), (0.0, vec![0.0; 6]));
    }
}
