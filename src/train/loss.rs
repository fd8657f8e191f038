//! The authors' training loss (`semantic_main.py`): `1.0 · WCE + 3.0 · Lovász-Softmax(softmax(logits))`,
//! with its gradient with respect to the logits.

use crate::error::Result;
use crate::train::cross_entropy::{weighted_cross_entropy, HARDEST_FRACTION};
use crate::train::dims::Dims;
use crate::train::float::Float;
use crate::train::lovasz::lovasz_softmax;
use crate::train::softmax::{softmax_backward, softmax_forward};

/// The loss's settings; [`LossRecipe::authors`] is what their script uses.
#[derive(Clone, Debug, PartialEq)]
pub struct LossRecipe {
    /// Factor of the cross-entropy term (`--weight_WCE`).
    pub cross_entropy_weight: f64,
    /// Factor of the Lovász term (`--weight_LS`).
    pub lovasz_weight: f64,
    /// Share of the pixel losses the cross-entropy averages (`--top_k_percent_pixels`).
    pub hardest_fraction: f64,
    /// Cross-entropy weight per class.
    pub class_weights: Vec<f64>,
}

impl LossRecipe {
    /// 1.0 · WCE (the SemanticKITTI class weights, hardest 15 %) + 3.0 · Lovász.
    pub fn authors() -> LossRecipe {
        LossRecipe {
            cross_entropy_weight: 1.0,
            lovasz_weight: 3.0,
            hardest_fraction: HARDEST_FRACTION,
            class_weights: crate::train::cross_entropy::class_weights().to_vec(),
        }
    }
}

/// The loss of one batch, its two terms, and its gradient with respect to the logits.
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentationLoss<T> {
    /// `cross_entropy_weight · cross_entropy + lovasz_weight · lovasz`.
    pub total: T,
    /// The weighted, masked, hard-mined cross-entropy.
    pub cross_entropy: T,
    /// The Lovász-Softmax term.
    pub lovasz: T,
    /// `∂total/∂logits`, `[B][C][H][W]`.
    pub grad_logits: Vec<T>,
}

/// The recipe's loss of `logits` (`[B][C][H][W]`) against `labels` and the per-pixel `mask`
/// (both `[B·H·W]`).
pub fn segmentation_loss<T: Float>(
    logits: &[T],
    labels: &[u32],
    mask: &[T],
    dims: Dims,
    recipe: &LossRecipe,
) -> Result<SegmentationLoss<T>> {
    let weights: Vec<T> = recipe
        .class_weights
        .iter()
        .map(|&w| T::from_f64(w))
        .collect();
    let ce = weighted_cross_entropy(
        logits,
        labels,
        mask,
        dims,
        &weights,
        recipe.hardest_fraction,
    )?;
    let probs = softmax_forward(logits, dims)?;
    let lovasz = lovasz_softmax(&probs, labels, dims)?;
    let (wc, wl) = (
        T::from_f64(recipe.cross_entropy_weight),
        T::from_f64(recipe.lovasz_weight),
    );
    let scaled: Vec<T> = lovasz.grad.iter().map(|&g| wl * g).collect();
    let mut grad_logits = softmax_backward(&probs, &scaled, dims)?;
    for (g, &c) in grad_logits.iter_mut().zip(&ce.grad) {
        *g += wc * c;
    }
    Ok(SegmentationLoss {
        total: wc * ce.loss + wl * lovasz.loss,
        cross_entropy: ce.loss,
        lovasz: lovasz.loss,
        grad_logits,
    })
}
