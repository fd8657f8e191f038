//! Every training kernel (`shaders/train/`) against its CPU twin in `fidnet::train` on random data:
//! the twin runs in f64 on the same f32 inputs (the optimizers in f32, their own arithmetic), and
//! each comparison prints its error, max |gpu − cpu| / max |cpu| over the tensor ("relative to the
//! largest value"), before it is held to a tolerance.

mod common;

use fidnet::gpu::device::dispatch::BufferCategory;
use fidnet::gpu::train::dispatches::Dispatches;
use fidnet::gpu::train::{batchnorm, conv, elementwise, fid, loss, lovasz, optim};
use fidnet::gpu::{GpuContext, Region};
use fidnet::model::random::Rng;
use fidnet::model::shape::ConvShape;
use fidnet::train::dims::Dims;
use fidnet::train::float::convert;

/// A storage buffer holding `values` (f32 or u32).
fn upload<T: bytemuck::Pod>(ctx: &GpuContext, values: &[T]) -> wgpu::Buffer {
    let usage =
        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST;
    let bytes: &[u8] = bytemuck::cast_slice(values);
    let padded = if bytes.is_empty() {
        &[0u8; 4][..]
    } else {
        bytes
    };
    ctx.create_buffer_init("test tensor", padded, usage, BufferCategory::Scratch)
}

/// A zeroed storage buffer of `bytes`.
fn zeroed(ctx: &GpuContext, bytes: u64) -> wgpu::Buffer {
    ctx.storage("test output", bytes, BufferCategory::Scratch)
}

fn read(ctx: &GpuContext, buffer: &wgpu::Buffer, values: usize) -> Vec<f32> {
    ctx.read_buffer(buffer, 0, values as u64 * 4).unwrap()
}

fn run(ctx: &GpuContext, dispatches: fidnet::error::Result<Dispatches>) {
    dispatches.unwrap().submit(ctx, "test");
}

fn random(rng: &mut Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.uniform(lo, hi)).collect()
}

fn r(b: &wgpu::Buffer) -> Region<'_> {
    Region::whole(b)
}

/// max |gpu − cpu| / max |cpu| (the largest absolute error when the reference is all zero).
fn relative_error(gpu: &[f32], cpu: &[f64]) -> f64 {
    assert_eq!(gpu.len(), cpu.len());
    let scale = cpu.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = gpu
        .iter()
        .zip(cpu)
        .fold(0.0f64, |m, (g, c)| m.max((*g as f64 - c).abs()));
    if scale > 0.0 {
        worst / scale
    } else {
        worst
    }
}

/// Prints the error of `what` and holds it to `tolerance`.
fn check(what: &str, gpu: &[f32], cpu: &[f64], tolerance: f64) {
    let e = relative_error(gpu, cpu);
    eprintln!(
        "{what}: max relative error {e:.3e} over {} values",
        cpu.len()
    );
    assert!(e <= tolerance, "{what}: {e:e} > {tolerance:e}");
}

fn to64(v: &[f32]) -> Vec<f64> {
    convert(v)
}

fn leaky_relu_backward_matches_the_cpu(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(1);
    let n = 3001;
    let mut y = random(&mut rng, n, -1.0, 1.0);
    y[..8].fill(0.0);
    let dy = random(&mut rng, n, -2.0, 2.0);
    let (yb, dyb, dxb) = (upload(ctx, &y), upload(ctx, &dy), zeroed(ctx, n as u64 * 4));
    run(
        ctx,
        elementwise::leaky_relu_backward(ctx, r(&yb), r(&dyb), r(&dxb), n),
    );
    let cpu = fidnet::train::pointwise::leaky_relu_backward(&to64(&y), &to64(&dy)).unwrap();
    check("leaky_relu_backward", &read(ctx, &dxb, n), &cpu, 1e-6);
}

/// The residual add's backward: dy written to one summand's gradient, added to the other's.
fn residual_add_backward_matches_the_cpu(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(2);
    let n = 2500;
    let dy = random(&mut rng, n, -1.0, 1.0);
    let earlier = random(&mut rng, n, -1.0, 1.0);
    let (dyb, first, second) = (
        upload(ctx, &dy),
        zeroed(ctx, n as u64 * 4),
        upload(ctx, &earlier),
    );
    run(
        ctx,
        elementwise::add_into(ctx, r(&dyb), r(&first), n, false),
    );
    run(
        ctx,
        elementwise::add_into(ctx, r(&dyb), r(&second), n, true),
    );
    let (a, b) = fidnet::train::pointwise::residual_add_backward(&to64(&dy));
    let summed: Vec<f64> = b.iter().zip(&earlier).map(|(g, e)| g + *e as f64).collect();
    check("add_into (write)", &read(ctx, &first, n), &a, 0.0);
    check(
        "add_into (accumulate)",
        &read(ctx, &second, n),
        &summed,
        1e-7,
    );
}

fn concat_backward_matches_the_cpu(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(3);
    let (batch, plane, channels) = (2, 35, [3usize, 5, 1]);
    let total: usize = channels.iter().sum();
    let dy = random(&mut rng, batch * total * plane, -1.0, 1.0);
    let dyb = upload(ctx, &dy);
    let cpu = fidnet::train::fid::concat_backward(&to64(&dy), &channels, batch, plane).unwrap();
    let mut first = 0;
    for (c, want) in channels.iter().zip(&cpu) {
        let out = zeroed(ctx, want.len() as u64 * 4);
        let slice = fid::ChannelSlice {
            batch,
            channels: *c,
            total,
            first,
            plane,
        };
        run(
            ctx,
            fid::concat_backward(ctx, r(&dyb), r(&out), slice, false),
        );
        check(
            &format!(
                "channel_slice (concat backward, channels {first}..{})",
                first + c
            ),
            &read(ctx, &out, want.len()),
            want,
            0.0,
        );
        first += c;
    }
}

fn adamw_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::optim::{AdamState, AdamW};
    let _g = common::gpu_lock();
    let mut rng = Rng::new(4);
    let n = 1537;
    let opt = AdamW::authors(2e-3);
    let mut param = random(&mut rng, n, -1.0, 1.0);
    let mut state = AdamState::<f32>::new(n);
    let (pb, mb, vb) = (
        upload(ctx, &param),
        zeroed(ctx, n as u64 * 4),
        zeroed(ctx, n as u64 * 4),
    );
    for step in 1..=3u64 {
        let grad = random(&mut rng, n, -0.5, 0.5);
        let gb = upload(ctx, &grad);
        let buffers = optim::AdamBuffers {
            param: r(&pb),
            grad: r(&gb),
            exp_avg: r(&mb),
            exp_avg_sq: r(&vb),
        };
        run(ctx, optim::adamw(ctx, &opt, step, buffers, n));
        opt.step(&mut param, &grad, &mut state).unwrap();
    }
    check(
        "adamw (3 steps): weights",
        &read(ctx, &pb, n),
        &to64(&param),
        1e-6,
    );
    check(
        "adamw: first moment",
        &read(ctx, &mb, n),
        &to64(&state.exp_avg),
        1e-6,
    );
    check(
        "adamw: second moment",
        &read(ctx, &vb, n),
        &to64(&state.exp_avg_sq),
        1e-6,
    );
}

fn sgd_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::optim::Sgd;
    let _g = common::gpu_lock();
    let mut rng = Rng::new(5);
    let n = 777;
    let momentum = Sgd {
        lr: 0.05,
        momentum: 0.9,
        dampening: 0.0,
        weight_decay: 1e-3,
        nesterov: true,
    };
    for (name, opt) in [("plain", Sgd::plain(0.1)), ("nesterov", momentum)] {
        let mut param = random(&mut rng, n, -1.0, 1.0);
        let mut buffer = vec![];
        let (pb, bb) = (upload(ctx, &param), zeroed(ctx, n as u64 * 4));
        for step in 0..3 {
            let grad = random(&mut rng, n, -0.5, 0.5);
            let gb = upload(ctx, &grad);
            let m = (opt.momentum != 0.0).then_some((r(&bb), step == 0));
            run(ctx, optim::sgd(ctx, &opt, r(&pb), r(&gb), m, n));
            opt.step(&mut param, &grad, &mut buffer).unwrap();
        }
        check(
            &format!("sgd {name} (3 steps): weights"),
            &read(ctx, &pb, n),
            &to64(&param),
            1e-6,
        );
        if !buffer.is_empty() {
            check(
                &format!("sgd {name}: momentum"),
                &read(ctx, &bb, n),
                &to64(&buffer),
                1e-6,
            );
        }
    }
}

/// The batch statistics, the output, the running statistics and the backward, one tile per channel
/// and several.
fn batch_norm_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::batchnorm as cpu;
    let _g = common::gpu_lock();
    let mut rng = Rng::new(6);
    for dims in [
        Dims::new(2, 5, 7, 33),
        Dims::new(2, 3, 40, 64),
        Dims::new(1, 2, 1, 3),
    ] {
        let what = |s: &str| format!("{s} {}", dims.describe());
        let x: Vec<f32> = random(&mut rng, dims.len(), -1.0, 3.0);
        let gamma = random(&mut rng, dims.channels, 0.5, 1.5);
        let beta = random(&mut rng, dims.channels, -0.5, 0.5);
        let dy = random(&mut rng, dims.len(), -1.0, 1.0);
        let running = random(&mut rng, 2 * dims.channels, 0.1, 1.0);
        let (xb, gb, bb, dyb) = (
            upload(ctx, &x),
            upload(ctx, &gamma),
            upload(ctx, &beta),
            upload(ctx, &dy),
        );
        let (rmb, rvb) = (
            upload(ctx, &running[..dims.channels]),
            upload(ctx, &running[dims.channels..]),
        );
        let scratch = zeroed(ctx, batchnorm::scratch_bytes(dims));
        let stats = zeroed(ctx, batchnorm::stats_values(dims) as u64 * 4);
        let c = dims.channels as u64 * 4;
        let (yb, dgb, dbb, dxb) = (
            zeroed(ctx, dims.len() as u64 * 4),
            zeroed(ctx, c),
            zeroed(ctx, c),
            zeroed(ctx, dims.len() as u64 * 4),
        );
        run(
            ctx,
            batchnorm::batch_stats(ctx, r(&xb), dims, r(&scratch), r(&stats)),
        );
        let affine = batchnorm::Affine {
            gamma: r(&gb),
            beta: r(&bb),
        };
        run(
            ctx,
            batchnorm::normalise(ctx, r(&xb), r(&stats), affine, r(&yb), dims),
        );
        run(
            ctx,
            batchnorm::update_running_stats(
                ctx,
                r(&stats),
                r(&rmb),
                r(&rvb),
                dims,
                cpu::BN_MOMENTUM,
            ),
        );
        let b = batchnorm::BackwardBuffers {
            x: r(&xb),
            dy: r(&dyb),
            stats: r(&stats),
            gamma: r(&gb),
            scratch: r(&scratch),
            dgamma: r(&dgb),
            dbeta: r(&dbb),
            dx: r(&dxb),
        };
        run(ctx, batchnorm::backward(ctx, b, dims));

        let (x64, g64) = (to64(&x), to64(&gamma));
        let (y, s) = cpu::batch_norm_train_forward(&x64, dims, &g64, &to64(&beta)).unwrap();
        let got: Vec<batchnorm::ChannelStats> = ctx.read_buffer(&stats, 0, c * 4).unwrap();
        let field = |f: fn(&batchnorm::ChannelStats) -> f32| got.iter().map(f).collect::<Vec<_>>();
        check(&what("bn_stats mean"), &field(|s| s.mean), &s.mean, 1e-5);
        check(
            &what("bn_stats variance"),
            &field(|s| s.variance),
            &s.var,
            1e-5,
        );
        check(
            &what("bn_stats inv_std"),
            &field(|s| s.inv_std),
            &s.inv_std,
            1e-5,
        );
        check(&what("bn_normalise"), &read(ctx, &yb, dims.len()), &y, 1e-5);
        let (mut rm, mut rv) = (
            to64(&running[..dims.channels]),
            to64(&running[dims.channels..]),
        );
        cpu::update_running_stats(&mut rm, &mut rv, &s, cpu::BN_MOMENTUM).unwrap();
        check(
            &what("bn_running_stats mean"),
            &read(ctx, &rmb, dims.channels),
            &rm,
            1e-5,
        );
        check(
            &what("bn_running_stats var"),
            &read(ctx, &rvb, dims.channels),
            &rv,
            1e-5,
        );
        let grads = cpu::batch_norm_train_backward(&x64, dims, &g64, &s, &to64(&dy)).unwrap();
        check(
            &what("bn backward dγ"),
            &read(ctx, &dgb, dims.channels),
            &grads.gamma,
            1e-5,
        );
        check(
            &what("bn backward dβ"),
            &read(ctx, &dbb, dims.channels),
            &grads.beta,
            1e-5,
        );
        check(
            &what("bn backward dx"),
            &read(ctx, &dxb, dims.len()),
            &grads.input,
            1e-4,
        );
    }
}

fn upsample_backward_matches_the_cpu(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(7);
    for (dims, oh, ow) in [
        (Dims::new(2, 3, 4, 8), 16, 64),
        (Dims::new(1, 2, 3, 5), 7, 13),
        (Dims::new(1, 1, 1, 3), 4, 9),
        (Dims::new(1, 2, 4, 4), 4, 4),
        (Dims::new(1, 1, 8, 16), 64, 128),
    ] {
        let dy = random(&mut rng, dims.batch * dims.channels * oh * ow, -1.0, 1.0);
        let (dyb, dxb) = (upload(ctx, &dy), zeroed(ctx, dims.len() as u64 * 4));
        run(
            ctx,
            fid::upsample_backward(ctx, r(&dyb), r(&dxb), dims, oh, ow),
        );
        let cpu = fidnet::train::fid::upsample_backward(&to64(&dy), dims, oh, ow).unwrap();
        let what = format!("upsample_backward {} -> {oh}x{ow}", dims.describe());
        check(&what, &read(ctx, &dxb, dims.len()), &cpu, 1e-6);
    }
}

/// A convolution's train-mode forward against the CPU's, with its bias and without.
fn check_conv_forward(ctx: &GpuContext, rng: &mut Rng, shape: ConvShape, batch: usize) {
    let x = random(rng, batch * shape.input_len(), -1.0, 1.0);
    let w = random(rng, shape.weight_len(), -0.5, 0.5);
    let bias = random(rng, shape.cout, -1.0, 1.0);
    let (xb, wb, bb) = (upload(ctx, &x), upload(ctx, &w), upload(ctx, &bias));
    let what = format!(
        "{}x{} s{} {}->{} {}x{} batch {batch}",
        shape.kernel, shape.kernel, shape.stride, shape.cin, shape.cout, shape.in_h, shape.in_w
    );
    for with_bias in [true, false] {
        // Filled with garbage first, so that a value the kernel fails to write shows.
        let yb = upload(ctx, &vec![f32::NAN; batch * shape.output_len()]);
        let b = conv::ForwardBuffers {
            x: r(&xb),
            weight: r(&wb),
            bias: with_bias.then(|| r(&bb)),
            y: r(&yb),
        };
        run(ctx, conv::forward(ctx, &shape, batch, b));
        let cpu_bias = with_bias.then(|| to64(&bias));
        let cpu = fidnet::train::conv::conv2d_forward(
            &to64(&x),
            batch,
            &shape,
            &to64(&w),
            cpu_bias.as_deref(),
        )
        .unwrap();
        let gpu = read(ctx, &yb, cpu.len());
        let bias_word = if with_bias { "with bias" } else { "no bias" };
        check(
            &format!("conv_forward {what} {bias_word}"),
            &gpu,
            &cpu,
            1e-5,
        );
    }
}

fn conv_forward_matches_the_cpu(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(12);
    for (kernel, stride) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
        for (cin, cout, h, w) in [(5, 7, 9, 11), (70, 20, 6, 10)] {
            let shape = ConvShape {
                cin,
                cout,
                kernel,
                stride,
                in_h: h,
                in_w: w,
            };
            check_conv_forward(ctx, &mut rng, shape, 2);
        }
    }
}

/// The released width on a band of a 64×2048 scan, batch 2, as the gradients' realistic test.
fn conv_forward_matches_the_cpu_at_a_realistic_size(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(13);
    let shape = ConvShape {
        cin: 128,
        cout: 128,
        kernel: 3,
        stride: 1,
        in_h: 8,
        in_w: 256,
    };
    check_conv_forward(ctx, &mut rng, shape, 2);
}

/// Both gradients of one convolution against the CPU's, the data gradient also accumulated.
fn check_conv(ctx: &GpuContext, rng: &mut Rng, shape: ConvShape, batch: usize, tolerance: f64) {
    let x = random(rng, batch * shape.input_len(), -1.0, 1.0);
    let w = random(rng, shape.weight_len(), -0.5, 0.5);
    let dy = random(rng, batch * shape.output_len(), -1.0, 1.0);
    let earlier = random(rng, x.len(), -1.0, 1.0);
    let (xb, wb, dyb, dxb) = (
        upload(ctx, &x),
        upload(ctx, &w),
        upload(ctx, &dy),
        upload(ctx, &earlier),
    );
    let scratch = zeroed(ctx, conv::weight_grad_scratch_bytes(&shape, batch));
    let dwb = zeroed(ctx, shape.weight_len() as u64 * 4);
    run(
        ctx,
        conv::data_grad(ctx, &shape, batch, r(&dyb), r(&wb), r(&dxb), true),
    );
    let b = conv::WeightGradBuffers {
        x: r(&xb),
        dy: r(&dyb),
        scratch: r(&scratch),
        dw: r(&dwb),
    };
    run(ctx, conv::weight_grad(ctx, &shape, batch, b, false));
    let dbb = zeroed(ctx, shape.cout as u64 * 4);
    run(ctx, conv::bias_grad(ctx, &shape, batch, r(&dyb), r(&dbb)));
    let cpu = fidnet::train::conv::conv2d_backward(&to64(&x), batch, &shape, &to64(&w), &to64(&dy))
        .unwrap();
    let dx: Vec<f64> = cpu
        .input
        .iter()
        .zip(&earlier)
        .map(|(g, e)| g + *e as f64)
        .collect();
    let what = format!(
        "{}x{} s{} {}->{} {}x{} batch {batch}",
        shape.kernel, shape.kernel, shape.stride, shape.cin, shape.cout, shape.in_h, shape.in_w
    );
    let (chunk, chunks) = conv::weight_grad_chunks(&shape, batch);
    check(
        &format!("conv_data_grad {what} (accumulated)"),
        &read(ctx, &dxb, dx.len()),
        &dx,
        tolerance,
    );
    check(
        &format!("conv_weight_grad {what} ({chunks} chunks of {chunk} pixels)"),
        &read(ctx, &dwb, shape.weight_len()),
        &cpu.weight,
        tolerance,
    );
    let db = read(ctx, &dbb, shape.cout);
    check(
        &format!("channel_sum (conv bias grad) {what}"),
        &db,
        &cpu.bias,
        tolerance,
    );
}

fn conv_gradients_match_the_cpu(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(8);
    for (kernel, stride) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
        for (cin, cout, h, w) in [(5, 7, 9, 11), (70, 20, 6, 10)] {
            let shape = ConvShape {
                cin,
                cout,
                kernel,
                stride,
                in_h: h,
                in_w: w,
            };
            check_conv(ctx, &mut rng, shape, 2, 1e-5);
        }
    }
}

/// A layer of the released width on a band of a 64×2048 scan, batch 2: the weight gradient's
/// reduction in many chunks.
fn conv_gradients_match_the_cpu_at_a_realistic_size(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(9);
    let shape = ConvShape {
        cin: 128,
        cout: 128,
        kernel: 3,
        stride: 1,
        in_h: 8,
        in_w: 256,
    };
    check_conv(ctx, &mut rng, shape, 2, 1e-5);
}

/// The full frame of a training step, 64×2048 batch 2, at narrow widths (the f64 reference of the
/// released 128 channels takes minutes on two cores): the weight gradient's reduction over 262,144
/// output pixels in 256 chunks, and a stride-2 layer's. Opt-in (`-- --ignored`).
fn conv_gradients_match_the_cpu_at_64x2048_batch_2(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(11);
    for (cin, cout, stride) in [(16, 16, 1), (16, 32, 2)] {
        let shape = ConvShape {
            cin,
            cout,
            kernel: 3,
            stride,
            in_h: 64,
            in_w: 2048,
        };
        check_conv(ctx, &mut rng, shape, 2, 1e-5);
    }
}

/// Random logits and labels at `dims`, a mask drawn after them by `mask`, the authors' class
/// weights, and the GPU's softmax cross-entropy over them (its pixel losses and logit gradient)
/// choosing `k` pixels.
struct CrossEntropyRun {
    logits: Vec<f32>,
    labels: Vec<u32>,
    mask: Vec<f32>,
    weights: Vec<f32>,
    losses: wgpu::Buffer,
    grad: wgpu::Buffer,
    probs: wgpu::Buffer,
}

impl CrossEntropyRun {
    fn new(
        ctx: &GpuContext,
        rng: &mut Rng,
        dims: Dims,
        mask: impl FnOnce(&mut Rng) -> Vec<f32>,
        k: usize,
    ) -> CrossEntropyRun {
        use fidnet::train::cross_entropy as cpu;
        let logits = random(rng, dims.len(), -4.0, 4.0);
        let labels: Vec<u32> = (0..dims.pixels())
            .map(|_| (rng.next_f32() * 20.0) as u32 % 20)
            .collect();
        let mask = mask(rng);
        let weights: Vec<f32> = cpu::class_weights().iter().map(|&w| w as f32).collect();
        let bufs = [
            upload(ctx, &logits),
            upload(ctx, &labels),
            upload(ctx, &mask),
            upload(ctx, &weights),
        ];
        let (losses, grad, probs) = (
            zeroed(ctx, dims.pixels() as u64 * 4),
            zeroed(ctx, dims.len() as u64 * 4),
            zeroed(ctx, dims.len() as u64 * 4),
        );
        let b = loss::CrossEntropyBuffers {
            logits: r(&bufs[0]),
            labels: r(&bufs[1]),
            mask: r(&bufs[2]),
            weights: r(&bufs[3]),
            losses: r(&losses),
            grad: r(&grad),
            probs: r(&probs),
        };
        run(ctx, loss::softmax_cross_entropy(ctx, b, dims, k));
        CrossEntropyRun {
            logits,
            labels,
            mask,
            weights,
            losses,
            grad,
            probs,
        }
    }

    /// The logits, mask and class weights in f64, as the CPU twins take them.
    fn inputs64(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        (to64(&self.logits), to64(&self.mask), to64(&self.weights))
    }
}

fn softmax_cross_entropy_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::cross_entropy as cpu;
    let _g = common::gpu_lock();
    let mut rng = Rng::new(10);
    let dims = Dims::new(2, fidnet::classes::NUM_CLASSES, 8, 24);
    let mask = |rng: &mut Rng| random(rng, dims.pixels(), 0.0, 1.2);
    let ce = CrossEntropyRun::new(ctx, &mut rng, dims, mask, dims.pixels());
    let (z, m, w) = ce.inputs64();
    let pixel = cpu::pixel_losses(&z, &ce.labels, &m, dims, &w).unwrap();
    // Every pixel chosen: the mean over all of them.
    let all = cpu::weighted_cross_entropy(&z, &ce.labels, &m, dims, &w, 1.0).unwrap();
    check(
        "softmax_cross_entropy pixel losses",
        &read(ctx, &ce.losses, dims.pixels()),
        &pixel,
        1e-5,
    );
    check(
        "softmax_cross_entropy gradient",
        &read(ctx, &ce.grad, dims.len()),
        &all.grad,
        1e-5,
    );
    check(
        "softmax_cross_entropy softmax",
        &read(ctx, &ce.probs, dims.len()),
        &fidnet::train::softmax::softmax_forward(&z, dims).unwrap(),
        1e-6,
    );
}

/// The authors' loss term: the mean of the hardest 15 % of the pixel losses and its gradient, with
/// a fifth of the pixels masked out (losses of exactly 0).
fn hardest_cross_entropy_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::cross_entropy as cpu;
    let _g = common::gpu_lock();
    let mut rng = Rng::new(12);
    let dims = Dims::new(2, fidnet::classes::NUM_CLASSES, 16, 40);
    let mask = |rng: &mut Rng| -> Vec<f32> {
        (0..dims.pixels())
            .map(|_| {
                if rng.next_f32() < 0.2 {
                    0.0
                } else {
                    rng.uniform(0.1, 1.2)
                }
            })
            .collect()
    };
    let k = cpu::hardest_count(dims.pixels(), cpu::HARDEST_FRACTION).unwrap();
    let ce = CrossEntropyRun::new(ctx, &mut rng, dims, mask, k);
    let loss_buf = zeroed(ctx, 4);
    let h = loss::HardestBuffers {
        losses: r(&ce.losses),
        grad: r(&ce.grad),
        loss: r(&loss_buf),
    };
    run(ctx, loss::hardest_mean(ctx, h, dims, k));
    let (z, m, w) = ce.inputs64();
    let want =
        cpu::weighted_cross_entropy(&z, &ce.labels, &m, dims, &w, cpu::HARDEST_FRACTION).unwrap();
    check(
        &format!("hardest_* loss (k = {k} of {})", dims.pixels()),
        &read(ctx, &loss_buf, 1),
        &[want.loss],
        1e-6,
    );
    check(
        "hardest_* gradient",
        &read(ctx, &ce.grad, dims.len()),
        &want.grad,
        1e-5,
    );
}

/// The selection alone on losses with many equal values (and a NaN, the largest as in topk), at a
/// small size and at a 64×2048 batch of 2: the pixels it keeps are `cross_entropy::hardest`'s, the
/// earlier pixel first among equal losses.
fn hardest_selection_takes_ties_in_pixel_order(ctx: &GpuContext) {
    use fidnet::train::cross_entropy as cpu;
    let _g = common::gpu_lock();
    let mut rng = Rng::new(13);
    let values = [0.0f32, 0.5, 1.0, 2.0, 3.0];
    for dims in [Dims::new(1, 1, 37, 61), Dims::new(2, 1, 64, 2048)] {
        let mut losses: Vec<f32> = (0..dims.pixels())
            .map(|_| values[(rng.next_f32() * 5.0) as usize % 5])
            .collect();
        losses[100] = f32::NAN;
        for fraction in [cpu::HARDEST_FRACTION, 0.5, 0.9] {
            let k = cpu::hardest_count(dims.pixels(), fraction).unwrap();
            let ones = vec![1.0f32; dims.len()];
            let (lb, gb, loss) = (upload(ctx, &losses), upload(ctx, &ones), zeroed(ctx, 4));
            let h = loss::HardestBuffers {
                losses: r(&lb),
                grad: r(&gb),
                loss: r(&loss),
            };
            run(ctx, loss::hardest_mean(ctx, h, dims, k));
            let kept: Vec<usize> = read(ctx, &gb, dims.len())
                .iter()
                .enumerate()
                .filter(|(_, g)| **g != 0.0)
                .map(|(i, _)| i)
                .collect();
            let want = cpu::hardest(&losses, fraction).unwrap();
            assert!(kept == want, "{}, fraction {fraction}", dims.describe());
            eprintln!(
                "hardest_* selection {}, fraction {fraction}: the same {k} of {} pixels as the CPU's",
                dims.describe(),
                dims.pixels()
            );
        }
    }
}

/// The GPU's Lovász term of `probs` against `labels`: its loss and probability gradient.
fn gpu_lovasz(ctx: &GpuContext, probs: &[f32], labels: &[u32], dims: Dims) -> (f32, Vec<f32>) {
    let (pb, lb) = (upload(ctx, probs), upload(ctx, labels));
    let (grad, loss) = (zeroed(ctx, dims.len() as u64 * 4), zeroed(ctx, 4));
    let b = lovasz::LovaszBuffers {
        probs: r(&pb),
        labels: r(&lb),
        grad: r(&grad),
        loss: r(&loss),
    };
    run(ctx, lovasz::lovasz_softmax(ctx, b, dims));
    (read(ctx, &loss, 1)[0], read(ctx, &grad, dims.len()))
}

/// Labels drawn from `0..classes` (0 the ignored one) at `dims`.
fn random_labels(rng: &mut Rng, dims: Dims, classes: u32) -> Vec<u32> {
    (0..dims.pixels())
        .map(|_| (rng.next_f32() * classes as f32) as u32 % classes)
        .collect()
}

/// Holds the GPU's Lovász loss and gradient to `train::lovasz` (in f64 on the same inputs).
fn check_lovasz(ctx: &GpuContext, what: &str, probs: &[f32], labels: &[u32], dims: Dims) {
    let (loss, grad) = gpu_lovasz(ctx, probs, labels, dims);
    let want = fidnet::train::lovasz::lovasz_softmax(&to64(probs), labels, dims).unwrap();
    check(
        &format!("lovasz_* loss, {what}"),
        &[loss],
        &[want.loss],
        1e-5,
    );
    check(
        &format!("lovasz_* gradient, {what}"),
        &grad,
        &want.grad,
        1e-5,
    );
}

/// Softmax probabilities of random logits, a tenth of the pixels labelled 0 (ignored) or more, at a
/// small size, with only a few classes present, and at 64×512 batch 2.
fn lovasz_softmax_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::softmax::softmax_forward;
    let _g = common::gpu_lock();
    let mut rng = Rng::new(20);
    let classes = fidnet::classes::NUM_CLASSES;
    for (dims, present) in [
        (Dims::new(2, classes, 16, 40), classes as u32),
        (Dims::new(1, classes, 9, 31), 4),
        (Dims::new(2, classes, 64, 512), classes as u32),
    ] {
        let logits = random(&mut rng, dims.len(), -4.0, 4.0);
        let probs = softmax_forward(&logits, dims).unwrap();
        let labels = random_labels(&mut rng, dims, present);
        let what = format!("{}, labels below {present}", dims.describe());
        check_lovasz(ctx, &what, &probs, &labels, dims);
    }
}

/// At 64×2048 batch 2 (opt-in: 20 rows of 262,144 entries sorted, and the f64 twin): the sort's 1,024
/// blocks a row, the scans' runs of several values an invocation.
fn lovasz_softmax_matches_the_cpu_at_64x2048_batch_2(ctx: &GpuContext) {
    use fidnet::train::softmax::softmax_forward;
    let _g = common::gpu_lock();
    let mut rng = Rng::new(24);
    let dims = Dims::new(2, fidnet::classes::NUM_CLASSES, 64, 2048);
    let logits = random(&mut rng, dims.len(), -4.0, 4.0);
    let probs = softmax_forward(&logits, dims).unwrap();
    let labels = random_labels(&mut rng, dims, dims.channels as u32);
    check_lovasz(ctx, &dims.describe(), &probs, &labels, dims);
}

/// Many equal errors (probabilities from five values): the GPU keeps the CPU's order among them (the
/// pixel order), and the loss does not change when the pixels are permuted, which reorders every
/// tie; all probabilities 1/2 give the hand-derived loss 1/2 (a constant error e has the extension
/// e · J(all pixels) = e).
fn lovasz_ties_do_not_change_the_loss(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let mut rng = Rng::new(21);
    let dims = Dims::new(2, 6, 24, 64);
    let values = [0.0f32, 0.25, 0.5, 0.75, 1.0];
    let probs: Vec<f32> = (0..dims.len())
        .map(|_| values[(rng.next_f32() * 5.0) as usize % 5])
        .collect();
    let labels = random_labels(&mut rng, dims, 6);
    check_lovasz(ctx, "five probability values", &probs, &labels, dims);
    // Pixels reversed within each image and the images swapped: the same sets of errors per class.
    let plane = dims.plane();
    let flip = |p: usize| (dims.pixels() - 1 - p) % dims.pixels();
    let flipped_labels: Vec<u32> = (0..dims.pixels()).map(|p| labels[flip(p)]).collect();
    let mut flipped_probs = vec![0.0f32; dims.len()];
    for p in 0..dims.pixels() {
        let (n, q) = (p / plane, p % plane);
        let (fnn, fq) = (flip(p) / plane, flip(p) % plane);
        for c in 0..dims.channels {
            flipped_probs[dims.plane_offset(n, c) + q] = probs[dims.plane_offset(fnn, c) + fq];
        }
    }
    let (loss, _) = gpu_lovasz(ctx, &probs, &labels, dims);
    let (flipped, _) = gpu_lovasz(ctx, &flipped_probs, &flipped_labels, dims);
    eprintln!("lovasz_* loss with many ties: {loss}, pixels permuted: {flipped}");
    assert!(
        (loss - flipped).abs() <= 1e-6 * loss.abs(),
        "{loss} vs {flipped}"
    );
    let (half, _) = gpu_lovasz(ctx, &vec![0.5; dims.len()], &labels, dims);
    assert!(
        (half - 0.5).abs() <= 1e-6,
        "constant error 1/2: loss {half}"
    );
}

/// No labelled pixel: loss 0 and gradient 0 (the authors' code gives NaN).
fn lovasz_without_a_labelled_pixel_is_zero(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let dims = Dims::new(1, 5, 3, 7);
    let (loss, grad) = gpu_lovasz(ctx, &vec![0.3; dims.len()], &vec![0; dims.pixels()], dims);
    assert_eq!(loss, 0.0);
    assert!(grad.iter().all(|&g| g == 0.0));
}

/// The authors' whole loss on the GPU (softmax cross-entropy, hardest 15 %, Lovász on the same
/// softmax, its gradient weighted 3 and added through the softmax's backward) against
/// `train::loss::segmentation_loss`.
fn authors_loss_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::cross_entropy as cpu;
    use fidnet::train::loss::{segmentation_loss, LossRecipe};
    let _g = common::gpu_lock();
    let mut rng = Rng::new(22);
    let dims = Dims::new(2, fidnet::classes::NUM_CLASSES, 16, 64);
    let mask = |rng: &mut Rng| random(rng, dims.pixels(), 0.0, 1.2);
    let k = cpu::hardest_count(dims.pixels(), cpu::HARDEST_FRACTION).unwrap();
    let ce = CrossEntropyRun::new(ctx, &mut rng, dims, mask, k);
    let (ce_loss, lovasz_loss, dprobs) = (
        zeroed(ctx, 4),
        zeroed(ctx, 4),
        zeroed(ctx, dims.len() as u64 * 4),
    );
    let h = loss::HardestBuffers {
        losses: r(&ce.losses),
        grad: r(&ce.grad),
        loss: r(&ce_loss),
    };
    run(ctx, loss::hardest_mean(ctx, h, dims, k));
    let labels = upload(ctx, &ce.labels);
    let b = lovasz::LovaszBuffers {
        probs: r(&ce.probs),
        labels: r(&labels),
        grad: r(&dprobs),
        loss: r(&lovasz_loss),
    };
    run(ctx, lovasz::lovasz_softmax(ctx, b, dims));
    let recipe = LossRecipe::authors();
    let back = loss::SoftmaxBackwardBuffers {
        probs: r(&ce.probs),
        dprobs: r(&dprobs),
        grad: r(&ce.grad),
    };
    run(
        ctx,
        loss::softmax_backward(ctx, back, dims, recipe.lovasz_weight as f32, true),
    );
    let (z, m, _) = ce.inputs64();
    let want = segmentation_loss(&z, &ce.labels, &m, dims, &recipe).unwrap();
    let total = recipe.cross_entropy_weight as f32 * read(ctx, &ce_loss, 1)[0]
        + recipe.lovasz_weight as f32 * read(ctx, &lovasz_loss, 1)[0];
    check(
        "the authors' loss (1 x WCE + 3 x Lovasz)",
        &[total],
        &[want.total],
        1e-5,
    );
    check(
        "its logits' gradient",
        &read(ctx, &ce.grad, dims.len()),
        &want.grad_logits,
        1e-5,
    );
}

/// `softmax_backward.wgsl`, written and added, against `softmax::softmax_backward`.
fn softmax_backward_matches_the_cpu(ctx: &GpuContext) {
    use fidnet::train::softmax::{softmax_backward, softmax_forward};
    let _g = common::gpu_lock();
    let mut rng = Rng::new(23);
    let dims = Dims::new(2, 7, 9, 13);
    let probs = softmax_forward(&random(&mut rng, dims.len(), -3.0, 3.0), dims).unwrap();
    let dprobs = random(&mut rng, dims.len(), -1.0, 1.0);
    let before = random(&mut rng, dims.len(), -1.0, 1.0);
    let (pb, db) = (upload(ctx, &probs), upload(ctx, &dprobs));
    let scaled: Vec<f64> = dprobs.iter().map(|&d| 3.0 * d as f64).collect();
    let want = softmax_backward(&to64(&probs), &scaled, dims).unwrap();
    for accumulate in [false, true] {
        let grad = upload(ctx, &before);
        let b = loss::SoftmaxBackwardBuffers {
            probs: r(&pb),
            dprobs: r(&db),
            grad: r(&grad),
        };
        run(ctx, loss::softmax_backward(ctx, b, dims, 3.0, accumulate));
        let expected: Vec<f64> = want
            .iter()
            .zip(&before)
            .map(|(w, &b)| w + if accumulate { b as f64 } else { 0.0 })
            .collect();
        let what = format!("softmax_backward, accumulate {accumulate}");
        check(&what, &read(ctx, &grad, dims.len()), &expected, 1e-6);
    }
}

/// Every output pixel lands in exactly one chunk, chunks are whole reduction steps, and the scratch
/// stays within its cap unless one chunk is all there is.
fn weight_gradient_chunks_cover_every_pixel_within_the_scratch() {
    use fidnet::gpu::train::kernels::GRAD_STEP;
    for (cin, cout, h, w, batch) in [
        (128, 128, 64, 2048, 2),
        (512, 128, 1, 1, 1),
        (8, 64, 64, 2048, 16),
    ] {
        let shape = ConvShape {
            cin,
            cout,
            kernel: 3,
            stride: 1,
            in_h: h,
            in_w: w,
        };
        let pixels = batch * h * w;
        let (chunk, chunks) = conv::weight_grad_chunks(&shape, batch);
        assert_eq!(chunk % GRAD_STEP as usize, 0);
        assert!(
            chunk * chunks >= pixels && chunk * (chunks - 1) < pixels,
            "{chunk} x {chunks}"
        );
        let scratch = conv::weight_grad_scratch_bytes(&shape, batch);
        assert!(
            chunks == 1 || scratch <= conv::WEIGHT_GRAD_SCRATCH_MAX,
            "{scratch}"
        );
    }
}

/// A buffer smaller than the operation's tensors, or a slice beyond the concatenation, is refused
/// before anything is dispatched, naming what it is for.
fn undersized_buffers_are_refused(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let small = zeroed(ctx, 16);
    let big = zeroed(ctx, 4096);
    let err = elementwise::leaky_relu_backward(ctx, r(&big), r(&big), r(&small), 100).unwrap_err();
    assert!(err.to_string().contains("dx"), "{err}");
    let shape = ConvShape {
        cin: 4,
        cout: 4,
        kernel: 3,
        stride: 1,
        in_h: 8,
        in_w: 8,
    };
    let err = conv::data_grad(ctx, &shape, 1, r(&big), r(&big), r(&small), false).unwrap_err();
    assert!(err.to_string().contains("conv input gradient"), "{err}");
    let two = zeroed(ctx, 8);
    let b = conv::ForwardBuffers {
        x: r(&big),
        weight: r(&big),
        // Two values for four output channels.
        bias: Some(r(&two)),
        y: r(&big),
    };
    let err = conv::forward(ctx, &shape, 1, b).unwrap_err();
    assert!(err.to_string().contains("conv bias"), "{err}");
    let slice = fid::ChannelSlice {
        batch: 1,
        channels: 3,
        total: 4,
        first: 2,
        plane: 4,
    };
    let err = fid::concat_backward(ctx, r(&big), r(&big), slice, false).unwrap_err();
    assert!(err.to_string().contains("channels 2..5"), "{err}");
    let b = lovasz::LovaszBuffers {
        probs: r(&big),
        labels: r(&big),
        grad: r(&small),
        loss: r(&big),
    };
    let err = lovasz::lovasz_softmax(ctx, b, Dims::new(1, 4, 4, 8)).unwrap_err();
    assert!(
        err.to_string().contains("lovasz probability gradient"),
        "{err}"
    );
}

test_main!(
    cpu: [weight_gradient_chunks_cover_every_pixel_within_the_scratch],
    gpu: [
        leaky_relu_backward_matches_the_cpu,
        residual_add_backward_matches_the_cpu,
        concat_backward_matches_the_cpu,
        adamw_matches_the_cpu,
        sgd_matches_the_cpu,
        batch_norm_matches_the_cpu,
        upsample_backward_matches_the_cpu,
        conv_forward_matches_the_cpu,
        conv_forward_matches_the_cpu_at_a_realistic_size,
        conv_gradients_match_the_cpu,
        conv_gradients_match_the_cpu_at_a_realistic_size,
        softmax_cross_entropy_matches_the_cpu,
        hardest_cross_entropy_matches_the_cpu,
        hardest_selection_takes_ties_in_pixel_order,
        lovasz_softmax_matches_the_cpu,
        lovasz_ties_do_not_change_the_loss,
        lovasz_without_a_labelled_pixel_is_zero,
        softmax_backward_matches_the_cpu,
        authors_loss_matches_the_cpu,
        undersized_buffers_are_refused,
    ],
    ignored_gpu: [
        conv_gradients_match_the_cpu_at_64x2048_batch_2,
        lovasz_softmax_matches_the_cpu_at_64x2048_batch_2,
    ],
);
