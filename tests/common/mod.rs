//! Shared test helpers: data paths and one GPU context per test binary.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::OnceLock;

use libtest_mimic::Trial;

use fidnet::gpu::GpuContext;

/// `tests/data/`: the real scans the tests read (attribution and the facts asserted in its README.md).
pub fn test_data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

/// A file of the repository, by its path from the root.
pub fn repo_path(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// The bundled SemanticKITTI sample scan.
pub fn sample_scan() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/sample/000000.bin")
}

/// The bundled sample's labels.
pub fn sample_labels() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/sample/000000.label")
}

/// One device for the whole test binary (many concurrent devices on lavapipe are unreliable and
/// oversubscribe its threads), or why there is none.
fn probe_gpu() -> &'static Result<GpuContext, String> {
    static CTX: OnceLock<Result<GpuContext, String>> = OnceLock::new();
    CTX.get_or_init(|| GpuContext::new(None).map_err(|e| e.to_string()))
}

fn gpu_required() -> bool {
    std::env::var("FIDNET_REQUIRE_GPU").as_deref() == Ok("1")
}

/// The test binary's GPU context. GPU tests are registered with [`test_main!`], which reports them as
/// ignored (skipped) when there is no adapter, so a test body only runs where this is `Some`.
pub fn gpu() -> Option<&'static GpuContext> {
    probe_gpu().as_ref().ok()
}

/// The harness of every test binary (`harness = false`): CPU tests always run; GPU tests run when
/// wgpu finds an adapter, are reported as ignored with the reason when it finds none, and fail when
/// `FIDNET_REQUIRE_GPU=1` asks for an adapter that is not there.
pub fn run_tests(
    cpu: Vec<(&'static str, fn())>,
    gpu_tests: Vec<(&'static str, fn())>,
    opt_in: Vec<(&'static str, fn())>,
) -> ExitCode {
    run_gated_tests(cpu, gpu_tests, vec![], opt_in)
}

/// What a gated GPU test needs of the adapter: `Err(reason)` when it lacks it.
pub type Requirement = fn(&GpuContext) -> Result<(), String>;

/// The adapter has `SHADER_F16`.
pub fn needs_f16(ctx: &GpuContext) -> Result<(), String> {
    match ctx.features.contains(wgpu::Features::SHADER_F16) {
        true => Ok(()),
        false => Err(format!("{} lacks SHADER_F16", ctx.describe())),
    }
}

/// [`run_tests`] with GPU tests that also need something of the adapter (`gated`): where it lacks
/// it they are reported as ignored, with the reason printed (never passed silently).
pub fn run_gated_tests(
    cpu: Vec<(&'static str, fn())>,
    mut gpu_tests: Vec<(&'static str, fn())>,
    gated: Vec<(&'static str, Requirement, fn())>,
    opt_in: Vec<(&'static str, fn())>,
) -> ExitCode {
    let mut unmet = vec![];
    for (name, needs, f) in gated {
        match probe_gpu().as_ref().map(needs) {
            Ok(Err(why)) => {
                eprintln!("SKIPPED {name}, reported as ignored: {why}");
                unmet.push((name, f));
            }
            _ => gpu_tests.push((name, f)),
        }
    }
    let unmet: Vec<Trial> = unmet
        .into_iter()
        .map(|(name, f)| {
            Trial::test(name, move || {
                f();
                Ok(())
            })
            .with_kind("gpu")
            .with_ignored_flag(true)
        })
        .collect();
    let args = libtest_mimic::Arguments::from_args();
    quiet_headless_vulkan();
    let gpu_state = if gpu_tests.is_empty() {
        &Ok(()) as &Result<(), String>
    } else {
        static STATE: OnceLock<Result<(), String>> = OnceLock::new();
        STATE.get_or_init(|| match probe_gpu() {
            Ok(c) => {
                eprintln!("GPU tests on {}", c.describe());
                Ok(())
            }
            Err(e) => Err(e.clone()),
        })
    };
    let skip = gpu_state.is_err() && !gpu_required();
    if let Err(e) = gpu_state {
        if skip {
            eprintln!(
                "SKIPPED {} GPU test(s), reported as ignored: no GPU adapter ({e}); \
                 FIDNET_REQUIRE_GPU=1 turns this into a failure",
                gpu_tests.len()
            );
        }
    }
    let mut trials: Vec<Trial> = cpu
        .into_iter()
        .map(|(name, f)| {
            Trial::test(name, move || {
                f();
                Ok(())
            })
        })
        .collect();
    trials.extend(gpu_tests.into_iter().map(|(name, f)| {
        Trial::test(name, move || match gpu_state {
            Ok(()) => {
                f();
                Ok(())
            }
            Err(e) => Err(format!("no GPU adapter: {e}").into()),
        })
        .with_kind("gpu")
        .with_ignored_flag(skip)
    }));
    trials.extend(unmet);
    // Long measurements, run only on request (`-- --ignored`), like `#[ignore]`.
    trials.extend(opt_in.into_iter().map(|(name, f)| {
        Trial::test(name, move || {
            f();
            Ok(())
        })
        .with_ignored_flag(true)
    }));
    libtest_mimic::run(&args, trials).exit_code()
}

/// Mesa's Vulkan drivers print an error on machines without `XDG_RUNTIME_DIR` although compute needs
/// no display; give them a private one (single-threaded here: no test runs yet).
pub fn quiet_headless_vulkan() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let dir = std::env::temp_dir().join(format!("fidnet-test-runtime-{}", std::process::id()));
        if std::fs::create_dir_all(&dir).is_ok() {
            std::env::set_var("XDG_RUNTIME_DIR", &dir);
        }
    }
}

/// `fn main` of a test binary: `test_main!(cpu: [a, b], gpu: [c]);` registers the named functions;
/// `ignored: [d]` adds tests that run only on request (`-- --ignored`); `gpu_if: [e if common::needs_f16]`
/// GPU tests reported as ignored (with the reason) where the adapter lacks what they need.
#[macro_export]
macro_rules! test_main {
    (cpu: [$($c:ident),* $(,)?], gpu: [$($g:ident),* $(,)?] $(,)?) => {
        test_main!(cpu: [$($c),*], gpu: [$($g),*], ignored: []);
    };
    (cpu: [$($c:ident),* $(,)?], gpu: [$($g:ident),* $(,)?], gpu_if: [$($q:ident if $r:path),* $(,)?] $(,)?) => {
        fn main() -> std::process::ExitCode {
            common::run_gated_tests(
                vec![$((stringify!($c), $c as fn())),*],
                vec![$((stringify!($g), $g as fn())),*],
                vec![$((stringify!($q), $r as common::Requirement, $q as fn())),*],
                vec![],
            )
        }
    };
    (cpu: [$($c:ident),* $(,)?], gpu: [$($g:ident),* $(,)?], ignored: [$($i:ident),* $(,)?] $(,)?) => {
        fn main() -> std::process::ExitCode {
            common::run_tests(
                vec![$((stringify!($c), $c as fn())),*],
                vec![$((stringify!($g), $g as fn())),*],
                vec![$((stringify!($i), $i as fn())),*],
            )
        }
    };
}

/// Serialises GPU tests within one binary (lavapipe uses every core; parallel tests only thrash).
pub fn gpu_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// A fresh temporary directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fidnet-test-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// Deterministic values in [−1, 1).
pub fn noise(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}
