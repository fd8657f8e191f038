//! The steps a tape runs, each on the path its [`Kernels`] choose (the fast twins for f32, else the
//! references), timed per kind of step ([`OpTimes`]) for the per-op split of a training step.

use std::sync::Mutex;
use std::time::Instant;

use super::{as_f32, as_f32_mut, conv as fast_conv, elementwise as fast, from_f32, Kernels};
use crate::error::Result;
use crate::model::shape::ConvShape;
use crate::train::batchnorm::{
    batch_norm_train_backward, batch_norm_train_forward, BatchNormGrads, BatchStats,
};
use crate::train::conv::{conv2d_backward, conv2d_forward, ConvGrads};
use crate::train::dims::{check_len, Dims};
use crate::train::fid::{upsample_backward, upsample_forward};
use crate::train::float::Float;
use crate::train::pointwise::{leaky_relu_backward, leaky_relu_forward};

/// Seconds spent per kind of step, in the order the kinds first ran.
#[derive(Debug, Default)]
pub struct OpTimes {
    seconds: Mutex<Vec<(&'static str, f64)>>,
}

impl Clone for OpTimes {
    fn clone(&self) -> OpTimes {
        OpTimes {
            seconds: Mutex::new(self.summary()),
        }
    }
}

impl OpTimes {
    /// Runs `f`, adding its time to `op`'s.
    pub fn time<R>(&self, op: &'static str, f: impl FnOnce() -> R) -> R {
        let start = Instant::now();
        let r = f();
        let s = start.elapsed().as_secs_f64();
        let mut v = self.seconds.lock().expect("op times lock");
        match v.iter_mut().find(|(name, _)| *name == op) {
            Some((_, t)) => *t += s,
            None => v.push((op, s)),
        }
        r
    }

    /// `(kind, seconds)` of every kind that ran.
    pub fn summary(&self) -> Vec<(&'static str, f64)> {
        self.seconds.lock().expect("op times lock").clone()
    }
}

/// The steps of one tape: the chosen [`Kernels`] and the time each kind took.
#[derive(Clone, Debug, Default)]
pub struct Ops {
    /// Which implementation runs.
    pub kernels: Kernels,
    /// Time per kind of step.
    pub times: OpTimes,
}

impl Ops {
    /// Steps on `kernels`.
    pub fn new(kernels: Kernels) -> Ops {
        Ops {
            kernels,
            times: OpTimes::default(),
        }
    }

    fn fast<T: Float>(&self) -> bool {
        self.kernels.fast_for::<T>()
    }

    /// `conv(x, weight) + bias` over a batch.
    pub fn conv_forward<T: Float>(
        &self,
        x: &[T],
        batch: usize,
        shape: &ConvShape,
        weight: &[T],
        bias: Option<&[T]>,
    ) -> Result<Vec<T>> {
        self.times.time("conv forward", || {
            match (as_f32(x), as_f32(weight), self.fast::<T>()) {
                (Some(x), Some(w), true) => {
                    check_len("conv input", batch * shape.input_len(), x.len())?;
                    check_len("conv weight", shape.weight_len(), w.len())?;
                    let b = bias.and_then(as_f32);
                    if let Some(b) = b {
                        check_len("conv bias", shape.cout, b.len())?;
                    }
                    Ok(from_f32(fast_conv::forward(x, batch, shape, w, b)))
                }
                _ => conv2d_forward(x, batch, shape, weight, bias),
            }
        })
    }

    /// The convolution's input, weight and bias gradients.
    pub fn conv_backward<T: Float>(
        &self,
        x: &[T],
        batch: usize,
        shape: &ConvShape,
        weight: &[T],
        dy: &[T],
    ) -> Result<ConvGrads<T>> {
        let (Some(x), Some(w), Some(g), true) =
            (as_f32(x), as_f32(weight), as_f32(dy), self.fast::<T>())
        else {
            return self.times.time("conv backward (reference)", || {
                conv2d_backward(x, batch, shape, weight, dy)
            });
        };
        check_len("conv input", batch * shape.input_len(), x.len())?;
        check_len("conv weight", shape.weight_len(), w.len())?;
        check_len("conv output gradient", batch * shape.output_len(), g.len())?;
        let input = self.times.time("conv data gradient", || {
            fast_conv::input_gradient(g, batch, shape, w)
        });
        let (weight, bias) = self.times.time("conv weight gradient", || {
            fast_conv::weight_gradient(x, batch, shape, g)
        });
        Ok(ConvGrads {
            input: from_f32(input),
            weight: from_f32(weight),
            bias: from_f32(bias),
        })
    }

    /// Train-mode BatchNorm: the output and the batch statistics.
    pub fn batch_norm_forward<T: Float>(
        &self,
        x: &[T],
        dims: Dims,
        gamma: &[T],
        beta: &[T],
    ) -> Result<(Vec<T>, BatchStats<T>)> {
        self.times.time("batchnorm forward", || {
            match (as_f32(x), as_f32(gamma), as_f32(beta), self.fast::<T>()) {
                (Some(x), Some(g), Some(b), true) => {
                    let (y, s) = fast::batch_norm_forward(x, dims, g, b)?;
                    let stats = BatchStats {
                        mean: from_f32(s.mean),
                        var: from_f32(s.var),
                        inv_std: from_f32(s.inv_std),
                        count: s.count,
                    };
                    Ok((from_f32(y), stats))
                }
                _ => batch_norm_train_forward(x, dims, gamma, beta),
            }
        })
    }

    /// Train-mode BatchNorm's gradients.
    pub fn batch_norm_backward<T: Float>(
        &self,
        x: &[T],
        dims: Dims,
        gamma: &[T],
        stats: &BatchStats<T>,
        dy: &[T],
    ) -> Result<BatchNormGrads<T>> {
        self.times.time("batchnorm backward", || {
            let fast_in = (as_f32(x), as_f32(gamma), as_f32(dy), self.fast::<T>());
            match fast_in {
                (Some(x), Some(g), Some(d), true) => {
                    let s = BatchStats {
                        mean: as_f32(&stats.mean).unwrap_or_default().to_vec(),
                        var: as_f32(&stats.var).unwrap_or_default().to_vec(),
                        inv_std: as_f32(&stats.inv_std).unwrap_or_default().to_vec(),
                        count: stats.count,
                    };
                    let r = fast::batch_norm_backward(x, dims, g, &s, d)?;
                    Ok(BatchNormGrads {
                        input: from_f32(r.input),
                        gamma: from_f32(r.gamma),
                        beta: from_f32(r.beta),
                    })
                }
                _ => batch_norm_train_backward(x, dims, gamma, stats, dy),
            }
        })
    }

    /// LeakyReLU.
    pub fn leaky_relu<T: Float>(&self, mut a: Vec<T>) -> Vec<T> {
        self.times.time("leaky relu", || {
            if self.fast::<T>() {
                if let Some(v) = as_f32_mut(&mut a) {
                    fast::leaky_relu_in_place(v);
                    return a;
                }
            }
            leaky_relu_forward(&a)
        })
    }

    /// LeakyReLU's backward from the saved output `y`.
    pub fn leaky_relu_backward<T: Float>(&self, y: &[T], mut dy: Vec<T>) -> Result<Vec<T>> {
        self.times.time("leaky relu backward", || {
            if let (Some(y), Some(d), true) = (as_f32(y), as_f32_mut(&mut dy), self.fast::<T>()) {
                fast::leaky_relu_backward_in_place(y, d)?;
                return Ok(dy);
            }
            leaky_relu_backward(y, &dy)
        })
    }

    /// `a += b` (the residual in the forward, a tensor's gradient shares in the backward).
    pub fn add_assign<T: Float>(&self, op: &'static str, a: &mut [T], b: &[T]) {
        self.times.time(op, || {
            if let (Some(b), true) = (as_f32(b), self.fast::<T>()) {
                if let Some(a) = as_f32_mut(a) {
                    return fast::add_assign(a, b);
                }
            }
            a.iter_mut().zip(b).for_each(|(x, &y)| *x += y)
        })
    }

    /// The FID upsample.
    pub fn upsample<T: Float>(&self, x: &[T], dims: Dims, out: (usize, usize)) -> Result<Vec<T>> {
        self.times
            .time("upsample", || match (as_f32(x), self.fast::<T>()) {
                (Some(x), true) => Ok(from_f32(fast::upsample_forward(x, dims, out.0, out.1)?)),
                _ => upsample_forward(x, dims, out.0, out.1),
            })
    }

    /// The FID upsample's backward.
    pub fn upsample_backward<T: Float>(
        &self,
        dy: &[T],
        dims: Dims,
        out: (usize, usize),
    ) -> Result<Vec<T>> {
        self.times.time("upsample backward", || {
            match (as_f32(dy), self.fast::<T>()) {
                (Some(g), true) => Ok(from_f32(fast::upsample_backward(g, dims, out.0, out.1)?)),
                _ => upsample_backward(dy, dims, out.0, out.1),
            }
        })
    }
}
