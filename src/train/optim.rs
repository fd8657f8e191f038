//! The optimizers, step for step as PyTorch's single-tensor paths (`torch.optim.AdamW`, `SGD`):
//! scalars are worked out in f64 (Python floats) and rounded to the parameter type where they meet
//! a tensor.

use crate::error::{Error, Result};
use crate::train::dims::check_len;
use crate::train::float::Float;

/// AdamW with decoupled weight decay (Loshchilov & Hutter): `p ← p·(1 − lr·wd)`, then Adam's step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamW {
    /// Learning rate (the authors set it by hand each epoch).
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to the second moment's root.
    pub eps: f64,
    /// Decoupled weight decay (applied to every parameter, BatchNorm's and biases included).
    pub weight_decay: f64,
}

impl AdamW {
    /// The authors' optimizer at learning rate `lr`: β 0.9/0.999, ε 1e-8, weight decay 0.005.
    pub fn authors(lr: f64) -> AdamW {
        AdamW {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.005,
        }
    }
}

/// AdamW's state of one parameter tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState<T> {
    /// Steps taken.
    pub step: u64,
    /// First moment `m`.
    pub exp_avg: Vec<T>,
    /// Second moment `v`.
    pub exp_avg_sq: Vec<T>,
}

impl<T: Float> AdamState<T> {
    /// The state before the first step of a tensor of `len` values.
    pub fn new(len: usize) -> AdamState<T> {
        AdamState {
            step: 0,
            exp_avg: vec![T::ZERO; len],
            exp_avg_sq: vec![T::ZERO; len],
        }
    }
}

impl AdamW {
    /// One step of `param` along `grad`.
    pub fn step<T: Float>(
        &self,
        param: &mut [T],
        grad: &[T],
        state: &mut AdamState<T>,
    ) -> Result<()> {
        check_len("optimizer gradient", param.len(), grad.len())?;
        check_len("AdamW first moment", param.len(), state.exp_avg.len())?;
        check_len("AdamW second moment", param.len(), state.exp_avg_sq.len())?;
        state.step += 1;
        let t = state.step as f64;
        let decay = T::from_f64(1.0 - self.lr * self.weight_decay);
        let (w1, w2) = (T::from_f64(1.0 - self.beta1), T::from_f64(1.0 - self.beta2));
        let beta2 = T::from_f64(self.beta2);
        let step_size = T::from_f64(self.lr / (1.0 - self.beta1.powf(t)));
        let correction2_sqrt = T::from_f64((1.0 - self.beta2.powf(t)).sqrt());
        let eps = T::from_f64(self.eps);
        let moments = state.exp_avg.iter_mut().zip(state.exp_avg_sq.iter_mut());
        for ((p, &g), (m, v)) in param.iter_mut().zip(grad).zip(moments) {
            *p *= decay;
            *m += w1 * (g - *m);
            *v = *v * beta2 + w2 * g * g;
            *p -= step_size * (*m / (v.sqrt() / correction2_sqrt + eps));
        }
        Ok(())
    }
}

/// Stochastic gradient descent as `torch.optim.SGD`: L2 weight decay added to the gradient, then
/// optional momentum (the buffer starts as the first gradient), then `p ← p − lr·d`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sgd {
    /// Learning rate.
    pub lr: f64,
    /// Momentum (0: none).
    pub momentum: f64,
    /// Dampening of the momentum.
    pub dampening: f64,
    /// L2 weight decay, added to the gradient.
    pub weight_decay: f64,
    /// Nesterov momentum.
    pub nesterov: bool,
}

impl Sgd {
    /// Plain SGD at `lr` (no momentum, no decay): `p ← p − lr·g`.
    pub fn plain(lr: f64) -> Sgd {
        Sgd {
            lr,
            momentum: 0.0,
            dampening: 0.0,
            weight_decay: 0.0,
            nesterov: false,
        }
    }

    /// Refuses what `torch.optim.SGD` refuses: Nesterov momentum without a momentum, or with
    /// dampening.
    pub fn check(&self) -> Result<()> {
        if self.nesterov && (self.momentum <= 0.0 || self.dampening != 0.0) {
            return Err(Error::InvalidSetting(
                "Nesterov momentum requires a momentum and zero dampening".into(),
            ));
        }
        Ok(())
    }

    /// One step of `param` along `grad`; `buffer` is the momentum buffer (empty before the first
    /// step with momentum).
    pub fn step<T: Float>(&self, param: &mut [T], grad: &[T], buffer: &mut Vec<T>) -> Result<()> {
        check_len("optimizer gradient", param.len(), grad.len())?;
        self.check()?;
        let wd = T::from_f64(self.weight_decay);
        let mut d: Vec<T> = param.iter().zip(grad).map(|(&p, &g)| g + wd * p).collect();
        if self.momentum != 0.0 {
            self.advance_momentum(&mut d, buffer)?;
        }
        let lr = T::from_f64(self.lr);
        param.iter_mut().zip(&d).for_each(|(p, &g)| *p -= lr * g);
        Ok(())
    }

    /// `buf ← μ·buf + (1 − dampening)·d` (or `d` on the first step); `d ← buf`, or `d + μ·buf`
    /// with Nesterov.
    fn advance_momentum<T: Float>(&self, d: &mut [T], buffer: &mut Vec<T>) -> Result<()> {
        let mu = T::from_f64(self.momentum);
        if buffer.is_empty() {
            buffer.extend_from_slice(d);
        } else {
            check_len("SGD momentum buffer", d.len(), buffer.len())?;
            let keep = T::from_f64(1.0 - self.dampening);
            buffer
                .iter_mut()
                .zip(d.iter())
                .for_each(|(b, &g)| *b = *b * mu + keep * g);
        }
        for (g, &b) in d.iter_mut().zip(buffer.iter()) {
            *g = if self.nesterov { *g + mu * b } else { b };
        }
        Ok(())
    }
}
