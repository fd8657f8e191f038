//! The `fidnet` binary on good and bad input: clear messages naming the file, non-zero exits, no
//! panics, no partial outputs.

mod common;

use std::process::Command;

fn fidnet(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args(args)
        .output()
        .expect("run fidnet");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn assert_clean_failure(args: &[&str], needle: &str) {
    let (code, _, err) = fidnet(args);
    assert_ne!(code, 0, "{args:?} should fail");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    assert!(
        err.contains(needle),
        "{args:?}: stderr does not name '{needle}': {err}"
    );
}

#[test]
fn project_reports_the_specs_counts_and_writes_outputs() {
    let dir = common::temp_dir("cli-project");
    let npy = dir.join("input.npy");
    let png = dir.join("range.png");
    let scan = common::sample_scan();
    let (code, out, err) = fidnet(&[
        "project",
        scan.to_str().unwrap(),
        "--save-input",
        npy.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("points     124668"), "{out}");
    assert!(out.contains("filled     99545 pixels"), "{out}");
    assert!(out.contains("shared     25123"), "{out}");
    let (shape, data) = fidnet::npy::read_f32(&npy).unwrap();
    assert_eq!(shape, vec![8, 64, 2048]);
    assert!(data.iter().all(|v| v.is_finite()));
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[1..4], b"PNG");
    // Width override (a shared sensor flag).
    let (code, out, _) = fidnet(&["project", scan.to_str().unwrap(), "--width", "512"]);
    assert_eq!(code, 0);
    assert!(out.contains("64×512"), "{out}");
}

#[test]
fn bad_scans_fail_cleanly_naming_the_file() {
    let dir = common::temp_dir("cli-bad");
    let odd = dir.join("odd.bin");
    std::fs::write(&odd, [0u8; 17]).unwrap();
    assert_clean_failure(&["project", odd.to_str().unwrap()], "odd.bin");
    let empty = dir.join("empty.bin");
    std::fs::write(&empty, []).unwrap();
    assert_clean_failure(&["project", empty.to_str().unwrap()], "empty.bin");
    assert_clean_failure(
        &["project", dir.join("missing.bin").to_str().unwrap()],
        "missing.bin",
    );
    let pcd = dir.join("weird.pcd");
    std::fs::write(&pcd, "VERSION .7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n").unwrap();
    assert_clean_failure(&["project", pcd.to_str().unwrap()], "weird.pcd");
    let ply = dir.join("noxyz.ply");
    std::fs::write(
        &ply,
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n1\n",
    )
    .unwrap();
    assert_clean_failure(&["project", ply.to_str().unwrap()], "noxyz.ply");
    // Only unusable points (origin, NaN): an error, not a panic.
    let zeros = dir.join("zeros.bin");
    let pts: Vec<f32> = vec![0.0, 0.0, 0.0, 0.0, f32::NAN, 1.0, 1.0, 0.0];
    std::fs::write(&zeros, bytemuck::cast_slice(&pts)).unwrap();
    assert_clean_failure(&["project", zeros.to_str().unwrap()], "zeros.bin");
    assert_clean_failure(
        &["project", odd.to_str().unwrap(), "--sensor", "hdl128"],
        "hdl128",
    );
}

#[test]
fn nan_points_give_a_warning_and_a_finite_tensor() {
    let dir = common::temp_dir("cli-nan");
    let scan = fidnet::scan::read_scan(&common::sample_scan(), None).unwrap();
    let mut pts: Vec<[f32; 4]> = scan.points[..5000].to_vec();
    pts.push([f32::NAN, 0.0, 0.0, 0.0]);
    pts.push([f32::INFINITY, 1.0, 0.0, 0.0]);
    pts.push([0.0, 0.0, 0.0, 0.0]);
    let path = dir.join("nan.bin");
    fidnet::scan::write_kitti_bin(&path, &pts).unwrap();
    let npy = dir.join("nan.npy");
    let (code, _, err) = fidnet(&[
        "project",
        path.to_str().unwrap(),
        "--save-input",
        npy.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("warning") && err.contains("nan.bin") && err.contains("3 of 5003"),
        "{err}"
    );
    let (_, data) = fidnet::npy::read_f32(&npy).unwrap();
    assert!(data.iter().all(|v| v.is_finite()));
}

#[test]
fn a_failed_write_keeps_the_existing_file() {
    let dir = common::temp_dir("cli-keep");
    let out = dir.join("keep.npy");
    std::fs::write(&out, b"precious").unwrap();
    let odd = dir.join("odd.bin");
    std::fs::write(&odd, [0u8; 17]).unwrap();
    assert_clean_failure(
        &[
            "project",
            odd.to_str().unwrap(),
            "--save-input",
            out.to_str().unwrap(),
        ],
        "odd.bin",
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"precious");
    // Writing into a directory path fails without leaving temporaries behind.
    let scan = common::sample_scan();
    assert_clean_failure(
        &[
            "project",
            scan.to_str().unwrap(),
            "--save-input",
            dir.to_str().unwrap(),
        ],
        dir.file_name().unwrap().to_str().unwrap(),
    );
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn info_prints_the_released_architecture() {
    let (code, out, err) = fidnet(&["info", "random"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("6054612 trainable"), "{out}");
    assert!(out.contains("FID concat 1024 channels"), "{out}");
    let dir = common::temp_dir("cli-info");
    let junk = dir.join("junk.safetensors");
    std::fs::write(&junk, b"definitely not weights").unwrap();
    assert_clean_failure(&["info", junk.to_str().unwrap()], "junk.safetensors");
}
