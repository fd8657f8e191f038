//! The bf16 CPU mode (fast executor, bf16 inputs and weights, f32 sums) against f32 computations,
//! for each bf16 kernel the CPU has; on a CPU without one its tests are reported as ignored and
//! the binary prints SKIPPED with the reason.
//!
//! GEMM bound. bf16 keeps 8 significant bits, so rounding to nearest gives |ã − a| ≤ u·|a| with
//! u = 2⁻⁸; a product of two rounded operands is off by at most (2u + u²)·|a||b|. The kernels
//! multiply bf16 exactly in f32 and add every product into an f32 sum (one rounding of 2⁻²⁴ each,
//! at most K + 1 of them, each relative to the running sum of magnitudes), and the epilogue adds
//! bias and addend and scales by the LeakyReLU slope (three more f32 roundings). So, with
//! S = Σ_k |a_k||b_k|:
//!   |C − C_exact| ≤ (2u + u²)·S + (K + 1)·2⁻²⁴·(1 + 2u + u²)·S + 3·2⁻²⁴·(S + |bias| + |addend|).
//! The test checks every element against this bound (no slack: it is a worst case).
//!
//! Network. On the golden fixture (the narrow FIDNet with seeded random weights and its 15×250
//! input crop, see `tests/golden.rs`), bf16 against the f32 reference: max |Δlogit| ≤ 15% of
//! max |logit|, so a label may change only where the reference's top-2 margin is at most twice
//! that (30%), and every pixel with a larger margin must agree; and ≥ 88% of all labels agree.
//! Measured: max |Δlogit| 5.8–7.7% of max |logit|, 91% agreement. The errors are large because
//! this model's random weights give small margins and 20+ layers compound bf16's 2⁻⁹ mean
//! rounding, and Winograd F(4×4) amplifies it about 2× over im2col; the trained demo model on the
//! bundled scan keeps 99.9% of point labels (see README).

mod common;
use common::noise;
use std::path::PathBuf;

use fidnet::cpu::fast::bf16::Bf16Kernel;
use fidnet::cpu::fast::gemm::{gemm, Epilogue, PackedB, Seg};
use fidnet::cpu::fast::{FastCpuNetwork, FastOptions};
use fidnet::model::Model;
use fidnet::stages::projection::InputTensor;
use libtest_mimic::{Arguments, Trial};

const U: f64 = 1.0 / 256.0;
const F32_ROUND: f64 = 1.0 / 16_777_216.0;

/// One GEMM case: `m` rows, K segments of the given lengths, `n` columns, A rows `pad` floats
/// longer than K (a row stride other than K), with or without the epilogue (bias, addend, LeakyReLU).
struct Case {
    m: usize,
    ks: &'static [usize],
    n: usize,
    pad: usize,
    epi: bool,
}

const fn case(m: usize, ks: &'static [usize], n: usize, pad: usize, epi: bool) -> Case {
    Case { m, ks, n, pad, epi }
}

/// Row counts around the AMX 16/32-row blocks and the 12-row AVX512-BF16 blocks, K not a
/// multiple of the 32-deep tile step, N not a multiple of the 32-column panel, several segments.
const CASES: &[Case] = &[
    case(1, &[16], 20, 0, true),
    case(5, &[48], 32, 16, true),
    case(13, &[64], 70, 0, true),
    case(17, &[80], 32, 32, true),
    case(33, &[32, 48], 64, 0, true),
    case(48, &[128], 128, 0, true),
    case(120, &[512, 16, 96], 96, 16, true),
    case(64, &[128], 64, 0, false),
    case(48, &[96], 32, 0, false),
];

/// Runs one case on `kernel` and checks each element against the bound; returns the largest
/// error as a fraction of its bound.
fn gemm_case(kernel: Bf16Kernel, c: &Case, seed: u64) -> f64 {
    let a: Vec<Vec<f32>> = (0..c.ks.len())
        .map(|s| noise(c.m * (c.ks[s] + c.pad), seed + s as u64))
        .collect();
    let w: Vec<Vec<f32>> =
        c.ks.iter()
            .enumerate()
            .map(|(s, &k)| noise(k * c.n, seed + 100 + s as u64))
            .collect();
    let packed: Vec<PackedB> =
        c.ks.iter()
            .zip(&w)
            .map(|(&k, w)| {
                let mut b = PackedB::new(k, c.n, |kk, o| w[kk * c.n + o]);
                b.to_bf16(kernel);
                b
            })
            .collect();
    let np = packed[0].n;
    let keep = if c.epi { 1.0 } else { 0.0 };
    let bias: Vec<f32> = noise(np, seed + 7).iter().map(|v| v * keep).collect();
    let addend: Vec<f32> = noise(c.m * np, seed + 8).iter().map(|v| v * keep).collect();
    let mut out = vec![f32::NAN; c.m * np];
    let segs: Vec<Seg> = packed
        .iter()
        .zip(&a)
        .map(|(b, a)| Seg {
            a: a.as_ptr(),
            lda: b.k + c.pad,
            b,
        })
        .collect();
    let epi = match c.epi {
        true => Epilogue {
            bias: Some(bias.as_ptr()),
            addend: Some((addend.as_ptr(), np)),
            leaky: Some(0.01),
        },
        false => Epilogue::NONE,
    };
    // SAFETY: every A holds m rows of lda floats, out and addend m rows of np, bias np floats.
    unsafe { gemm(c.m, &segs, out.as_mut_ptr(), np, &epi) };
    let mut worst = 0.0f64;
    for r in 0..c.m {
        for o in 0..c.n {
            let (mut sum, mut mag) = (0.0f64, 0.0f64);
            for (s, &k) in c.ks.iter().enumerate() {
                for kk in 0..k {
                    let p = a[s][r * (k + c.pad) + kk] as f64 * w[s][kk * c.n + o] as f64;
                    sum += p;
                    mag += p.abs();
                }
            }
            let (b, ad) = (bias[o] as f64, addend[r * np + o] as f64);
            let pre = sum + b + ad;
            let exact = if pre < 0.0 && c.epi { 0.01 * pre } else { pre };
            let k_total: usize = c.ks.iter().sum();
            let bound = (2.0 * U + U * U) * mag
                + (k_total + 1) as f64 * F32_ROUND * (1.0 + 2.0 * U + U * U) * mag
                + 3.0 * F32_ROUND * (mag + b.abs() + ad.abs());
            let err = (out[r * np + o] as f64 - exact).abs();
            assert!(
                err <= bound,
                "{kernel:?} m={} K={:?} n={}: C[{r}][{o}] = {} vs {exact}, error {err:e} > bound {bound:e}",
                c.m,
                c.ks,
                c.n,
                out[r * np + o]
            );
            worst = worst.max(err / bound);
        }
    }
    worst
}

fn gemm_within_bound(kernel: Bf16Kernel) {
    let worst = CASES
        .iter()
        .enumerate()
        .map(|(i, c)| gemm_case(kernel, c, 11 * i as u64 + 1))
        .fold(0.0, f64::max);
    eprintln!(
        "{}: largest GEMM error {:.3} of the bound",
        kernel.name(),
        worst
    );
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn golden_input() -> InputTensor {
    let (shape, data) = fidnet::io::npy::read_f32(&fixture("golden_input.npy")).expect("input");
    InputTensor {
        channels: shape[0],
        height: shape[1],
        width: shape[2],
        data,
    }
}

/// Per pixel: the top class and the margin to the second.
fn top2(logits: &[f32], classes: usize, np: usize) -> Vec<(usize, f32)> {
    (0..np)
        .map(|p| {
            let mut v: Vec<(usize, f32)> = (0..classes).map(|c| (c, logits[c * np + p])).collect();
            v.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            (v[0].0, v[0].1 - v[1].1)
        })
        .collect()
}

fn golden_network_agrees(kernel: Bf16Kernel) {
    let model = Model::load(&fixture("golden_w8.safetensors")).expect("golden weights");
    let input = golden_input();
    let reference = fidnet::cpu::forward(&model, &input, false).expect("reference");
    let opts = FastOptions {
        bf16: Some(kernel),
        ..FastOptions::default()
    };
    let fast = FastCpuNetwork::with_options(&model, opts).expect("bf16 network");
    let got = fast.forward(&input, false).expect("bf16 forward");
    let np = input.height * input.width;
    let classes = model.net.classes;
    let scale = reference
        .logits
        .data
        .iter()
        .fold(0.0f32, |m, v| m.max(v.abs()));
    let max_err = got
        .logits
        .data
        .iter()
        .zip(&reference.logits.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    let want = top2(&reference.logits.data, classes, np);
    let same = got
        .labels
        .iter()
        .zip(&want)
        .filter(|(l, w)| **l as usize == w.0)
        .count();
    let agreement = same as f64 / np as f64;
    eprintln!(
        "{}: golden labels agree on {:.2}% of {np} pixels, max |Δlogit| / max |logit| = {:.2e}",
        kernel.name(),
        100.0 * agreement,
        max_err / scale
    );
    assert!(
        max_err <= 0.15 * scale,
        "max |Δlogit| {max_err} above 15% of max |logit| {scale}"
    );
    for (p, (l, w)) in got.labels.iter().zip(&want).enumerate() {
        assert!(
            *l as usize == w.0 || w.1 <= 0.3 * scale,
            "pixel {p}: bf16 label {l}, reference {} with margin {} (max |logit| {scale})",
            w.0,
            w.1
        );
    }
    assert!(agreement >= 0.88, "label agreement {agreement}");
}

/// Asking for a kernel the CPU lacks is an error, never a silent f32 run.
fn missing_kernel_is_an_error() {
    let model = Model::load(&fixture("golden_w8.safetensors")).expect("golden weights");
    for kernel in [Bf16Kernel::Amx, Bf16Kernel::Avx512Bf16] {
        let opts = FastOptions {
            bf16: Some(kernel),
            ..FastOptions::default()
        };
        let r = FastCpuNetwork::with_options(&model, opts);
        match (kernel.available(), r) {
            (true, Ok(_)) => {}
            (false, Err(fidnet::Error::MissingFeature { feature, .. })) => {
                assert_eq!(feature, kernel.name())
            }
            (avail, r) => panic!("{kernel:?} available {avail}: {:?}", r.map(|_| ())),
        }
    }
}

/// A test run once per bf16 kernel.
type KernelTest = (&'static str, fn(Bf16Kernel));

fn main() -> std::process::ExitCode {
    let args = Arguments::from_args();
    let mut trials = vec![Trial::test("missing_kernel_is_an_error", || {
        missing_kernel_is_an_error();
        Ok(())
    })];
    for kernel in [Bf16Kernel::Amx, Bf16Kernel::Avx512Bf16] {
        let skip = !kernel.available();
        if skip {
            eprintln!(
                "SKIPPED the {} tests, reported as ignored: this CPU (or OS) lacks {}",
                kernel.name(),
                kernel.name()
            );
        }
        let name = kernel.name().to_lowercase().replace('-', "_");
        let tests: [KernelTest; 2] = [
            ("gemm_within_bound", gemm_within_bound),
            ("golden_network_agrees", golden_network_agrees),
        ];
        for (test, f) in tests {
            trials.push(
                Trial::test(format!("{name}_{test}"), move || {
                    f(kernel);
                    Ok(())
                })
                .with_ignored_flag(skip),
            );
        }
    }
    libtest_mimic::run(&args, trials).exit_code()
}
