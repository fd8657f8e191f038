//! GPU convolution (`shaders/conv.wgsl`, `fidnet::gpu::conv`) against the CPU reference
//! (`fidnet::cpu::conv::conv2d` + `add_inplace` + `leaky_relu_inplace`), plus offline naga validation
//! of every specialisation. Shapes are small because lavapipe runs the shaders on the CPU; they are
//! chosen around the 128-pixel × 128-channel × 8-k tile: exactly one tile, one short of a tile in
//! every dimension, channel counts that are not multiples of 4, odd image sizes, several tiles.

mod common;

use fidnet::cpu::conv::{add_inplace, conv2d, leaky_relu_inplace};
use fidnet::cpu::winograd::{conv3x3_winograd_f2, conv3x3_winograd_f4};
use fidnet::gpu::conv::algo::winograd4;
use fidnet::gpu::conv::{
    from_blocked, read_blocked, to_blocked, upload_blocked, ConvArgs, ConvKernel, ConvPipelines,
    ConvShape, ConvVariant, ConvWeights, DirectTile, LayerWeights, Precision,
};
use fidnet::gpu::GpuContext;

/// xorshift64* — deterministic test data without a rand crate.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    /// Uniform in [-1, 1).
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40; // 24 bits
        v as f32 / (1u64 << 23) as f32 - 1.0
    }
    fn vec(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| self.next() * scale).collect()
    }
}

/// One parity case.
#[derive(Clone, Copy, Debug)]
struct Case {
    name: &'static str,
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    h: usize,
    w: usize,
    bias: bool,
    residual: bool,
    leaky: bool,
    /// Input channel chunk sizes (empty = one buffer).
    in_chunks: &'static [usize],
    /// Output channel chunk sizes (empty = one buffer).
    out_chunks: &'static [usize],
    /// The kernel variant.
    variant: ConvVariant,
}

const fn case(
    name: &'static str,
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    h: usize,
    w: usize,
) -> Case {
    Case {
        name,
        cin,
        cout,
        k,
        s,
        h,
        w,
        bias: true,
        residual: false,
        leaky: false,
        in_chunks: &[],
        out_chunks: &[],
        variant: ConvVariant::Direct,
    }
}

impl Case {
    /// The case's convolution.
    fn shape(&self) -> ConvShape {
        ConvShape {
            cin: self.cin,
            cout: self.cout,
            kernel: self.k,
            stride: self.s,
            in_h: self.h,
            in_w: self.w,
        }
    }
}

/// Inputs, weights and the CPU result of a case.
struct Data {
    input: Vec<f32>,
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
    residual: Option<Vec<f32>>,
    expected: Vec<f32>,
    oh: usize,
    ow: usize,
}

fn round_f16(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&x| half::f16::from_f32(x).to_f32()).collect()
}

fn make_data(c: &Case, seed: u64, precision: Precision) -> Data {
    let mut rng = Rng::new(seed);
    let kk = c.cin * c.k * c.k;
    let mut input = rng.vec(c.cin * c.h * c.w, 1.0);
    let weight = rng.vec(c.cout * kk, 1.0 / (kk as f32).sqrt());
    let bias = c.bias.then(|| rng.vec(c.cout, 0.5));
    let (oh, ow) = (
        fidnet::cpu::conv::conv_out_size(c.h, c.k, c.s),
        fidnet::cpu::conv::conv_out_size(c.w, c.k, c.s),
    );
    let mut residual = c.residual.then(|| rng.vec(c.cout * oh * ow, 1.0));
    if precision == Precision::F16 {
        // The GPU sees f16-rounded activations; the reference uses the same values so that the
        // comparison measures the kernel, not the input rounding.
        input = round_f16(&input);
        residual = residual.map(|r| round_f16(&r));
    }
    let (mut expected, oh2, ow2) = conv2d(&input, &c.shape(), &weight, bias.as_deref());
    assert_eq!((oh, ow), (oh2, ow2));
    if let Some(r) = &residual {
        add_inplace(&mut expected, r);
    }
    if c.leaky {
        leaky_relu_inplace(&mut expected);
    }
    Data {
        input,
        weight,
        bias,
        residual,
        expected,
        oh,
        ow,
    }
}

/// Channel ranges `(first, count)` for chunk sizes (one range covering all when `sizes` is empty).
fn ranges(sizes: &[usize], total: usize) -> Vec<(usize, usize)> {
    if sizes.is_empty() {
        return vec![(0, total)];
    }
    assert_eq!(sizes.iter().sum::<usize>(), total);
    let mut first = 0;
    sizes
        .iter()
        .map(|&n| {
            let r = (first, n);
            first += n;
            r
        })
        .collect()
}

/// Runs a case on the GPU; returns the output as planar `[cout][oh][ow]`.
fn run_gpu(ctx: &GpuContext, pipes: &ConvPipelines, c: &Case, d: &Data) -> Vec<f32> {
    let p = pipes.precision();
    let layer = LayerWeights {
        weight_oihw: &d.weight,
        bias: d.bias.as_deref(),
        cout: c.cout,
        cin: c.cin,
        kernel: c.k,
    };
    let weights = ConvWeights::upload_for(ctx, p, c.variant, &layer).expect("upload");
    let (hw, ohw) = (c.h * c.w, d.oh * d.ow);
    let in_ranges = ranges(c.in_chunks, c.cin);
    let out_ranges = ranges(c.out_chunks, c.cout);
    let inputs: Vec<wgpu::Buffer> = in_ranges
        .iter()
        .map(|&(f, n)| {
            let blocked = to_blocked(&d.input[f * hw..(f + n) * hw], n, c.h, c.w);
            upload_blocked(ctx, "conv test input", p, &blocked)
        })
        .collect();
    let slice_out =
        |data: &[f32], f: usize, n: usize| to_blocked(&data[f * ohw..(f + n) * ohw], n, d.oh, d.ow);
    // Outputs start with garbage so that a missing write or a wrong accumulate shows up.
    let outputs: Vec<wgpu::Buffer> = out_ranges
        .iter()
        .map(|&(_, n)| {
            let junk = vec![1234.5f32; n.div_ceil(4) * 4 * ohw];
            upload_blocked(ctx, "conv test output", p, &junk)
        })
        .collect();
    let residuals: Vec<Option<wgpu::Buffer>> = out_ranges
        .iter()
        .map(|&(f, n)| {
            d.residual
                .as_ref()
                .map(|r| upload_blocked(ctx, "conv test residual", p, &slice_out(r, f, n)))
        })
        .collect();
    let mut calls = Vec::new();
    for (oi, &(of, on)) in out_ranges.iter().enumerate() {
        for (ii, &(inf, inn)) in in_ranges.iter().enumerate() {
            let last = ii + 1 == in_ranges.len();
            let args = ConvArgs {
                input: &inputs[ii],
                in_channels: (inf, inn),
                in_h: c.h,
                in_w: c.w,
                output: &outputs[oi],
                out_channels: (of, on),
                residual: if last { residuals[oi].as_ref() } else { None },
                stride: c.s,
                leaky: last && c.leaky,
                accumulate: ii > 0,
                epilogue: last,
            };
            calls.push(pipes.prepare(ctx, &weights, &args).expect("prepare"));
        }
    }
    let mut enc = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("conv test"),
        });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("conv test"),
            timestamp_writes: None,
        });
        for call in &calls {
            call.encode(&mut pass);
        }
    }
    ctx.queue.submit(Some(enc.finish()));
    let mut out = vec![0.0f32; c.cout * ohw];
    for (oi, &(of, on)) in out_ranges.iter().enumerate() {
        let blocked = read_blocked(ctx, p, &outputs[oi], on.div_ceil(4) * 4 * ohw).expect("read");
        // Padding channels of the last block must come out as zero (later layers rely on it).
        for ch in on..on.div_ceil(4) * 4 {
            for px in 0..ohw {
                let v = blocked[((ch / 4) * ohw + px) * 4 + ch % 4];
                assert_eq!(v, 0.0, "{}: padding channel {ch} pixel {px} = {v}", c.name);
            }
        }
        out[of * ohw..(of + on) * ohw].copy_from_slice(&from_blocked(&blocked, on, d.oh, d.ow));
    }
    out
}

/// Max |gpu − cpu| and max |cpu|.
fn compare(gpu: &[f32], cpu: &[f32]) -> (f32, f32, usize) {
    assert_eq!(gpu.len(), cpu.len(), "GPU and CPU results differ in length");
    let scale = cpu.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let mut worst = (0.0f32, 0usize);
    for (i, (g, c)) in gpu.iter().zip(cpu).enumerate() {
        let e = (g - c).abs();
        if e > worst.0 || e.is_nan() {
            worst = (if e.is_nan() { f32::INFINITY } else { e }, i);
        }
    }
    (worst.0, scale, worst.1)
}

fn check(ctx: &GpuContext, pipes: &ConvPipelines, c: &Case, seed: u64) {
    let p = pipes.precision();
    let d = make_data(c, seed, p);
    let t = std::time::Instant::now();
    let gpu = run_gpu(ctx, pipes, c, &d);
    let dt = t.elapsed();
    let (err, scale, at) = compare(&gpu, &d.expected);
    let (abs, rel) = match p {
        Precision::F32 => (1e-4, 1e-4),
        Precision::F16 => (1e-3, 1e-2),
    };
    let tol = abs + rel * scale;
    eprintln!(
        "{:<34} {} {:?} cin {:>3} cout {:>3} k{} s{} {:>3}x{:<3} -> {:>3}x{:<3}  max|err| {:.3e} (max|cpu| {:.3}, tol {:.1e})  {:.0} ms",
        c.name,
        c.variant.name(),
        p,
        c.cin,
        c.cout,
        c.k,
        c.s,
        c.h,
        c.w,
        d.oh,
        d.ow,
        err,
        scale,
        tol,
        dt.as_secs_f64() * 1e3
    );
    let ohw = d.oh * d.ow;
    assert!(
        err <= tol,
        "{}: max error {err} > {tol} at channel {} pixel {} (gpu {}, cpu {})",
        c.name,
        at / ohw,
        at % ohw,
        gpu[at],
        d.expected[at]
    );
}

/// The f32 parity cases.
fn cases() -> Vec<Case> {
    let mut v = vec![
        // Exactly one tile: 128 pixels, 128 output channels, one K-step (8 input channels).
        case("1x1 one tile", 8, 128, 1, 1, 8, 16),
        case("3x3 one tile (pixels, channels)", 8, 128, 3, 1, 8, 16),
        // One short of a tile in every dimension: 127 pixels, 127 output channels, 7 input channels.
        case("1x1 one short", 7, 127, 1, 1, 1, 127),
        case("3x3 one short", 7, 127, 3, 1, 1, 127),
        // Channel counts that are not multiples of 4, odd image sizes.
        case("1x1 cin5 cout20 7x13", 5, 20, 1, 1, 7, 13),
        case("3x3 cin5 cout20 7x13", 5, 20, 3, 1, 7, 13),
        case("3x3 cin6 cout7 9x33", 6, 7, 3, 1, 9, 33),
        case("3x3 cin13 cout20 9x33", 13, 20, 3, 1, 9, 33),
        case("1x1 cin13 cout7 9x33 no bias", 13, 7, 1, 1, 9, 33),
        case("3x3 cin3 cout5 (one block)", 3, 5, 3, 1, 5, 6),
        // Stride 2 (output ⌈in/2⌉, odd sizes so the last row/column has a one-sided window).
        case("1x1 s2 cin6 cout7 7x13", 6, 7, 1, 2, 7, 13),
        case("3x3 s2 cin13 cout20 9x33", 13, 20, 3, 2, 9, 33),
        case("3x3 s2 cin16 cout128 16x40", 16, 128, 3, 2, 16, 40),
        // Several tiles in M and N (the second N tile partial), more than one tap pair.
        case("3x3 cin20 cout136 12x40 multi-tile", 20, 136, 3, 1, 12, 40),
        case("1x1 cin64 cout260 9x31 multi-tile", 64, 260, 1, 1, 9, 31),
        // FIDNet's layer1.0.conv1 shape on a small image (K = 4608).
        case("3x3 512->128 8x16", 512, 128, 3, 1, 8, 16),
        case("1x1 512->128 8x20", 512, 128, 1, 1, 8, 20),
    ];
    let mut fused = case("3x3 residual+leaky+bias 128->128", 128, 128, 3, 1, 6, 29);
    fused.residual = true;
    fused.leaky = true;
    v.push(fused);
    let mut fused1 = case("1x1 s2 residual+leaky cin9 cout22", 9, 22, 1, 2, 11, 15);
    fused1.residual = true;
    fused1.leaky = true;
    v.push(fused1);
    let mut leaky = case("3x3 s2 leaky no bias cin7 cout9", 7, 9, 3, 2, 9, 9);
    leaky.bias = false;
    leaky.leaky = true;
    v.push(leaky);
    // Chunked input: a sum of one dispatch per chunk, epilogue on the last.
    let mut ci2 = case("3x3 input in 2 chunks 16+13", 29, 20, 3, 1, 7, 13);
    ci2.in_chunks = &[16, 13];
    ci2.residual = true;
    ci2.leaky = true;
    v.push(ci2);
    let mut ci3 = case("1x1 input in 3 chunks 8+4+9", 21, 36, 1, 1, 9, 33);
    ci3.in_chunks = &[8, 4, 9];
    ci3.leaky = true;
    v.push(ci3);
    let mut ci3s = case("3x3 s2 input in 3 chunks 4+8+5", 17, 12, 3, 2, 9, 17);
    ci3s.in_chunks = &[4, 8, 5];
    v.push(ci3s);
    // Chunked output: two dispatches writing channel ranges into two buffers.
    let mut co2 = case("3x3 output in 2 chunks 8+13", 10, 21, 3, 1, 7, 13);
    co2.out_chunks = &[8, 13];
    co2.residual = true;
    co2.leaky = true;
    v.push(co2);
    let mut co_ci = case("1x1 in 2 chunks, out 2 chunks", 24, 140, 1, 1, 5, 27);
    co_ci.in_chunks = &[12, 12];
    co_ci.out_chunks = &[132, 8];
    co_ci.leaky = true;
    v.push(co_ci);
    v
}

fn conv_parity_f32(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let pipes = ConvPipelines::new(ctx, Precision::F32).expect("pipelines");
    for (i, c) in cases().iter().enumerate() {
        check(ctx, &pipes, c, 1000 + i as u64);
    }
}

/// The 128-pixel × 64-channel specialisation of `conv.wgsl` on every f32 case.
fn conv_parity_direct64(ctx: &GpuContext) {
    every_case(ctx, Precision::F32, ConvVariant::Direct64, 5000, cases);
}

/// [`conv_parity_direct64`] with f16 activations (every fourth case).
fn conv_parity_direct64_f16(ctx: &GpuContext) {
    every_case(ctx, Precision::F16, ConvVariant::Direct64, 5000, cases);
}

/// Cases around the 128-pixel × 32-channel tile of `Direct32`: exactly one tile, one short and one
/// past it in channels (a second, 1-channel tile) and pixels, the 20-class classifier, stride 2 and a
/// chunked input.
fn direct32_cases() -> Vec<Case> {
    let mut v = vec![
        case("1x1 one 128x32 tile", 8, 32, 1, 1, 8, 16),
        case("3x3 one 128x32 tile", 8, 32, 3, 1, 8, 16),
        case("1x1 cout31 127 px", 7, 31, 1, 1, 1, 127),
        case("3x3 cout33 129 px", 9, 33, 3, 1, 3, 43),
        case("1x1 classifier 128->20 5x61", 128, 20, 1, 1, 5, 61),
        case("3x3 s2 cin13 cout36 9x33", 13, 36, 3, 2, 9, 33),
        case("1x1 cin8 cout64 6x50", 8, 64, 1, 1, 6, 50),
    ];
    let mut ci2 = case(
        "1x1 classifier input in 2 chunks 64+60",
        124,
        20,
        1,
        1,
        4,
        37,
    );
    ci2.in_chunks = &[64, 60];
    ci2.leaky = true;
    v.push(ci2);
    v
}

/// The 128-pixel × 32-channel, 128-invocation specialisation of `conv.wgsl` on its own cases and
/// every f32 case (channels past 32 make several channel tiles).
fn conv_parity_direct32(ctx: &GpuContext) {
    every_case(
        ctx,
        Precision::F32,
        ConvVariant::Direct32,
        6000,
        direct32_and_all,
    );
}

/// [`conv_parity_direct32`] with f16 activations (every fourth case).
fn conv_parity_direct32_f16(ctx: &GpuContext) {
    every_case(
        ctx,
        Precision::F16,
        ConvVariant::Direct32,
        6000,
        direct32_and_all,
    );
}

/// The 128×32 tile's cases, then every case.
fn direct32_and_all() -> Vec<Case> {
    direct32_cases().into_iter().chain(cases()).collect()
}

/// The 128 × 128 tile with a 16×8 register tile and 128 invocations on every f32 case (one tile,
/// one short, several in M and N, chunks).
fn conv_parity_direct16x8(ctx: &GpuContext) {
    every_case(ctx, Precision::F32, ConvVariant::Direct16x8, 7000, cases);
}

/// [`conv_parity_direct16x8`] with f16 activations (every fourth case).
fn conv_parity_direct16x8_f16(ctx: &GpuContext) {
    every_case(ctx, Precision::F16, ConvVariant::Direct16x8, 7000, cases);
}

/// The one-subgroup-per-workgroup kernel on the 128×32 tile's cases (narrow layers, one channel
/// tile short) and every f32 case (several pixel and channel tiles, chunks, strides, the epilogue);
/// gated on a fixed subgroup size ([`needs_fixed_subgroup`]).
fn conv_parity_subgroup(ctx: &GpuContext) {
    every_case(
        ctx,
        Precision::F32,
        ConvVariant::Subgroup,
        8000,
        direct32_and_all,
    );
}

/// [`conv_parity_subgroup`] with f16 activations (every fourth case).
fn conv_parity_subgroup_f16(ctx: &GpuContext) {
    every_case(
        ctx,
        Precision::F16,
        ConvVariant::Subgroup,
        8000,
        direct32_and_all,
    );
}

/// The subgroup kernels' gate: a subgroup size fixed to one they are built for (8-64).
fn needs_fixed_subgroup(ctx: &GpuContext) -> Result<(), String> {
    match ConvVariant::Subgroup.available_on(ctx, Precision::F32) {
        true => Ok(()),
        false => {
            let sizes = ctx
                .adapter_info
                .as_ref()
                .map_or((0, 0), |i| (i.subgroup_min_size, i.subgroup_max_size));
            Err(format!(
                "{} has no fixed subgroup size of 8-64 (SUBGROUP: {}, sizes {}-{})",
                ctx.describe(),
                ctx.features.contains(wgpu::Features::SUBGROUP),
                sizes.0,
                sizes.1
            ))
        }
    }
}

/// Both gates: SHADER_F16 and a fixed subgroup size.
fn needs_f16_and_fixed_subgroup(ctx: &GpuContext) -> Result<(), String> {
    common::needs_f16(ctx)?;
    needs_fixed_subgroup(ctx)
}

/// The subgroup kernels run only where the subgroup size is fixed and one they are built for (the
/// workgroup must be exactly one subgroup).
fn subgroup_size_rule() {
    use fidnet::gpu::conv::fixed_subgroup_of;
    let sg = wgpu::Features::SUBGROUP;
    assert_eq!(fixed_subgroup_of(sg, (8, 8)), Some(8));
    assert_eq!(fixed_subgroup_of(sg, (32, 32)), Some(32));
    assert_eq!(fixed_subgroup_of(sg, (64, 64)), Some(64));
    assert_eq!(fixed_subgroup_of(sg, (32, 64)), None, "varies per pipeline");
    assert_eq!(fixed_subgroup_of(sg, (4, 4)), None, "not built for 4");
    assert_eq!(fixed_subgroup_of(sg, (128, 128)), None, "not built for 128");
    assert_eq!(fixed_subgroup_of(wgpu::Features::empty(), (32, 32)), None);
}

/// `variant` with `p` activations against the CPU reference on every case in f32 and on every
/// fourth in f16, case i seeded with `seed0 + i` (f16 tests are gated on SHADER_F16; a variant
/// that does not run `p` is a failure, not a pass).
fn every_case(
    ctx: &GpuContext,
    p: Precision,
    variant: ConvVariant,
    seed0: u64,
    cases: impl Fn() -> Vec<Case>,
) {
    let _lock = common::gpu_lock();
    assert!(
        variant.available_on(ctx, p),
        "{variant:?} does not run {p:?} on {}",
        ctx.describe()
    );
    let pipes = ConvPipelines::new(ctx, p).expect("pipelines");
    let step = if p == Precision::F16 { 4 } else { 1 };
    let mut checked = 0;
    for (i, mut c) in cases().into_iter().enumerate().step_by(step) {
        c.variant = variant;
        check(ctx, &pipes, &c, seed0 + i as u64);
        checked += 1;
    }
    assert!(checked > 0, "no case");
}

/// The module without wgpu's runtime checks must compute exactly what the checked one does.
fn conv_checked_matches_unchecked(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let fast = ConvPipelines::new(ctx, Precision::F32).expect("pipelines");
    let checked = ConvPipelines::new_checked(ctx, Precision::F32).expect("checked pipelines");
    let mut narrow = case("3x3 cin13 cout20 9x33 128x32 tile", 13, 20, 3, 1, 9, 33);
    narrow.variant = ConvVariant::Direct32;
    let mut tall = case(
        "3x3 cin13 cout140 9x33 16x8 register tile",
        13,
        140,
        3,
        1,
        9,
        33,
    );
    tall.variant = ConvVariant::Direct16x8;
    for c in [
        case("3x3 cin13 cout20 9x33", 13, 20, 3, 1, 9, 33),
        case("1x1 s2 cin6 cout7 7x13", 6, 7, 1, 2, 7, 13),
        narrow,
        tall,
    ] {
        let d = make_data(&c, 7, Precision::F32);
        let a = run_gpu(ctx, &fast, &c, &d);
        let b = run_gpu(ctx, &checked, &c, &d);
        assert!(a == b, "{}: checked and unchecked modules differ", c.name);
        check(ctx, &checked, &c, 7);
    }
}

/// Grids past `max_compute_workgroups_per_dimension` fold the pixel tiles into y × z; a context whose
/// limit is lowered to 3 exercises that path (4 pixel tiles → grid y 3, z 2, two idle workgroups).
fn conv_folded_grid(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let mut small = ctx.clone();
    small.limits.max_compute_workgroups_per_dimension = 3;
    let pipes = ConvPipelines::new(&small, Precision::F32).expect("pipelines");
    let mut c = case("3x3 folded grid 12x40", 20, 136, 3, 1, 12, 40);
    c.residual = true;
    c.leaky = true;
    check(&small, &pipes, &c, 99);
}

/// A few cases with f16 activations (gated on SHADER_F16).
fn conv_parity_f16(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let pipes = ConvPipelines::new(ctx, Precision::F16).expect("f16 pipelines");
    let all = cases();
    let pick = [
        "3x3 one short",
        "3x3 cin13 cout20 9x33",
        "3x3 s2 cin13 cout20 9x33",
        "1x1 s2 residual+leaky cin9 cout22",
        "3x3 512->128 8x16",
        "3x3 input in 2 chunks 16+13",
        "3x3 output in 2 chunks 8+13",
    ];
    for (i, name) in pick.iter().enumerate() {
        let c = all.iter().find(|c| c.name == *name).expect("case");
        check(ctx, &pipes, c, 2000 + i as u64);
    }
}

/// The Winograd cases: every 3×3 stride-1 case of [`cases`] (tile edges: odd sizes, one-row images,
/// channel counts that are not multiples of 4, several workgroups in M and N, chunked input and output,
/// the fused epilogue) with the F(2×2, 3×3) kernel, plus shapes around its 32-tile × 32-channel
/// workgroup, for `variant`.
fn winograd_cases(variant: ConvVariant) -> Vec<Case> {
    let mut v: Vec<Case> = cases()
        .into_iter()
        .filter(|c| c.k == 3 && c.s == 1)
        .collect();
    v.extend([
        // Exactly one workgroup: 8×16 pixels = 4×8 = 32 tiles, 32 channels.
        case("3x3 one wino workgroup 8x16", 8, 32, 3, 1, 8, 16),
        case("3x3 wino 2x2 image", 4, 4, 3, 1, 2, 2),
        case("3x3 wino 1x1 image", 5, 9, 3, 1, 1, 1),
        case("3x3 wino 3x65 odd", 12, 33, 3, 1, 3, 65),
    ]);
    for c in &mut v {
        c.variant = variant;
    }
    v
}

/// The Winograd variants (F(2×2, 3×3) with workgroup memory, and register-resident).
const WINOGRAD: [ConvVariant; 2] = [ConvVariant::Winograd2, ConvVariant::Winograd2Reg];

/// A Winograd variant's CPU twin: the same transforms and rounding points, before the epilogue.
type Twin = fn(&Data, &Case) -> Vec<f32>;

/// The F(2×2) twin, `conv3x3_winograd_f2`.
fn f2_twin(d: &Data, c: &Case) -> Vec<f32> {
    let b = d.bias.as_deref();
    conv3x3_winograd_f2(&d.input, &c.shape(), &d.weight, b)
}

/// The F(4×4) twin, [`conv3x3_winograd_f4`].
fn f4_twin(d: &Data, c: &Case) -> Vec<f32> {
    conv3x3_winograd_f4(&d.input, &c.shape(), &d.weight, d.bias.as_deref())
}

/// The GPU Winograd against its CPU twin (with the residual and LeakyReLU the case asks for):
/// max |gpu − twin| and max |twin|.
fn twin_error(
    ctx: &GpuContext,
    pipes: &ConvPipelines,
    c: &Case,
    seed: u64,
    twin: Twin,
) -> (f32, f32) {
    let d = make_data(c, seed, pipes.precision());
    let gpu = run_gpu(ctx, pipes, c, &d);
    let mut twin = twin(&d, c);
    if let Some(r) = &d.residual {
        add_inplace(&mut twin, r);
    }
    if c.leaky {
        leaky_relu_inplace(&mut twin);
    }
    let (err, scale, _) = compare(&gpu, &twin);
    (err, scale)
}

/// Every case against the reference convolution (`check`) and against `twin` (f32 pipelines).
fn parity_with_twin(ctx: &GpuContext, cases: &[Case], seed0: u64, twin: Twin) {
    let _lock = common::gpu_lock();
    let pipes = ConvPipelines::new(ctx, Precision::F32).expect("pipelines");
    for (i, c) in cases.iter().enumerate() {
        check(ctx, &pipes, c, seed0 + i as u64);
        let (err, scale) = twin_error(ctx, &pipes, c, seed0 + i as u64, twin);
        eprintln!(
            "{:<34} vs CPU twin: max|err| {err:.3e} (max|twin| {scale:.3})",
            c.name
        );
        assert!(
            err <= 1e-5 + 1e-5 * scale,
            "{}: {err} from the twin",
            c.name
        );
    }
}

fn winograd_parity_f32(ctx: &GpuContext) {
    let cases: Vec<Case> = WINOGRAD.into_iter().flat_map(winograd_cases).collect();
    parity_with_twin(ctx, &cases, 3000, f2_twin);
}

fn winograd_checked_matches_unchecked(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let fast = ConvPipelines::new(ctx, Precision::F32).expect("pipelines");
    let checked = ConvPipelines::new_checked(ctx, Precision::F32).expect("checked pipelines");
    for variant in WINOGRAD.into_iter().chain([ConvVariant::WinogradF4Gemm]) {
        let mut c = case("3x3 wino cin13 cout20 9x33", 13, 20, 3, 1, 9, 33);
        c.variant = variant;
        let d = make_data(&c, 8, Precision::F32);
        assert!(run_gpu(ctx, &fast, &c, &d) == run_gpu(ctx, &checked, &c, &d));
    }
}

/// [`winograd_checked_matches_unchecked`] for the f16-arithmetic Winograd (gated on SHADER_F16).
fn winograd_f16_checked_matches_unchecked(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let fast = ConvPipelines::new(ctx, Precision::F16).expect("f16 pipelines");
    let checked = ConvPipelines::new_checked(ctx, Precision::F16).expect("checked f16 pipelines");
    let mut c = case("3x3 wino f16 cin13 cout20 9x33", 13, 20, 3, 1, 9, 33);
    c.variant = ConvVariant::Winograd2F16;
    let d = make_data(&c, 8, Precision::F16);
    assert!(run_gpu(ctx, &fast, &c, &d) == run_gpu(ctx, &checked, &c, &d));
}

/// The Winograd variants with f16 activations and f16 arithmetic (gated on SHADER_F16).
fn winograd_parity_f16(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let pipes = ConvPipelines::new(ctx, Precision::F16).expect("f16 pipelines");
    let all = WINOGRAD.into_iter().flat_map(winograd_cases);
    for (i, c) in all.enumerate().step_by(3) {
        check(ctx, &pipes, &c, 4000 + i as u64);
    }
    // f16 arithmetic: every Winograd case, against the reference and the CPU twin.
    for (i, c) in winograd_cases(ConvVariant::Winograd2F16).iter().enumerate() {
        check(ctx, &pipes, c, 4500 + i as u64);
        let (err, scale) = twin_error(ctx, &pipes, c, 4500 + i as u64, f2_twin);
        eprintln!(
            "{:<34} f16 arithmetic vs CPU twin: max|err| {err:.3e} (max|twin| {scale:.3})",
            c.name
        );
        assert!(
            err <= 1e-3 + 1e-2 * scale,
            "{}: {err} from the twin",
            c.name
        );
    }
}

/// Cases around the F(4×4) tiling: every Winograd case (the 3×3 stride-1 cases: odd sizes, one-row
/// images, channel counts that are not multiples of 4, chunked input and output, the fused epilogue),
/// plus one exact tile, sizes one past and one short of a multiple of 4, and more than one 128-tile
/// GEMM workgroup in M (150 tiles) and N (136 channels).
fn winograd4_cases() -> Vec<Case> {
    let mut v = winograd_cases(ConvVariant::WinogradF4Gemm);
    let mut fused = case("3x3 f4 150 tiles 19x117 res+leaky", 20, 136, 3, 1, 19, 117);
    fused.residual = true;
    fused.leaky = true;
    v.extend([
        case("3x3 f4 one tile 4x4", 8, 8, 3, 1, 4, 4),
        case("3x3 f4 5x5 (one past)", 6, 12, 3, 1, 5, 5),
        case("3x3 f4 7x11 (one short)", 9, 5, 3, 1, 7, 11),
        fused,
    ]);
    for c in &mut v {
        c.variant = ConvVariant::WinogradF4Gemm;
    }
    v
}

/// `winograd-f4-gemm` against the reference convolution and against its CPU twin on every F(4×4)
/// case in f32.
fn winograd4_parity(ctx: &GpuContext) {
    parity_with_twin(ctx, &winograd4_cases(), 8000, f4_twin);
}

/// `winograd-f4-gemm` against the reference on every other case with f16 activations (gated on
/// SHADER_F16).
fn winograd4_parity_f16(ctx: &GpuContext) {
    f16_checks(ctx, &winograd4_cases(), 8200);
}

/// Every other case with f16 activations (V and M stay f32) against the reference within the f16
/// tolerance.
fn f16_checks(ctx: &GpuContext, cases: &[Case], seed0: u64) {
    let _lock = common::gpu_lock();
    let pipes = ConvPipelines::new(ctx, Precision::F16).expect("f16 pipelines");
    for (i, c) in cases.iter().enumerate().step_by(2) {
        check(ctx, &pipes, c, seed0 + i as u64);
    }
}

/// `winograd-f4-subgroup` (the same transforms, the GEMMs on `conv_subgroup.wgsl`) on every F(4×4)
/// case in f32 (gated on a fixed subgroup size).
fn winograd4_subgroup_parity(ctx: &GpuContext) {
    assert!(ConvVariant::WinogradF4Subgroup.available_on(ctx, Precision::F32));
    parity_with_twin(ctx, &winograd4_subgroup_cases(), 8500, f4_twin);
}

/// [`winograd4_subgroup_parity`]'s cases, every other one with f16 activations (gated on both).
fn winograd4_subgroup_parity_f16(ctx: &GpuContext) {
    assert!(ConvVariant::WinogradF4Subgroup.available_on(ctx, Precision::F16));
    f16_checks(ctx, &winograd4_subgroup_cases(), 8700);
}

/// The F(4×4) cases with the subgroup GEMMs.
fn winograd4_subgroup_cases() -> Vec<Case> {
    let mut cases = winograd4_cases();
    for c in &mut cases {
        c.variant = ConvVariant::WinogradF4Subgroup;
    }
    cases
}

/// A storage-binding limit lowered to 60000 bytes leaves the F(4×4) scratch room for 16 tiles of 6
/// channel blocks: the 30 tiles of a 12×40 image then run in two slabs (the second partly past the
/// image), with the input in two chunks and the fused epilogue on the last.
fn winograd4_slabs(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let mut small = ctx.clone();
    small.limits.max_storage_buffer_binding_size = 60000;
    let pipes = ConvPipelines::new(&small, Precision::F32).expect("pipelines");
    let mut c = case("3x3 f4 two slabs 12x40", 20, 24, 3, 1, 12, 40);
    c.variant = ConvVariant::WinogradF4Gemm;
    c.residual = true;
    c.leaky = true;
    check(&small, &pipes, &c, 97);
    c.in_chunks = &[12, 8];
    check(&small, &pipes, &c, 98);
}

/// A 3×3 stride-1 convolution.
fn square3(cin: usize, cout: usize, in_h: usize, in_w: usize) -> ConvShape {
    ConvShape {
        cin,
        cout,
        kernel: 3,
        stride: 1,
        in_h,
        in_w,
    }
}

/// The F(4×4) CPU twin against the reference direct convolution (no device needed).
fn winograd4_twin_matches_reference() {
    let mut rng = Rng::new(78);
    for (cin, cout, h, w) in [(3, 5, 1, 1), (6, 7, 5, 9), (13, 20, 8, 16), (64, 8, 3, 7)] {
        let x = rng.vec(cin * h * w, 1.0);
        let wt = rng.vec(cout * cin * 9, 1.0 / ((cin * 9) as f32).sqrt());
        let b = rng.vec(cout, 0.5);
        let shape = square3(cin, cout, h, w);
        let (direct, _, _) = conv2d(&x, &shape, &wt, Some(&b));
        let twin = conv3x3_winograd_f4(&x, &shape, &wt, Some(&b));
        let (err, scale, _) = compare(&twin, &direct);
        eprintln!("f4 twin {cin}->{cout} {h}x{w}: max|err| {err:.3e} (max|ref| {scale:.3})");
        assert!(err <= 1e-5 + 1e-5 * scale);
    }
}

/// The CPU twin itself against the reference direct convolution (no device needed).
fn winograd_twin_matches_reference() {
    let mut rng = Rng::new(77);
    for (cin, cout, h, w) in [(3, 5, 1, 1), (6, 7, 5, 9), (13, 20, 8, 16), (64, 8, 3, 7)] {
        let x = rng.vec(cin * h * w, 1.0);
        let wt = rng.vec(cout * cin * 9, 1.0 / ((cin * 9) as f32).sqrt());
        let b = rng.vec(cout, 0.5);
        let shape = square3(cin, cout, h, w);
        let (direct, _, _) = conv2d(&x, &shape, &wt, Some(&b));
        let twin = conv3x3_winograd_f2(&x, &shape, &wt, Some(&b));
        let (err, scale, _) = compare(&twin, &direct);
        eprintln!("twin {cin}->{cout} {h}x{w}: max|err| {err:.3e} (max|ref| {scale:.3})");
        assert!(err <= 1e-5 + 1e-5 * scale);
    }
}

fn conv_rejects_bad_args(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let pipes = ConvPipelines::new(ctx, Precision::F32).expect("pipelines");
    let w = ConvWeights::upload(ctx, Precision::F32, &[0.0; 8 * 8 * 9], None, 8, 8, 3).unwrap();
    let input = ctx.storage_buffer("in", 16 * 2 * 2 * 10, wgpu::BufferUsages::empty());
    let out = ctx.storage_buffer("out", 16 * 2 * 2 * 10, wgpu::BufferUsages::empty());
    let ok = ConvArgs {
        input: &input,
        in_channels: (0, 8),
        in_h: 2,
        in_w: 10,
        output: &out,
        out_channels: (0, 8),
        residual: None,
        stride: 1,
        leaky: false,
        accumulate: false,
        epilogue: true,
    };
    let rejected = |a: ConvArgs| pipes.prepare(ctx, &w, &a).is_err();
    assert!(!rejected(ok));
    assert!(
        rejected(ConvArgs {
            output: &input,
            ..ok
        }),
        "output = input"
    );
    assert!(
        rejected(ConvArgs {
            residual: Some(&out),
            ..ok
        }),
        "output = residual"
    );
    assert!(rejected(ConvArgs { stride: 3, ..ok }), "stride 3");
    assert!(
        rejected(ConvArgs {
            in_channels: (2, 6),
            ..ok
        }),
        "unaligned chunk"
    );
    assert!(
        rejected(ConvArgs {
            in_channels: (0, 9),
            ..ok
        }),
        "too many channels"
    );
    assert!(
        rejected(ConvArgs {
            out_channels: (2, 4),
            ..ok
        }),
        "unaligned output"
    );
    assert!(
        rejected(ConvArgs { in_h: 3, ..ok }),
        "input buffer too small"
    );
    let no_epilogue = ConvArgs {
        leaky: true,
        epilogue: false,
        ..ok
    };
    assert!(rejected(no_epilogue), "leaky without epilogue");
    assert!(ConvWeights::upload(ctx, Precision::F32, &[0.0; 10], None, 8, 8, 3).is_err());
    assert!(ConvWeights::upload(ctx, Precision::F32, &[0.0; 8 * 8 * 25], None, 8, 8, 5).is_err());
    // The F(4×4) Winograd: 3×3 stride 1 only.
    let f4 = ConvVariant::WinogradF4Gemm;
    let layer = |kernel: usize| LayerWeights {
        weight_oihw: &[0.0; 8 * 8 * 9][..8 * 8 * kernel * kernel],
        bias: None,
        cout: 8,
        cin: 8,
        kernel,
    };
    let w4 = ConvWeights::upload_for(ctx, Precision::F32, f4, &layer(3)).unwrap();
    let call = pipes
        .prepare(ctx, &w4, &ok)
        .expect("F(4x4) on a 3x3 stride-1 call");
    // One slab of 3 tiles: the input transform, one GEMM per position of the 6×6 tile, the output
    // transform; the 2×10 image of 8→8 channels stays 2×10 (stride 1, padding 1), 2·20·8·(8·9) FLOPs.
    let kernels = call.kernels();
    assert_eq!(kernels.len(), 1 + 36 + 1, "{kernels:?}");
    let (input, output) = (
        winograd4::input_kernel(Precision::F32),
        winograd4::output_kernel(Precision::F32),
    );
    assert_eq!(kernels[0], input);
    assert_eq!(kernels[37], output);
    assert!(
        kernels[1..37]
            .iter()
            .all(|k| *k == kernels[1] && *k != input && *k != output),
        "{kernels:?}"
    );
    assert_eq!(call.out_size(), (2, 10));
    assert_eq!(call.flops(), 2 * 20 * 8 * 72);
    assert!(pipes
        .prepare(ctx, &w4, &ConvArgs { stride: 2, ..ok })
        .is_err());
    assert!(ConvWeights::upload_for(ctx, Precision::F32, f4, &layer(1)).is_err());
}

/// lavapipe throughput of FIDNet's dominant layer shape (128→128 3×3) on a 64×512 image.
/// `cargo test --release --test gpu_conv -- --ignored --nocapture conv_throughput`
fn conv_throughput(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let (cin, cout, h, w) = (128, 128, 64, 512);
    for (p, checked) in [
        (Precision::F32, false),
        (Precision::F32, true),
        (Precision::F16, false),
    ] {
        if p == Precision::F16 && !ctx.features.contains(wgpu::Features::SHADER_F16) {
            continue;
        }
        let pipes = if checked {
            ConvPipelines::new_checked(ctx, p).unwrap()
        } else {
            ConvPipelines::new(ctx, p).unwrap()
        };
        let mut rng = Rng::new(5);
        let weights = ConvWeights::upload(
            ctx,
            p,
            &rng.vec(cout * cin * 9, 0.03),
            Some(&rng.vec(cout, 0.1)),
            cout,
            cin,
            3,
        )
        .unwrap();
        let input = upload_blocked(
            ctx,
            "in",
            p,
            &to_blocked(&rng.vec(cin * h * w, 1.0), cin, h, w),
        );
        let output = ctx.storage_buffer(
            "out",
            fidnet::gpu::conv::activation_bytes(p, cout, h, w),
            wgpu::BufferUsages::empty(),
        );
        let call = pipes
            .prepare(
                ctx,
                &weights,
                &ConvArgs {
                    input: &input,
                    in_channels: (0, cin),
                    in_h: h,
                    in_w: w,
                    output: &output,
                    out_channels: (0, cout),
                    residual: None,
                    stride: 1,
                    leaky: true,
                    accumulate: false,
                    epilogue: true,
                },
            )
            .unwrap();
        let run = |reps: usize| {
            let t = std::time::Instant::now();
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                for _ in 0..reps {
                    call.encode(&mut pass);
                }
            }
            ctx.queue.submit(Some(enc.finish()));
            ctx.device
                .poll(wgpu::PollType::wait_indefinitely())
                .unwrap();
            t.elapsed().as_secs_f64()
        };
        run(1);
        let reps = 2;
        let secs = run(reps) / reps as f64;
        eprintln!(
            "conv 3x3 {cin}->{cout} {h}x{w} {p:?}{}: {:.1} ms, {:.2} GFLOP/s on {}",
            if checked { " (runtime checks on)" } else { "" },
            secs * 1e3,
            call.flops() as f64 / secs / 1e9,
            ctx.describe()
        );
    }
}

/// Offline: every specialisation of every tile and both precisions parses, validates with the capabilities it claims
/// (none for f32, FLOAT16 for f16), survives override processing and SPIR-V generation, and stays
/// within WebGPU's default limits. No device needed.
fn conv_wgsl_validates() {
    use naga::valid::Capabilities;
    for (p, caps) in [
        (Precision::F32, Capabilities::empty()),
        (Precision::F16, Capabilities::SHADER_FLOAT16),
    ] {
        for tile in DirectTile::ALL {
            validate_tile(p, caps, tile);
        }
    }
}

/// [`conv_wgsl_validates`] for one precision and tile.
fn validate_tile(p: Precision, caps: naga::valid::Capabilities, tile: DirectTile) {
    use naga::valid::{ValidationFlags, Validator};
    let kernel = |size: usize, stride: usize| {
        fidnet::gpu::conv::algo::direct::kernel(tile, p, false, size, stride)
    };
    let src = kernel(1, 1).source();
    let module = naga::front::wgsl::parse_str(&src)
        .unwrap_or_else(|e| panic!("{p:?} {tile:?}: {}", e.emit_to_string(&src)));
    let info = Validator::new(ValidationFlags::all(), caps)
        .validate(&module)
        .unwrap_or_else(|e| panic!("{p:?} {tile:?}: {}", e.emit_to_string(&src)));
    for (k, s) in [(1, 1), (1, 2), (3, 1), (3, 2)] {
        let mut constants = naga::back::PipelineConstants::default();
        for (name, v) in kernel(k, s).constants() {
            constants.insert(name.to_string(), v);
        }
        let (m, i) = naga::back::pipeline_constants::process_overrides(
            &module,
            &info,
            Some((naga::ShaderStage::Compute, "main")),
            &constants,
        )
        .unwrap_or_else(|e| panic!("{p:?} k{k} s{s}: overrides: {e:?}"));
        naga::back::spv::write_vec(&m, &i, &naga::back::spv::Options::default(), None)
            .unwrap_or_else(|e| panic!("{p:?} k{k} s{s}: spv: {e:?}"));
        let ep = &m.entry_points[0];
        let invocations: u32 = ep.workgroup_size.iter().product();
        assert!(invocations <= 256, "{invocations} invocations");
        assert_eq!(invocations, tile.invocations(), "{p:?} {tile:?}");
        let mut wg_bytes = 0;
        let mut storage = 0;
        for (_, g) in m.global_variables.iter() {
            match g.space {
                naga::AddressSpace::WorkGroup => wg_bytes += m.types[g.ty].inner.size(m.to_ctx()),
                naga::AddressSpace::Storage { .. } => storage += 1,
                _ => {}
            }
        }
        assert!(wg_bytes <= 16384, "{wg_bytes} bytes of workgroup memory");
        assert!(storage <= 8, "{storage} storage buffers");
    }
}

test_main!(
    cpu: [
        conv_wgsl_validates,
        subgroup_size_rule,
        winograd_twin_matches_reference,
        winograd4_twin_matches_reference,
    ],
    gpu: [
        conv_parity_direct64,
        conv_parity_direct32,
        conv_parity_direct16x8,
        winograd_parity_f32,
        winograd_checked_matches_unchecked,
        winograd4_parity,
        winograd4_slabs,
        conv_parity_f32,
        conv_checked_matches_unchecked,
        conv_folded_grid,
        conv_rejects_bad_args,
    ],
    gpu_if: [
        conv_parity_direct64_f16 if common::needs_f16,
        conv_parity_direct32_f16 if common::needs_f16,
        conv_parity_direct16x8_f16 if common::needs_f16,
        conv_parity_subgroup if needs_fixed_subgroup,
        conv_parity_subgroup_f16 if needs_f16_and_fixed_subgroup,
        winograd_f16_checked_matches_unchecked if common::needs_f16,
        winograd_parity_f16 if common::needs_f16,
        winograd4_parity_f16 if common::needs_f16,
        winograd4_subgroup_parity if needs_fixed_subgroup,
        winograd4_subgroup_parity_f16 if needs_f16_and_fixed_subgroup,
        conv_parity_f16 if common::needs_f16,
    ],
    ignored_gpu: [
        conv_throughput,
    ],
);
