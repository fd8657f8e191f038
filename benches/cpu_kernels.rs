//! `cargo bench --bench cpu_kernels`: the fast CPU executor's kernels on the released layer shapes,
//! single-threaded, timed by the thread's CPU time (so other processes on a shared machine change
//! the figures little), best of `FIDNET_BENCH_ITERS` (default 5) runs.
//!
//! - GEMM `[P × K] · [K × N]` with P = 7680 pixels: the fast executor's microkernel (AVX-512 and the
//!   AVX2 + FMA and portable paths where this CPU runs them, tiles of 120 rows, bias + LeakyReLU fused), `matrixmultiply::sgemm` and the
//!   `gemm` crate on the whole matrix;
//! - the same GEMMs in bf16 (f32 sums) with the AVX512-BF16 and AMX kernels, where the CPU has them;
//! - whole 3×3 layers at 64×512: Winograd F(2×2), F(4×4), F(6×6) and im2col GEMM, effective GFLOP/s
//!   counted with the direct convolution's FLOPs.

use fidnet::cpu::fast::bf16::Bf16Kernel;
use fidnet::cpu::fast::gemm::{gemm, Epilogue, PackedB, Seg};
use fidnet::cpu::fast::layers::WinoKind;
use fidnet::cpu::fast::simd::{force_level, Level};
use fidnet::cpu::fast::{FastOptions, SingleLayer};
use fidnet::cpu::FeatureMap;
use fidnet::model::random::Topology;
use fidnet::model::Model;

fn iters() -> usize {
    std::env::var("FIDNET_BENCH_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
}

/// CPU seconds of this thread.
fn thread_cpu() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out-pointer for clock_gettime.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// Best thread-CPU milliseconds of `iters()` runs of `f` (after one warm-up).
fn best(mut f: impl FnMut()) -> f64 {
    f();
    (0..iters())
        .map(|_| {
            let t = thread_cpu();
            f();
            (thread_cpu() - t) * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

/// Best thread-CPU milliseconds of `iters() + 1` runs of the layer alone (its inputs already in the
/// executor's layout, so the layout conversions of `SingleLayer::run` are not timed).
fn layer_ms(layer: &SingleLayer, x: &FeatureMap, res: Option<&FeatureMap>) -> f64 {
    layer.time(&[x], res, iters() + 1, thread_cpu) * 1e3
}

fn noise(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect()
}

fn gemm_shapes(p: usize) {
    println!("GEMM [P × K]·[K × N], P = {p}, 1 thread, GFLOP/s (thread CPU time)");
    println!(
        "{:<26} {:>8} {:>8} {:>8} {:>14} {:>10} {:>12} {:>10}",
        "K × N (layer)",
        "AVX-512",
        "AVX2",
        "portable",
        "matrixmultiply",
        "gemm",
        "AVX512-BF16",
        "AMX-BF16"
    );
    for (k, n, what) in [
        (64, 128, "stem conv2"),
        (128, 256, "stem conv3"),
        (256, 512, "stem conv4"),
        (512, 128, "layer1.0 downsample"),
        (512, 512, "head conv_1 (x slice)"),
        (512, 128, "head conv_2"),
        (128, 128, "Winograd ξ GEMM"),
        (128, 32, "logits (20 → 32)"),
    ] {
        let a = noise(p * k);
        let w = noise(k * n);
        let packed = PackedB::new(k, n, |kk, o| w[kk * n + o]);
        let bias = vec![0.1f32; packed.n];
        let mut c = vec![0.0f32; p * packed.n];
        let flops = 2.0 * (p * k * n) as f64;
        let epi = Epilogue {
            bias: Some(bias.as_ptr()),
            addend: None,
            leaky: Some(0.01),
        };
        let mut tiles = |packed: &PackedB| {
            for p0 in (0..p).step_by(120) {
                let seg = Seg {
                    a: a[p0 * k..].as_ptr(),
                    lda: k,
                    b: packed,
                };
                // SAFETY: rows p0..p0+120 of a and c exist (p is a multiple of 120).
                unsafe { gemm(120, &[seg], c[p0 * packed.n..].as_mut_ptr(), packed.n, &epi) };
            }
        };
        // Every path this CPU runs, widest first ("-" for the others).
        let paths: Vec<String> = Level::ALL
            .into_iter()
            .rev()
            .map(|l| match force_level(Some(l)) {
                Ok(()) => format!("{:.1}", flops / best(|| tiles(&packed)) / 1e6),
                Err(_) => "-".to_string(),
            })
            .collect();
        force_level(None).expect("the default level");
        let bf16: Vec<String> = [Bf16Kernel::Avx512Bf16, Bf16Kernel::Amx]
            .into_iter()
            .map(|kernel| {
                if !kernel.available() {
                    return "-".to_string();
                }
                let mut b = packed.clone();
                b.to_bf16(kernel);
                format!("{:.1}", flops / best(|| tiles(&b)) / 1e6)
            })
            .collect();
        let mut c2 = vec![0.0f32; p * n];
        let mm = best(|| unsafe {
            matrixmultiply::sgemm(
                p,
                k,
                n,
                1.0,
                a.as_ptr(),
                k as isize,
                1,
                w.as_ptr(),
                n as isize,
                1,
                0.0,
                c2.as_mut_ptr(),
                n as isize,
                1,
            )
        });
        let gc = best(|| unsafe {
            gemm::gemm(
                p,
                n,
                k,
                c2.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                w.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            )
        });
        let g = |ms: f64| flops / ms / 1e6;
        println!(
            "{:<26} {:>8} {:>8} {:>8} {:>14.1} {:>10.1} {:>12} {:>10}",
            format!("{k} × {n} ({what})"),
            paths[0],
            paths[1],
            paths[2],
            g(mm),
            g(gc),
            bf16[0],
            bf16[1]
        );
    }
}

/// Layer `name`'s index, a noise input and residual (if it has one) at `h × w`, and its direct FLOPs.
fn layer_case(
    model: &Model,
    name: &str,
    h: usize,
    w: usize,
) -> (usize, FeatureMap, Option<FeatureMap>, f64) {
    let i = model
        .net
        .convs
        .iter()
        .position(|c| c.name == name)
        .expect("layer");
    let c = &model.net.convs[i];
    let map = |channels: usize| FeatureMap {
        channels,
        height: h,
        width: w,
        data: noise(channels * h * w),
    };
    let flops = 2.0 * (h * w * c.cin * c.cout * c.kernel * c.kernel) as f64;
    (i, map(c.cin), c.residual.map(|_| map(c.cout)), flops)
}

fn winograd_layers(h: usize, w: usize, bf16: Option<Bf16Kernel>) {
    let model = Model::random(&Topology::released(), 1).expect("model");
    println!(
        "\n3×3 layers at {h}×{w}, {}, 1 thread, effective GFLOP/s (direct FLOPs / thread CPU time)",
        bf16.map_or("f32".to_string(), |k| format!("bf16 on {}", k.name()))
    );
    println!(
        "{:<28} {:>9} {:>9} {:>9} {:>9}",
        "layer", "F2", "F4", "F6", "im2col"
    );
    for name in [
        "backend.layer1.0.conv1",
        "backend.layer1.1.conv1",
        "backend.layer1.0.conv2",
    ] {
        let (i, x, res, flops) = layer_case(&model, name, h, w);
        let mut row = vec![];
        for wino in [
            Some(WinoKind::F2),
            Some(WinoKind::F4),
            Some(WinoKind::F6),
            None,
        ] {
            let opts = FastOptions {
                winograd: wino,
                bf16,
                ..FastOptions::default()
            };
            let layer = SingleLayer::new(&model, i, opts).expect("layer");
            let ms = layer_ms(&layer, &x, res.as_ref());
            row.push(flops / ms / 1e6);
        }
        println!(
            "{:<28} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            name, row[0], row[1], row[2], row[3]
        );
    }
}

/// Wall time of packing and transforming every weight of the released model (2 threads).
fn prepare() {
    let model = Model::random(&Topology::released(), 1).expect("model");
    let ms = (0..3)
        .map(|_| {
            let t = std::time::Instant::now();
            let net = fidnet::cpu::FastCpuNetwork::new(&model).expect("prepare");
            let ms = t.elapsed().as_secs_f64() * 1e3;
            println!(
                "prepared {:.1} MiB of packed weights",
                net.weight_bytes() as f64 / 1048576.0
            );
            ms
        })
        .fold(f64::INFINITY, f64::min);
    println!(
        "weight preparation (released model, {} threads): {ms:.1} ms\n",
        rayon::current_num_threads()
    );
}

/// F(4×4) with different tile runs per task (the working set `36·tiles·(cs_in + cs_out)` floats).
fn winograd_tiles(h: usize, w: usize, bf16: Option<Bf16Kernel>) {
    let model = Model::random(&Topology::released(), 1).expect("model");
    println!(
        "\nF(4×4) tiles per task at {h}×{w}, {}, 1 thread, effective GFLOP/s",
        bf16.map_or("f32".to_string(), |k| format!("bf16 on {}", k.name()))
    );
    let sizes = [12, 24, 32, 48, 64, 96];
    println!(
        "{:<28} {}",
        "layer",
        sizes.map(|t| format!("{t:>9}")).join("")
    );
    for name in ["backend.layer1.0.conv1", "backend.layer1.1.conv1"] {
        let (i, x, _, flops) = layer_case(&model, name, h, w);
        let row: Vec<String> = sizes
            .iter()
            .map(|&t| {
                let opts = FastOptions {
                    winograd: Some(WinoKind::F4),
                    wino_tiles: t,
                    bf16,
                };
                let layer = SingleLayer::new(&model, i, opts).expect("layer");
                format!("{:>9.1}", flops / layer_ms(&layer, &x, None) / 1e6)
            })
            .collect();
        println!("{:<28} {}", name, row.join(""));
    }
}

fn main() {
    let only = |v: &str| std::env::var_os(v).is_some();
    if only("FIDNET_BENCH_ONLY_GEMM")
        || only("FIDNET_BENCH_ONLY_3X3")
        || only("FIDNET_BENCH_ONLY_TILES")
    {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .use_current_thread()
            .build()
            .expect("pool");
        return pool.install(|| {
            if only("FIDNET_BENCH_ONLY_GEMM") {
                gemm_shapes(7680);
            }
            if only("FIDNET_BENCH_ONLY_3X3") {
                winograd_layers(64, 512, None);
                winograd_layers(64, 512, Bf16Kernel::best());
            }
            if only("FIDNET_BENCH_ONLY_TILES") {
                winograd_tiles(64, 512, None);
                winograd_tiles(64, 512, Bf16Kernel::best());
            }
        });
    }
    prepare();
    // One thread: the figures are per core, and the CPU-time clock is the calling thread's.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .use_current_thread()
        .build()
        .expect("pool");
    pool.install(|| {
        gemm_shapes(7680);
        winograd_layers(64, 512, None);
        for kernel in [Bf16Kernel::Avx512Bf16, Bf16Kernel::Amx] {
            if kernel.available() {
                winograd_layers(64, 512, Some(kernel));
            }
        }
        winograd_tiles(64, 512, None);
        winograd_tiles(64, 512, Bf16Kernel::best());
    });
}
