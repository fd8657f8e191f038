//! The embedding example (`examples/embed.rs`, compiled into this test) gives the same labels as
//! `fidnet segment` on the GPU for the bundled sample frame with the demo weights, and its own pass
//! ran alongside fidnet's in the same encoder.

mod common;

#[path = "../examples/embed.rs"]
#[allow(dead_code)]
mod embed;

use std::process::Command;

use fidnet::gpu::GpuContext;

fn embedding_example_labels_equal_fidnet_segment(_ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/demo_w4.safetensors");
    let scan = common::sample_scan();
    let (labels, above) = embed::run(&scan, &weights).expect("embedding example");
    let points = fidnet::io::scan::read_scan(&scan, None).unwrap().points;
    assert_eq!(labels.len(), points.len());
    assert_eq!(
        above as usize,
        points.iter().filter(|p| p[2] > 0.0).count(),
        "the application's own pass"
    );

    let out = common::temp_dir("embed-segment");
    let st = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args([
            "segment",
            scan.to_str().unwrap(),
            "--device",
            "gpu",
            "--no-eval",
            "--weights",
        ])
        .arg(&weights)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let cli = fidnet::io::scan::read_labels(&out.join("000000.label")).unwrap();
    let ours = fidnet::io::output::to_original_ids(&labels).unwrap();
    assert_eq!(cli.len(), ours.len(), "label counts");
    let differ = cli.iter().zip(&ours).filter(|(a, b)| a != b).count();
    assert_eq!(
        differ,
        0,
        "{differ} of {} labels differ between the example and fidnet segment",
        cli.len()
    );
}

test_main!(
    cpu: [
    ],
    gpu: [
        embedding_example_labels_equal_fidnet_segment,
    ],
);
