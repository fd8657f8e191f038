//! Shared test helpers: data paths and one GPU context per test binary.
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;

use fidnet::gpu::GpuContext;

/// `shared/data` beside the repository (the real scans).
pub fn shared_data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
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
/// oversubscribe its threads). `None` when there is no adapter, unless `FIDNET_REQUIRE_GPU=1`, which
/// turns a missing adapter into a failure.
pub fn gpu() -> Option<&'static GpuContext> {
    static CTX: OnceLock<Option<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new(None) {
        Ok(c) => {
            eprintln!("GPU tests on {}", c.describe());
            Some(c)
        }
        Err(e) => {
            if std::env::var("FIDNET_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("FIDNET_REQUIRE_GPU=1 but no GPU: {e}");
            }
            eprintln!("skipping GPU test: {e}");
            None
        }
    })
    .as_ref()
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
