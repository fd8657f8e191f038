//! The cooperative-matrix conv (`shaders/conv_coop.wgsl`, `fidnet::gpu::conv::algo::coop`): naga validation of
//! every specialisation with exactly the capabilities it needs (and rejection when broken), the
//! availability rules, the self-check and its fallback (a fault injected into the candidate must
//! disable it with one warning naming the adapter and driver), the plain-WGSL twin of the kernel
//! against the CPU reference on any device with subgroups and f16 (lavapipe), and the real kernel
//! against the CPU reference where the adapter has cooperative matrices (reported as ignored, with
//! the reason, elsewhere).

mod common;

use fidnet::cpu::conv::{add_inplace, conv2d, conv_out_size, leaky_relu_inplace};
use fidnet::gpu::conv::algo::coop::{
    availability, availability_of, select, select_with, Config, ConvCoop, Selected,
    SelfCheckOptions,
};
use fidnet::gpu::conv::{
    from_blocked, read_blocked, to_blocked, upload_blocked, ConvArgs, ConvKernel, ConvShape,
    ConvWeights, Precision,
};
use fidnet::gpu::shader::kernels::Kernel;
use fidnet::gpu::GpuContext;
use naga::valid::{Capabilities, ValidationFlags, Validator};

const COOP_CAPS: Capabilities = Capabilities::COOPERATIVE_MATRIX
    .union(Capabilities::SUBGROUP)
    .union(Capabilities::SHADER_FLOAT16);

fn validate(src: &str, caps: Capabilities) -> Result<naga::valid::ModuleInfo, String> {
    let module = naga::front::wgsl::parse_str(src).map_err(|e| e.emit_to_string(src))?;
    Validator::new(ValidationFlags::all(), caps)
        .validate(&module)
        .map_err(|e| e.emit_to_string(src))
}

fn coop_kernels() -> Vec<Kernel> {
    Kernel::all()
        .into_iter()
        .filter(|k| {
            // The tensor-core kernels (their emulated twin's family is `conv_coop emulated`).
            matches!(k, Kernel::Conv(c) if c.family.key() == "conv_coop")
        })
        .collect()
}

/// Every cooperative-matrix specialisation parses, validates with COOPERATIVE_MATRIX + SUBGROUP +
/// SHADER_FLOAT16, survives override processing and SPIR-V generation; the validation is not a
/// no-op: without the capability, with a B fragment declared as A, or with an f32 fragment stored
/// to f16 memory, naga rejects the shader.
fn coop_wgsl_validates() {
    let kernels = coop_kernels();
    assert_eq!(
        kernels.len(),
        16,
        "2 precisions × 4 shapes × 2 subgroup sizes"
    );
    for k in &kernels {
        let src = k.source();
        assert!(src.contains("enable wgpu_cooperative_matrix;"), "{k:?}");
        let module = naga::front::wgsl::parse_str(&src).unwrap();
        let info = validate(&src, COOP_CAPS).unwrap_or_else(|e| panic!("{k:?}: {e}"));
        let mut pc = naga::back::PipelineConstants::default();
        for (n, v) in k.constants() {
            pc.insert(n.to_string(), v);
        }
        let (m, i) = naga::back::pipeline_constants::process_overrides(&module, &info, None, &pc)
            .unwrap_or_else(|e| panic!("{k:?}: overrides: {e}"));
        let spv = naga::back::spv::write_vec(&m, &i, &naga::back::spv::Options::default(), None)
            .unwrap_or_else(|e| panic!("{k:?}: SPIR-V: {e}"));
        eprintln!("naga ok: {k:?} ({} SPIR-V words)", spv.len());
    }
    let src = kernels[0].source();
    let no_cap = validate(&src, Capabilities::SUBGROUP | Capabilities::SHADER_FLOAT16);
    assert!(no_cap.is_err(), "validated without COOPERATIVE_MATRIX");
    let roles = src.replace(
        "alias FragB = coop_mat16x16<f16, B>;",
        "alias FragB = coop_mat16x16<f16, A>;",
    );
    assert_ne!(roles, src);
    assert!(
        validate(&roles, COOP_CAPS).is_err(),
        "a B fragment declared as A validated"
    );
    let store = src.replace(
        "coopStoreT(c, &Cs[off], 16u);",
        "coopStoreT(c, &As[off], 16u);",
    );
    assert_ne!(store, src);
    assert!(
        validate(&store, COOP_CAPS).is_err(),
        "an f32 fragment stored to f16 memory validated"
    );
    eprintln!("naga rejects the kernel without COOPERATIVE_MATRIX, with a B fragment declared as A and with an f32 fragment stored to f16 memory");
}

fn props(m: u32, ab: wgpu::CooperativeScalarType) -> wgpu::CooperativeMatrixProperties {
    wgpu::CooperativeMatrixProperties {
        m_size: m,
        n_size: m,
        k_size: m,
        ab_type: ab,
        cr_type: wgpu::CooperativeScalarType::F32,
        saturating_accumulation: false,
    }
}

/// The kernel is offered exactly where the device has the features, a 16×16×16 f16·f16+f32
/// configuration and a fixed subgroup size of 32 or 64.
fn coop_availability_rules() {
    use wgpu::CooperativeScalarType::{F16, F32};
    let all = wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX
        | wgpu::Features::SHADER_F16
        | wgpu::Features::SUBGROUP;
    let nvidia = [props(16, F16), props(8, F32)];
    assert_eq!(
        availability_of(all, (32, 32), &nvidia),
        Ok(Config { subgroup: 32 })
    );
    assert_eq!(
        availability_of(all, (64, 64), &nvidia),
        Ok(Config { subgroup: 64 })
    );
    let varying = availability_of(all, (32, 64), &nvidia).unwrap_err();
    assert!(varying.contains("subgroup size 32..64"), "{varying}");
    assert!(availability_of(all, (32, 32), &[props(8, F32)]).is_err());
    assert!(availability_of(all, (32, 32), &[props(16, F32)]).is_err());
    let no_feature = all - wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX;
    let e = availability_of(no_feature, (32, 32), &nvidia).unwrap_err();
    assert!(e.contains("EXPERIMENTAL_COOPERATIVE_MATRIX"), "{e}");
}

/// Where the adapter has no cooperative matrices (lavapipe), the kernel is reported unavailable and
/// the plain kernel is selected; where it has them, the selection follows the self-check.
fn coop_selection_on_this_adapter(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    for p in [Precision::F32, Precision::F16] {
        if p == Precision::F16 && !ctx.features.contains(wgpu::Features::SHADER_F16) {
            continue;
        }
        let chosen = select(ctx, p).expect("select");
        match availability(ctx) {
            Err(why) => {
                assert!(ConvCoop::new(ctx, p).is_err());
                let Selected::Plain(reason) = &chosen else {
                    panic!("coop selected where it is unavailable")
                };
                eprintln!("{p:?}: cooperative matrices not available on {}: {why}; plain kernel selected ({reason})", ctx.describe());
            }
            Ok(cfg) => {
                // Where cooperative matrices exist, the kernel is chosen exactly when its self-check
                // passed (what `usable` reports from the context's record of that check).
                let is_coop = matches!(chosen, Selected::Coop(_));
                assert_eq!(
                    is_coop,
                    fidnet::gpu::conv::algo::coop::usable(ctx, p),
                    "{p:?}: select and the recorded self-check disagree on {}",
                    ctx.describe()
                );
                eprintln!(
                    "{p:?}: cooperative matrices available on {} ({cfg:?}); selected {}",
                    ctx.describe(),
                    match chosen {
                        Selected::Coop(_) => "conv_coop".to_string(),
                        Selected::Plain(why) => format!("the plain kernel: {why}"),
                    }
                )
            }
        }
    }
}

/// The emulated kernel needs subgroups and f16 of the adapter.
fn needs_emulation(ctx: &GpuContext) -> Result<(), String> {
    let need = wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16;
    match ctx.features.contains(need) {
        true => Ok(()),
        false => Err(format!("{} lacks SUBGROUP or SHADER_F16", ctx.describe())),
    }
}

/// Cooperative matrices as `availability` finds them.
fn needs_coop(ctx: &GpuContext) -> Result<(), String> {
    availability(ctx).map(|_| ()).map_err(|why| {
        format!(
            "cooperative matrices not available on {}: {why}",
            ctx.describe()
        )
    })
}

/// A candidate whose self-check fails (the emulated kernel with negated weights) is replaced by the
/// plain kernel with one warning naming the adapter and driver; the same candidate without the fault
/// passes and is selected.
fn coop_self_check_fallback(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let p = Precision::F16;
    let info = ctx.adapter_info.clone().expect("adapter info");
    let corrupt = SelfCheckOptions {
        corrupt_candidate: true,
    };
    let candidate = ConvCoop::new_emulated(ctx, p).expect("emulated");
    let (chosen, check) = select_with(ctx, candidate, corrupt).expect("self-check");
    assert!(!check.passed());
    let Selected::Plain(warning) = chosen else {
        panic!("a failed self-check kept the candidate")
    };
    eprintln!("fallback warning: {warning}");
    assert!(warning.starts_with("warning: cooperative-matrix conv disabled on "));
    assert!(warning.contains(&info.name), "{warning}");
    assert!(warning.contains(&info.driver), "{warning}");
    assert!(warning.contains(&info.driver_info), "{warning}");
    assert!(warning.contains("using the plain conv kernel"), "{warning}");
    assert_eq!(Some(warning), check.warning());

    let candidate = ConvCoop::new_emulated(ctx, p).expect("emulated");
    let (chosen, check) =
        select_with(ctx, candidate, SelfCheckOptions::default()).expect("self-check");
    for s in &check.shapes {
        eprintln!(
            "self-check {:<7} max|err| {:.3e} (tolerance {:.3e})",
            s.shape, s.max_err, s.tolerance
        );
    }
    assert!(check.passed() && check.warning().is_none());
    assert!(matches!(chosen, Selected::Coop(c) if c.is_emulated()));
}

/// One parity case: (name, cin, cout, k, s, h, w, input chunks, output chunks).
type Case = (
    &'static str,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    &'static [usize],
    &'static [usize],
);

const CASES: [Case; 7] = [
    ("1x1 one tile 64px 64ch", 32, 64, 1, 1, 8, 8, &[], &[]),
    ("1x1 cin40 cout72 9x23", 40, 72, 1, 1, 9, 23, &[], &[]),
    ("1x1 s2 cin6 cout7 7x13", 6, 7, 1, 2, 7, 13, &[], &[]),
    ("3x3 cin13 cout20 9x33", 13, 20, 3, 1, 9, 33, &[], &[]),
    ("3x3 s2 cin24 cout40 13x21", 24, 40, 3, 2, 13, 21, &[], &[]),
    (
        "3x3 input in 2 chunks 16+13",
        29,
        20,
        3,
        1,
        7,
        13,
        &[16, 13],
        &[],
    ),
    (
        "3x3 output in 2 chunks 8+13",
        10,
        21,
        3,
        1,
        7,
        13,
        &[],
        &[8, 13],
    ),
];

/// xorshift in [-1, 1), rounded to f16 (both kernels see the same values).
fn data(seed: u64, n: usize, scale: f32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let v = ((s >> 40) as f32 / (1u64 << 23) as f32 - 1.0) * scale;
            half::f16::from_f32(v).to_f32()
        })
        .collect()
}

fn ranges(sizes: &[usize], total: usize) -> Vec<(usize, usize)> {
    if sizes.is_empty() {
        return vec![(0, total)];
    }
    let mut first = 0;
    sizes
        .iter()
        .map(|&n| {
            first += n;
            (first - n, n)
        })
        .collect()
}

/// Runs a case (bias, residual and LeakyReLU on; input chunks accumulate, the last with the
/// epilogue) on `kernel`; returns max |gpu − cpu| and max |cpu|.
fn parity(ctx: &GpuContext, kernel: &dyn ConvKernel, c: &Case, seed: u64) -> (f32, f32) {
    let &(_, cin, cout, k, s, h, w, in_chunks, out_chunks) = c;
    let p = kernel.precision();
    let (oh, ow) = (conv_out_size(h, k, s), conv_out_size(w, k, s));
    let (hw, ohw) = (h * w, oh * ow);
    let input = data(seed, cin * hw, 1.0);
    let weight = data(
        seed + 1,
        cout * cin * k * k,
        1.0 / ((cin * k * k) as f32).sqrt(),
    );
    let bias = data(seed + 2, cout, 0.5);
    let residual = data(seed + 3, cout * ohw, 1.0);
    let shape = ConvShape {
        cin,
        cout,
        kernel: k,
        stride: s,
        in_h: h,
        in_w: w,
    };
    let (mut expected, _, _) = conv2d(&input, &shape, &weight, Some(&bias));
    add_inplace(&mut expected, &residual);
    leaky_relu_inplace(&mut expected);
    let wts = ConvWeights::upload(ctx, p, &weight, Some(&bias), cout, cin, k).unwrap();
    let ins: Vec<_> = ranges(in_chunks, cin)
        .into_iter()
        .map(|(f, n)| {
            let b = to_blocked(&input[f * hw..(f + n) * hw], n, h, w);
            ((f, n), upload_blocked(ctx, "in", p, &b))
        })
        .collect();
    let mut got = vec![0.0f32; cout * ohw];
    for (of, on) in ranges(out_chunks, cout) {
        let floats = on.div_ceil(4) * 4 * ohw;
        let out = upload_blocked(ctx, "out", p, &vec![1234.5; floats]);
        let res_b = to_blocked(&residual[of * ohw..(of + on) * ohw], on, oh, ow);
        let res = upload_blocked(ctx, "res", p, &res_b);
        let calls: Vec<_> = ins
            .iter()
            .enumerate()
            .map(|(i, (chan, buf))| {
                let last = i + 1 == ins.len();
                let args = ConvArgs {
                    input: buf,
                    in_channels: *chan,
                    in_h: h,
                    in_w: w,
                    output: &out,
                    out_channels: (of, on),
                    residual: last.then_some(&res),
                    stride: s,
                    leaky: last,
                    accumulate: i > 0,
                    epilogue: last,
                };
                kernel.prepare(ctx, &wts, &args).expect("prepare")
            })
            .collect();
        ctx.submit_pass("coop parity", |pass| {
            calls.iter().for_each(|c| c.encode(pass))
        });
        let blocked = read_blocked(ctx, p, &out, floats).unwrap();
        for ch in on..on.div_ceil(4) * 4 {
            for px in 0..ohw {
                let v = blocked[((ch / 4) * ohw + px) * 4 + ch % 4];
                assert_eq!(v, 0.0, "{}: padding channel {ch} = {v}", c.0);
            }
        }
        got[of * ohw..(of + on) * ohw].copy_from_slice(&from_blocked(&blocked, on, oh, ow));
    }
    let scale = expected.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let err = got.iter().zip(&expected).fold(0.0f32, |m, (a, b)| {
        let e = (a - b).abs();
        if e.is_nan() {
            f32::INFINITY
        } else {
            m.max(e)
        }
    });
    (err, scale)
}

/// f16 A/B rounding over K terms: 1e-2 · (1 + max |cpu|), five times tighter than `fidnet verify`.
fn check_cases(ctx: &GpuContext, kernel: &dyn ConvKernel, what: &str) {
    for (i, c) in CASES.iter().enumerate() {
        let (err, scale) = parity(ctx, kernel, c, 100 + i as u64);
        let tol = 1e-2 * (1.0 + scale);
        eprintln!(
            "{what} {:?} {:<30} max|err| {err:.3e} (max|cpu| {scale:.2}, tol {tol:.1e})",
            kernel.precision(),
            c.0
        );
        assert!(err <= tol, "{what} {}: {err} > {tol}", c.0);
    }
}

/// The kernel with its fragment operations in plain WGSL against the CPU twin: im2col addressing,
/// staging, fragment assignment, chunked accumulation and the epilogue, on any device.
fn coop_emulated_parity(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    for p in [Precision::F32, Precision::F16] {
        let kernel = ConvCoop::new_emulated(ctx, p).expect("emulated");
        check_cases(ctx, &kernel, "emulated");
    }
}

/// The tensor-core kernel against the CPU twin (registered only where the adapter has them).
fn coop_parity(ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    for p in [Precision::F32, Precision::F16] {
        match ConvCoop::new(ctx, p) {
            Ok(kernel) => check_cases(ctx, &kernel, "coop"),
            // Registered only where `availability` found cooperative matrices.
            Err(e) => panic!("{p:?}: the cooperative-matrix kernel does not build: {e}"),
        }
    }
}

test_main!(
    cpu: [
        coop_wgsl_validates,
        coop_availability_rules,
    ],
    gpu: [
        coop_selection_on_this_adapter,
    ],
    gpu_if: [
        coop_self_check_fallback if needs_emulation,
        coop_emulated_parity if needs_emulation,
        coop_parity if needs_coop,
    ],
);
