//! Training: the plain reference backward of every operation the network and the authors' loss
//! use, generic over [`Float`] (f32 to train, f64 for finite-difference checks), on batched planar
//! tensors ([`Dims`]: `[batch][channels][height][width]`).
//!
//! - [`conv`]: the convolution (1×1 and 3×3, strides 1 and 2, the model's padding and bias);
//! - [`batchnorm`]: BatchNorm in train mode (batch statistics, PyTorch's running-statistics update);
//! - [`pointwise`]: LeakyReLU (slope 0.01) and the residual add;
//! - [`fid`]: the FID decoder's bilinear upsample (`align_corners=True`) and channel concatenation;
//! - [`softmax`], [`cross_entropy`] (class weights, range mask, hardest 15 %), [`lovasz`]
//!   (Lovász-Softmax), [`loss`] (the authors' 1.0·WCE + 3.0·Lovász);
//! - [`optim`]: AdamW and SGD as PyTorch steps them;
//! - [`params`] (a network's unfolded trainable state) and [`network`]: the whole network's
//!   train-mode forward with saved activations ([`network::Tape`]) and its backward, walking the one
//!   description (`model::Network`).
//!
//! - running a whole training ([`run`], the front door: [`start`] and [`resume`]): the data set
//!   ([`data`]), the recipe and optimizer ([`recipe`]), fresh weights ([`init`]), the run's files
//!   ([`checkpoint`], [`log`], [`curves`]) and its random draws ([`rng`]).
//! - [`memory`]: the allocator setting a training process wants (freed memory kept for the next step).
//! - [`fast`]: the f32 fast path of the same steps (GEMM convolutions on the fast executor's
//!   microkernel, parallel element-wise steps), which a tape runs by default ([`fast::Kernels`]).
//!
//! The definitions follow the authors' code (`docs/reference.md` §8, "Training"); each is checked
//! against f64 finite differences and PyTorch autograd (`tests/train_ops.rs`).

pub mod batchnorm;
pub mod checkpoint;
pub mod conv;
pub mod cross_entropy;
pub mod curves;
pub mod data;
pub mod dims;
pub mod fast;
pub mod fid;
pub mod float;
pub mod init;
pub mod log;
pub mod loss;
pub mod lovasz;
pub mod memory;
pub mod network;
pub mod optim;
pub mod params;
pub mod pointwise;
pub mod recipe;
pub mod rng;
pub mod run;
pub mod softmax;

pub use dims::Dims;
pub use float::Float;
pub use run::{resume, start, Init, Observer, TrainSpec};
