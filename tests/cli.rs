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

/// The number after `name` on the line of `out` that starts with it (`filled     99545 pixels`).
fn field(out: &str, name: &str) -> u64 {
    let line = out
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name))
        .unwrap_or_else(|| panic!("no '{name}' line in {out}"));
    line.split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("'{name}' line has no count: {line}"))
}

/// The percentage after `after` in `line` (`… present classes 87.12 %`).
fn percent_after(line: &str, after: &str) -> f64 {
    line.split(after)
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .map(|v| v.trim_end_matches('%'))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no percentage after '{after}' in {line}"))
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
    // The counts against the authors' input pipeline (tests/fixtures/sample_input_reference.npy,
    // made by weights_tools/reference_input.py): channel 4 is range/80 before hole filling, −1/80
    // where no point landed. Every point of this scan is projected (the rows are clamped).
    let points = std::fs::metadata(&scan).unwrap().len() / 16;
    let (ref_shape, reference) = fidnet::io::npy::read_f32(&common::repo_path(
        "tests/fixtures/sample_input_reference.npy",
    ))
    .unwrap();
    let hw = ref_shape[1] * ref_shape[2];
    let filled = reference[4 * hw..5 * hw]
        .iter()
        .filter(|&&v| v > 0.0)
        .count() as u64;
    assert_eq!(field(&out, "points"), points, "{out}");
    assert_eq!(field(&out, "filled"), filled, "{out}");
    assert_eq!(field(&out, "shared"), points - filled, "{out}");
    let (shape, data) = fidnet::io::npy::read_f32(&npy).unwrap();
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
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let mut pts: Vec<[f32; 4]> = scan.points[..5000].to_vec();
    pts.push([f32::NAN, 0.0, 0.0, 0.0]);
    pts.push([f32::INFINITY, 1.0, 0.0, 0.0]);
    pts.push([0.0, 0.0, 0.0, 0.0]);
    let path = dir.join("nan.bin");
    fidnet::io::scan::write_kitti_bin(&path, &pts).unwrap();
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
    let (_, data) = fidnet::io::npy::read_f32(&npy).unwrap();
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

fn demo_weights() -> String {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/demo_w4.safetensors")
        .to_string_lossy()
        .into_owned()
}

#[test]
fn segment_writes_labels_pictures_and_evaluates_the_demo_model() {
    let out = common::temp_dir("cli-segment");
    let scan = common::sample_scan();
    let logits = out.join("logits.npy");
    let (code, stdout, err) = fidnet(&[
        "segment",
        scan.to_str().unwrap(),
        "--device",
        "cpu",
        "--weights",
        &demo_weights(),
        "--out",
        out.to_str().unwrap(),
        "--png",
        "--ply",
        "--save-logits",
        logits.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let labels = fidnet::io::scan::read_labels(&out.join("000000.label")).unwrap();
    assert_eq!(labels.len(), 124_668);
    // Original SemanticKITTI ids (learning map inverse), instance 0.
    assert!(labels
        .iter()
        .all(|&l| fidnet::classes::LEARNING_MAP_INV.contains(&(l as u16)) && l >> 16 == 0));
    for f in [
        "000000.png",
        "000000_bev.png",
        "000000_compare.png",
        "000000.ply",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let (shape, _) = fidnet::io::npy::read_f32(&logits).unwrap();
    assert_eq!(shape, vec![20, 64, 2048]);
    // The demo model card's figure: ≥ 85 % mean IoU over the classes present in its training frame.
    let line = stdout
        .lines()
        .find(|l| l.contains("present classes"))
        .expect("evaluation printed");
    let pct = percent_after(line, "present classes");
    assert!(pct >= 85.0, "{line}");
    // `fidnet eval` on the written file agrees.
    let (code, ev, err) = fidnet(&[
        "eval",
        "--gt",
        common::sample_labels().to_str().unwrap(),
        "--pred",
        out.join("000000.label").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let ev_line = ev
        .lines()
        .find(|l| l.contains("present classes"))
        .unwrap_or_else(|| panic!("eval printed no mean: {ev}"));
    // Both print two decimals of the same value.
    assert!(
        (percent_after(ev_line, "present classes") - pct).abs() < 0.006,
        "{line} / {ev_line}"
    );
}

#[test]
fn segment_a_sequence_folder_writes_the_official_layout() {
    let root = common::temp_dir("cli-sequence");
    let seq = root.join("dataset/sequences/08");
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    std::fs::create_dir_all(seq.join("labels")).unwrap();
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let labels = fidnet::io::scan::read_labels(&common::sample_labels()).unwrap();
    // Two frames: the sample and its first 60,000 points.
    fidnet::io::scan::write_kitti_bin(&seq.join("velodyne/000000.bin"), &scan.points).unwrap();
    fidnet::io::scan::write_labels(&seq.join("labels/000000.label"), &labels).unwrap();
    fidnet::io::scan::write_kitti_bin(&seq.join("velodyne/000001.bin"), &scan.points[..60_000])
        .unwrap();
    fidnet::io::scan::write_labels(&seq.join("labels/000001.label"), &labels[..60_000]).unwrap();
    let out = root.join("out");
    let (code, stdout, err) = fidnet(&[
        "segment",
        seq.to_str().unwrap(),
        "--device",
        "cpu",
        "--weights",
        &demo_weights(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("2 scans"), "{stdout}");
    let preds = out.join("sequences/08/predictions");
    assert_eq!(
        fidnet::io::scan::read_labels(&preds.join("000000.label"))
            .unwrap()
            .len(),
        124_668
    );
    assert_eq!(
        fidnet::io::scan::read_labels(&preds.join("000001.label"))
            .unwrap()
            .len(),
        60_000
    );
    let (code, ev, err) = fidnet(&[
        "eval",
        "--gt",
        seq.to_str().unwrap(),
        "--pred",
        preds.to_str().unwrap(),
        "--json",
        root.join("eval.json").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(ev.contains("mIoU"), "{ev}");
    assert!(std::fs::read_to_string(root.join("eval.json"))
        .unwrap()
        .contains("miou"));
    // A ground-truth file whose count does not match its scan is an error naming both files.
    fidnet::io::scan::write_labels(&seq.join("labels/000001.label"), &labels[..50_000]).unwrap();
    let (code, _, err) = fidnet(&[
        "segment",
        seq.to_str().unwrap(),
        "--device",
        "cpu",
        "--weights",
        &demo_weights(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains("000001.label") && err.contains("000001.bin"),
        "{err}"
    );
    // Predictions written over the ground truth are refused (on a copy, so a bug cannot hurt the sample).
    let copy = root.join("copy");
    std::fs::create_dir_all(&copy).unwrap();
    std::fs::copy(common::sample_scan(), copy.join("000000.bin")).unwrap();
    std::fs::copy(common::sample_labels(), copy.join("000000.label")).unwrap();
    let (code, _, err) = fidnet(&[
        "segment",
        copy.join("000000.bin").to_str().unwrap(),
        "--device",
        "cpu",
        "--weights",
        &demo_weights(),
        "--out",
        copy.to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("ground truth"), "{err}");
    assert_eq!(
        std::fs::read(copy.join("000000.label")).unwrap(),
        std::fs::read(common::sample_labels()).unwrap()
    );
}

#[test]
fn segment_refuses_bad_weights_and_settings() {
    let scan = common::sample_scan();
    assert_clean_failure(
        &[
            "segment",
            scan.to_str().unwrap(),
            "--device",
            "cpu",
            "--weights",
            "/nonexistent/w.safetensors",
        ],
        "/nonexistent/w.safetensors",
    );
    assert_clean_failure(
        &[
            "segment",
            scan.to_str().unwrap(),
            "--device",
            "cpu",
            "--weights",
            &demo_weights(),
            "--post",
            "crf",
        ],
        "crf",
    );
    assert_clean_failure(
        &[
            "segment",
            scan.to_str().unwrap(),
            "--device",
            "cpu",
            "--weights",
            &demo_weights(),
            "--post",
            "knn",
            "--knn-search",
            "4",
        ],
        "search",
    );
}

/// `--precision` names what the device can do: f16 is GPU storage, bf16 the CPU's matrix units
/// (asked for explicitly, never a fallback), and a CPU without them is an error.
#[test]
fn precision_must_suit_the_device() {
    let scan = common::sample_scan();
    let scan = scan.to_str().unwrap();
    let out = common::temp_dir("cli-precision");
    let out = out.to_str().unwrap();
    let segment = |device: &'static str, precision: &'static str| {
        let args = [
            "segment",
            scan,
            "--device",
            device,
            "--precision",
            precision,
        ];
        [&args[..], &["--weights", "demo", "--out", out, "--no-eval"]].concat()
    };
    assert_clean_failure(&segment("cpu", "f16"), "f16");
    assert_clean_failure(&segment("gpu", "bf16"), "bf16");
    assert_clean_failure(&segment("auto", "bf16"), "--device cpu");
    let reference = [
        &segment("cpu", "bf16")[..],
        &["--cpu-executor", "reference"],
    ]
    .concat();
    match fidnet::cpu::Bf16Kernel::best() {
        Some(kernel) => {
            assert_clean_failure(&reference, "reference");
            let (code, stdout, err) = fidnet(&segment("cpu", "bf16"));
            assert_eq!(code, 0, "{err}");
            assert!(stdout.contains(kernel.name()), "{stdout}");
        }
        None => {
            eprintln!("SKIPPED the bf16 run: this CPU has neither AMX-BF16 nor AVX512-BF16");
            assert_clean_failure(&segment("cpu", "bf16"), "AVX512-BF16");
        }
    }
}

/// Runs the binary with `dir` as its working directory (no `data/` folder there).
fn fidnet_in(dir: &std::path::Path, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run fidnet");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn segment_outside_a_checkout_uses_the_embedded_demo_model() {
    // A directory with only a copy of the scan: the default weights must come from the binary itself,
    // and give exactly what the demo weight file gives.
    let dir = common::temp_dir("cli-installed");
    std::fs::copy(common::sample_scan(), dir.join("scan.bin")).unwrap();
    let (code, out, err) = fidnet_in(
        &dir,
        &[
            "segment", "scan.bin", "--device", "cpu", "--out", "embedded",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("model      demo"), "{out}");
    let (code, _, err) = fidnet_in(
        &dir,
        &[
            "segment",
            "scan.bin",
            "--device",
            "cpu",
            "--weights",
            &demo_weights(),
            "--out",
            "file",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let embedded = fidnet::io::scan::read_labels(&dir.join("embedded/scan.label")).unwrap();
    let file = fidnet::io::scan::read_labels(&dir.join("file/scan.label")).unwrap();
    assert_eq!(embedded.len(), 124_668);
    assert_eq!(embedded, file);
    // No scan given and no bundled sample under the working directory: a clear error, not a path of
    // the build machine.
    let (code, _, err) = fidnet_in(&dir, &["bench", "--cpu", "--iters", "1"]);
    assert_ne!(code, 0);
    assert!(err.contains("name a scan"), "{err}");
}

/// `fidnet segment` on PCD `DATA binary_compressed`: the sample written as a compressed PCD (field
/// after field, LZF literal runs, written here) labels as the `.bin`; and a shared scan vector
/// compressed by `tests/scan_vectors/generate.py` (greedy LZF, padding and multi-count fields, a ring)
/// labels as the same cloud in `binary` and `ascii`.
#[test]
fn segment_reads_pcd_binary_compressed() {
    let out = common::temp_dir("cli-compressed");
    let segment = |scan: &std::path::Path, name: &str| {
        let dir = out.join(name);
        let (code, _, err) = fidnet(&[
            "segment",
            scan.to_str().unwrap(),
            "--device",
            "cpu",
            "--weights",
            &demo_weights(),
            "--out",
            dir.to_str().unwrap(),
            "--no-eval",
        ]);
        assert_eq!(code, 0, "{}: {err}", scan.display());
        // The one .label written (named after the scan).
        let labels: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "label"))
            .collect();
        assert_eq!(labels.len(), 1, "{labels:?}");
        std::fs::read(&labels[0]).unwrap()
    };
    // The sample as a compressed PCD: x, y, z, intensity (F4), each field's values in a block.
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let mut raw = Vec::new();
    for k in 0..4 {
        scan.points
            .iter()
            .for_each(|p| raw.extend_from_slice(&p[k].to_le_bytes()));
    }
    // LZF literal runs: a control byte (length − 1, below 32), then that many bytes.
    let mut lzf = Vec::new();
    for run in raw.chunks(32) {
        lzf.push(run.len() as u8 - 1);
        lzf.extend_from_slice(run);
    }
    let n = scan.points.len();
    let mut pcd = format!(
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\n\
         HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary_compressed\n"
    )
    .into_bytes();
    pcd.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
    pcd.extend_from_slice(&(raw.len() as u32).to_le_bytes());
    pcd.extend_from_slice(&lzf);
    let pcd_path = out.join("000000.pcd");
    std::fs::write(&pcd_path, &pcd).unwrap();
    let from_bin = segment(&common::sample_scan(), "bin");
    assert_eq!(from_bin.len(), 4 * 124_668);
    assert!(
        segment(&pcd_path, "pcd") == from_bin,
        "the compressed PCD labels differ from the .bin's"
    );
    // A generated vector in its three encodings.
    let vectors = common::repo_path("tests/scan_vectors/pcd");
    let stem = "padding_multicount_ring";
    let ascii = segment(&vectors.join(format!("{stem}.ascii.pcd")), "ascii");
    assert_eq!(ascii.len(), 4 * 40);
    for data in ["binary", "compressed", "compressed_literal"] {
        let got = segment(&vectors.join(format!("{stem}.{data}.pcd")), data);
        assert!(got == ascii, "{stem}.{data}.pcd labels differ from ascii's");
    }
}

/// `FIDNET_CPU_PATH` forces a vector path this CPU runs (the header names it); an unknown value or
/// a path the CPU lacks is a clear error, never an illegal instruction.
#[test]
fn cpu_path_variable_is_validated() {
    use fidnet::cpu::fast::simd::Level;
    let scan = common::sample_scan();
    let out = common::temp_dir("cli-cpu-path");
    let segment = |path: &str| {
        let args = ["segment", scan.to_str().unwrap(), "--device", "cpu"];
        let rest = [
            "--weights",
            "demo",
            "--no-eval",
            "--out",
            out.to_str().unwrap(),
        ];
        let o = Command::new(env!("CARGO_BIN_EXE_fidnet"))
            .env("FIDNET_CPU_PATH", path)
            .args(args.iter().chain(&rest))
            .output()
            .expect("run fidnet");
        let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
        (
            o.status.code().unwrap_or(-1),
            text(&o.stdout),
            text(&o.stderr),
        )
    };
    for bad in ["avx1024", "AVX2 ", ""] {
        let (code, _, err) = segment(bad);
        assert_ne!(code, 0, "FIDNET_CPU_PATH={bad:?} should fail");
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains("FIDNET_CPU_PATH"), "{bad:?}: {err}");
    }
    for level in Level::ALL {
        let (code, stdout, err) = segment(level.name());
        match level.lacks() {
            Some(missing) => {
                assert_ne!(code, 0, "{}: this CPU lacks {missing}", level.name());
                assert!(!err.contains("panicked"), "{err}");
                assert!(err.contains(missing), "{}: {err}", level.name());
            }
            None => {
                assert_eq!(code, 0, "{}: {err}", level.name());
                let kernels = format!("{} kernels", level.describe());
                assert!(stdout.contains(&kernels), "{}: {stdout}", level.name());
            }
        }
    }
}
