//! The authors' weighted cross-entropy (`semantic_main.py`): PyTorch's
//! `CrossEntropyLoss(weight=w, reduction='none')` per pixel, times the pixel's mask (the projected
//! mask × range / 100), then the mean of the hardest 15 % of all `batch · height · width` pixel
//! losses (their "top_k_percent_pixels" hard mining).

use std::cmp::Ordering;

use crate::classes::{learning_map, CONTENT, NUM_CLASSES};
use crate::error::{Error, Result};
use crate::train::dims::{check_len, Dims};
use crate::train::float::Float;
use crate::train::softmax::pixel_indices;

/// Added to every class's content ratio before it is inverted (`utils.CE_Weight`).
pub const CONTENT_EPSILON: f64 = 0.001;
/// The share of pixel losses averaged (`--top_k_percent_pixels 0.15`).
pub const HARDEST_FRACTION: f64 = 0.15;

/// `w_c = 1 / (Σ content of the original ids that map to c + 0.001)`, `w_0 = 0`: the authors'
/// `CE_Weight.get_weight()`, summed in ascending id order as their list is written.
pub fn class_weights() -> [f64; NUM_CLASSES] {
    let mut content = [0.0f64; NUM_CLASSES];
    let mut present = [false; NUM_CLASSES];
    for &(id, ratio) in &CONTENT {
        let c = learning_map(id) as usize;
        // The first term starts the sum (their list writes no leading 0.0 +).
        content[c] = if present[c] {
            content[c] + ratio
        } else {
            ratio
        };
        present[c] = true;
    }
    let mut w = content.map(|s| 1.0 / (s + CONTENT_EPSILON));
    w[0] = 0.0;
    w
}

/// A loss and its gradient with respect to the operation's input.
#[derive(Clone, Debug, PartialEq)]
pub struct LossGrad<T> {
    /// The loss.
    pub loss: T,
    /// `∂loss/∂input`, shaped as the input.
    pub grad: Vec<T>,
}

/// Refuses labels that are not one per pixel or not below the class count.
pub fn check_labels(labels: &[u32], dims: Dims) -> Result<()> {
    check_len("labels", dims.pixels(), labels.len())?;
    match labels.iter().position(|&l| l as usize >= dims.channels) {
        None => Ok(()),
        Some(p) => Err(Error::Training {
            op: "loss".into(),
            msg: format!(
                "label {} at pixel {p} is not below the {} classes",
                labels[p], dims.channels
            ),
        }),
    }
}

/// Image and plane position of batch pixel `p` (the order of `view(-1)` over `[B, H, W]`).
fn split_pixel(dims: Dims, p: usize) -> (usize, usize) {
    (p / dims.plane(), p % dims.plane())
}

/// `log Σ_c exp(z_c)` of one pixel, shifted by its maximum.
fn log_sum_exp<T: Float>(z: &[T], dims: Dims, n: usize, q: usize) -> T {
    let top = pixel_indices(dims, n, q)
        .map(|i| z[i])
        .fold(z[dims.plane_offset(n, 0) + q], T::max);
    let sum: T = pixel_indices(dims, n, q).map(|i| (z[i] - top).exp()).sum();
    top + sum.ln()
}

/// Each pixel's `w[y] · (log Σ exp z − z_y) · mask` over the batch, `[B·H·W]`.
pub fn pixel_losses<T: Float>(
    logits: &[T],
    labels: &[u32],
    mask: &[T],
    dims: Dims,
    weights: &[T],
) -> Result<Vec<T>> {
    check_len("cross_entropy logits", dims.len(), logits.len())?;
    check_labels(labels, dims)?;
    check_len("cross_entropy mask", dims.pixels(), mask.len())?;
    check_len("cross_entropy class weights", dims.channels, weights.len())?;
    Ok((0..dims.pixels())
        .map(|p| {
            let (n, q) = split_pixel(dims, p);
            let y = labels[p] as usize;
            let nll = log_sum_exp(logits, dims, n, q) - logits[dims.plane_offset(n, y) + q];
            weights[y] * nll * mask[p]
        })
        .collect())
}

/// How many of `len` pixel losses the hardest `fraction` is (`⌊fraction · len⌋`), refused when none.
pub fn hardest_count(len: usize, fraction: f64) -> Result<usize> {
    let k = (fraction * len as f64) as usize;
    if k == 0 {
        return Err(Error::Training {
            op: "cross_entropy".into(),
            msg: format!("the hardest {fraction} of {len} pixel losses is no pixel"),
        });
    }
    Ok(k.min(len))
}

/// The indices of the `⌊fraction · len⌋` largest losses (`torch.topk`; among equal losses the
/// earlier pixel, which changes nothing in the mean; NaN counts as the largest, as in topk).
pub fn hardest(losses: &[impl Float], fraction: f64) -> Result<Vec<usize>> {
    let k = hardest_count(losses.len(), fraction)?;
    let mut order: Vec<usize> = (0..losses.len()).collect();
    let by_loss_descending = |a: &usize, b: &usize| -> Ordering {
        losses[*b]
            .to_f64()
            .total_cmp(&losses[*a].to_f64())
            .then(a.cmp(b))
    };
    if k < order.len() {
        order.select_nth_unstable_by(k - 1, by_loss_descending);
        order.truncate(k);
    }
    order.sort_unstable();
    Ok(order)
}

/// The authors' cross-entropy term: the mean of the hardest `fraction` of the masked, weighted
/// pixel losses, and its gradient with respect to the logits (`1/k · mask · w[y] · (softmax − onehot)`
/// at the chosen pixels, zero elsewhere).
pub fn weighted_cross_entropy<T: Float>(
    logits: &[T],
    labels: &[u32],
    mask: &[T],
    dims: Dims,
    weights: &[T],
    fraction: f64,
) -> Result<LossGrad<T>> {
    let losses = pixel_losses(logits, labels, mask, dims, weights)?;
    let chosen = hardest(&losses, fraction)?;
    let k = T::from_usize(chosen.len());
    // Summed in f64, as the Lovász dot product is (a running f32 sum of thousands of pixels'
    // losses drifts further than f32 keeps the rest of the step).
    let total: f64 = chosen.iter().map(|&p| losses[p].to_f64()).sum();
    let loss = T::from_f64(total) / k;
    let mut grad = vec![T::ZERO; logits.len()];
    for &p in &chosen {
        let (n, q) = split_pixel(dims, p);
        let y = labels[p] as usize;
        let scale = weights[y] * mask[p] / k;
        let lse = log_sum_exp(logits, dims, n, q);
        for (c, i) in pixel_indices(dims, n, q).enumerate() {
            let onehot = if c == y { T::ONE } else { T::ZERO };
            grad[i] = scale * ((logits[i] - lse).exp() - onehot);
        }
    }
    Ok(LossGrad { loss, grad })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `utils.CE_Weight.get_weight()`, as the authors wrote it.
    #[test]
    fn class_weights_are_the_authors_list() {
        let theirs = [
            0.0,
            1.0 / (0.040818519255974316 + 0.001789309418528068 + 0.001),
            1.0 / (0.00016609538710764618 + 0.001),
            1.0 / (0.00039838616015114444 + 0.001),
            1.0 / (0.0020633612104619787 + 0.00010157861367183268 + 0.001),
            1.0 / (2.7879693665067774e-05
                + 0.0016218197275284021
                + 0.00011351574470342043
                + 4.3840131989471124e-05
                + 0.001),
            1.0 / (0.00017698551338515307 + 0.00016059776092534436 + 0.001),
            1.0 / (1.1065903904919655e-08 + 0.00012709999297008662 + 0.001),
            1.0 / (5.532951952459828e-09 + 3.745553104802113e-05 + 0.001),
            1.0 / (0.1987493871255525 + 4.7084144280367186e-05 + 0.001),
            1.0 / (0.014717169549888214 + 0.001),
            1.0 / (0.14392298360372 + 0.001),
            1.0 / (0.0039048553037472045 + 0.001),
            1.0 / (0.1326861944777486 + 0.001),
            1.0 / (0.0723592229456223 + 0.001),
            1.0 / (0.26681502148037506 + 0.001),
            1.0 / (0.006035012012626033 + 0.001),
            1.0 / (0.07814222006271769 + 0.001),
            1.0 / (0.002855498193863172 + 0.001),
            1.0 / (0.0006155958086189918 + 0.001),
        ];
        assert_eq!(class_weights(), theirs);
    }

    #[test]
    fn hardest_takes_the_floor_of_the_share() {
        let losses = [0.5f64, 3.0, 1.0, 2.0, 0.0, 0.0, 4.0];
        assert_eq!(hardest(&losses, 0.5).unwrap(), vec![1, 3, 6]);
        assert!(matches!(hardest(&losses, 0.1), Err(Error::Training { .. })));
    }

    #[test]
    fn labels_beyond_the_classes_are_refused() {
        let dims = Dims::new(1, 3, 1, 2);
        let err = check_labels(&[0, 3], dims).unwrap_err();
        assert!(err.to_string().contains("label 3 at pixel 1"), "{err}");
    }
}
