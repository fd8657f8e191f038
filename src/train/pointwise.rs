//! The model's element-wise steps and their backward: LeakyReLU with PyTorch's default slope 0.01
//! (`nn.LeakyReLU()`, every activation of the model) and the residual add of a BasicBlock.

use crate::error::Result;
use crate::train::dims::check_len;
use crate::train::float::Float;

/// LeakyReLU's negative slope as PyTorch holds it (a Python float, rounded to the tensor's type;
/// `cpu::conv::LEAKY_SLOPE` is its f32 rounding).
pub const LEAKY_SLOPE: f64 = 0.01;

/// `y = x` where `x ≥ 0`, `slope · x` elsewhere.
pub fn leaky_relu_forward<T: Float>(x: &[T]) -> Vec<T> {
    let slope = T::from_f64(LEAKY_SLOPE);
    x.iter()
        .map(|&v| if v < T::ZERO { v * slope } else { v })
        .collect()
}

/// `dx = dy` where the output is positive, `slope · dy` elsewhere (PyTorch's rule: `x > 0`; the
/// output has the sign of the input, so the saved output serves).
pub fn leaky_relu_backward<T: Float>(y: &[T], dy: &[T]) -> Result<Vec<T>> {
    check_len("leaky_relu output gradient", y.len(), dy.len())?;
    let slope = T::from_f64(LEAKY_SLOPE);
    Ok(y.iter()
        .zip(dy)
        .map(|(&v, &d)| if v > T::ZERO { d } else { d * slope })
        .collect())
}

/// `y = a + b` (a block's output plus its identity or downsample path).
pub fn residual_add_forward<T: Float>(a: &[T], b: &[T]) -> Result<Vec<T>> {
    check_len("residual", a.len(), b.len())?;
    Ok(a.iter().zip(b).map(|(&u, &v)| u + v).collect())
}

/// The gradients of [`residual_add_forward`]: `dy` reaches both summands unchanged.
pub fn residual_add_backward<T: Float>(dy: &[T]) -> (Vec<T>, Vec<T>) {
    (dy.to_vec(), dy.to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_is_the_forwards() {
        assert_eq!(LEAKY_SLOPE as f32, crate::cpu::conv::LEAKY_SLOPE);
    }

    #[test]
    fn zero_takes_the_negative_side_in_the_backward() {
        let dx = leaky_relu_backward(&[0.0f64, 1.0, -1.0], &[1.0, 1.0, 1.0]).unwrap();
        assert_eq!(dx, vec![LEAKY_SLOPE, 1.0, LEAKY_SLOPE]);
    }
}
