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

/// A GPU test: the harness hands it the test binary's context. There is no other way for a test to
/// get one, so a GPU test exists only by being registered with [`test_main!`] (an unregistered one
/// is dead code, which the lints refuse), and it never runs, nor passes, without an adapter.
pub type GpuTest = fn(&'static GpuContext);

/// What a gated GPU test needs of the adapter: `Err(reason)` when it lacks it.
pub type Requirement = fn(&GpuContext) -> Result<(), String>;

/// The adapter has `SHADER_F16`.
pub fn needs_f16(ctx: &GpuContext) -> Result<(), String> {
    match ctx.features.contains(wgpu::Features::SHADER_F16) {
        true => Ok(()),
        false => Err(format!("{} lacks SHADER_F16", ctx.describe())),
    }
}

/// The tests of one binary, as [`test_main!`] lists them.
pub struct Tests {
    /// Always run.
    pub cpu: Vec<(&'static str, fn())>,
    /// Run with the context where wgpu finds an adapter; reported as ignored (with the reason) where
    /// it finds none, and failed there under `FIDNET_REQUIRE_GPU=1`.
    pub gpu: Vec<(&'static str, GpuTest)>,
    /// GPU tests that also need something of the adapter: where the adapter lacks it they are
    /// reported as ignored with the reason printed (never passed silently), also under
    /// `FIDNET_REQUIRE_GPU=1`, which only asks for an adapter; with no adapter they are GPU tests.
    pub gated: Vec<(&'static str, Requirement, GpuTest)>,
    /// Long measurements, run only on request (`-- --ignored`), like `#[ignore]`.
    pub opt_in: Vec<(&'static str, fn())>,
    /// GPU measurements run only on request (failed, when asked for, without an adapter).
    pub opt_in_gpu: Vec<(&'static str, GpuTest)>,
}

/// The harness of every test binary (`harness = false`; see [`Tests`] for what runs when).
pub fn run(t: Tests) -> ExitCode {
    let Tests {
        cpu,
        mut gpu,
        gated,
        opt_in,
        opt_in_gpu,
    } = t;
    let args = libtest_mimic::Arguments::from_args();
    quiet_headless_vulkan();
    let needs_adapter = !(gpu.is_empty() && gated.is_empty() && opt_in_gpu.is_empty());
    // Probed once, before any test runs (and only by binaries that have GPU tests).
    let adapter: Result<&'static GpuContext, String> = match needs_adapter {
        true => probe_gpu().as_ref().map_err(Clone::clone),
        false => Err("no GPU test here".into()),
    };
    let mut unmet = vec![];
    for (name, needs, f) in gated {
        match adapter.as_ref().map(|ctx| needs(ctx)) {
            Ok(Err(why)) => {
                eprintln!("SKIPPED {name}, reported as ignored: {why}");
                unmet.push((name, f));
            }
            _ => gpu.push((name, f)),
        }
    }
    let skip = adapter.is_err() && !gpu_required();
    match &adapter {
        Ok(c) => eprintln!("GPU tests on {}", c.describe()),
        Err(e) if skip && !gpu.is_empty() => eprintln!(
            "SKIPPED {} GPU test(s), reported as ignored: no GPU adapter ({e}); \
             FIDNET_REQUIRE_GPU=1 turns this into a failure",
            gpu.len()
        ),
        Err(_) => {}
    }
    let with_gpu = move |name: &'static str, f: GpuTest| {
        let adapter = adapter.clone();
        Trial::test(name, move || match adapter {
            Ok(ctx) => {
                f(ctx);
                Ok(())
            }
            Err(e) => Err(format!("no GPU adapter: {e}").into()),
        })
        .with_kind("gpu")
    };
    let plain = |name: &'static str, f: fn()| {
        Trial::test(name, move || {
            f();
            Ok(())
        })
    };
    let mut trials: Vec<Trial> = cpu.into_iter().map(|(n, f)| plain(n, f)).collect();
    trials.extend(
        gpu.into_iter()
            .map(|(n, f)| with_gpu(n, f).with_ignored_flag(skip)),
    );
    trials.extend(
        unmet
            .into_iter()
            .map(|(n, f)| with_gpu(n, f).with_ignored_flag(true)),
    );
    trials.extend(
        opt_in
            .into_iter()
            .map(|(n, f)| plain(n, f).with_ignored_flag(true)),
    );
    trials.extend(
        opt_in_gpu
            .into_iter()
            .map(|(n, f)| with_gpu(n, f).with_ignored_flag(true)),
    );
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

/// `fn main` of a test binary, and the only place a test is registered: `test_main!(cpu: [a, b],
/// gpu: [c],);` (every section ends with a comma) lists `fn a()` and `fn c(ctx: &GpuContext)`, the
/// GPU ones handed the context; then, each optional and in this order, `gpu_if: [e if
/// common::needs_f16],` GPU tests reported as ignored (with the reason) where the adapter lacks
/// what they need, `ignored: [d],` CPU tests run only on request (`-- --ignored`) and
/// `ignored_gpu: [f],` GPU ones.
#[macro_export]
macro_rules! test_main {
    (
        cpu: [$($c:ident),* $(,)?],
        gpu: [$($g:ident),* $(,)?],
        $(gpu_if: [$($q:ident if $r:path),* $(,)?],)?
        $(ignored: [$($i:ident),* $(,)?],)?
        $(ignored_gpu: [$($ig:ident),* $(,)?],)?
    ) => {
        fn main() -> std::process::ExitCode {
            common::run(common::Tests {
                cpu: vec![$((stringify!($c), $c as fn())),*],
                gpu: vec![$((stringify!($g), $g as common::GpuTest)),*],
                gated: vec![$($((stringify!($q), $r as common::Requirement, $q as common::GpuTest)),*)?],
                opt_in: vec![$($((stringify!($i), $i as fn())),*)?],
                opt_in_gpu: vec![$($((stringify!($ig), $ig as common::GpuTest)),*)?],
            })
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

/// Runs the `fidnet` binary: its exit code (−1 when a signal ended it), stdout and stderr.
pub fn fidnet_bin(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args(args)
        .output()
        .expect("run fidnet");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The golden fixture's model (`tests/fixtures/golden_w8.safetensors`) and input tensor.
pub fn golden_model_and_input() -> (
    fidnet::model::Model,
    fidnet::stages::projection::InputTensor,
) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let model = fidnet::model::Model::load(&dir.join("golden_w8.safetensors")).unwrap();
    let (shape, data) = fidnet::io::npy::read_f32(&dir.join("golden_input.npy")).unwrap();
    let input = fidnet::stages::projection::InputTensor {
        channels: shape[0],
        height: shape[1],
        width: shape[2],
        data,
    };
    (model, input)
}
