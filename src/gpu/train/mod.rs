//! The training kernels' host side: each operation of the CPU trainer's backward (`crate::train`)
//! as GPU dispatches on buffers the caller holds, f32 and planar `[B][C][H][W]` as the CPU trainer
//! keeps its tensors, so that each kernel has that trainer's function as its CPU twin.
//!
//! - [`kernels`]: the closed set of training kernels (a leaf the kernel registry names);
//! - [`dispatches`]: what one operation prepares, and submitting it;
//! - [`elementwise`]: LeakyReLU's backward and the gradient copy / accumulate (residual add);
//! - [`fid`]: the FID upsample's backward (a gather) and the concatenation's (channel slices);
//! - [`batchnorm`]: train-mode BatchNorm's batch statistics, output, running statistics and backward;
//! - [`conv`]: the convolution's data and weight gradients;
//! - [`loss`]: softmax and the weighted, masked cross-entropy per pixel, and the mean of the hardest
//!   15 % of the pixel losses (a radix select), and the softmax's backward;
//! - [`lovasz`]: the Lovász-Softmax term (a radix sort of each class's errors);
//! - [`optim`]: AdamW and SGD in place on flat weight buffers;
//! - [`plan`]: the memory of one training step, by category, computed without a device.

pub mod batchnorm;
pub mod conv;
pub mod dispatches;
pub mod elementwise;
pub mod fid;
pub mod kernels;
pub mod loss;
pub mod lovasz;
pub mod optim;
pub mod plan;
