//! Hostile inputs (issue 13): every case builds the input it is about and checks the outcome — a clear
//! error naming the file and the problem with a non-zero exit, or a warning and a defined result —
//! and that no input file is changed.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fidnet::gpu::GpuContext;
use fidnet::model::random::{random_state_dict, Topology};
use fidnet::model::weights::write_safetensors;

type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

/// Runs the binary with a time limit; (exit code, stdout, stderr).
fn fidnet(args: &[&str]) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run fidnet");
    let start = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("fidnet {args:?} did not finish within 120 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Fails with a message containing every needle, without a panic.
fn assert_refused(args: &[&str], needles: &[&str]) -> String {
    let (code, _, err) = fidnet(args);
    assert_ne!(code, 0, "{args:?} should fail; stderr: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: stderr lacks '{n}': {err}");
    }
    err
}

fn sample_points() -> Vec<[f32; 4]> {
    fidnet::io::scan::read_scan(&common::sample_scan(), None)
        .unwrap()
        .points
}

fn segment_cpu(scan: &Path, out: &Path, extra: &[&str]) -> (i32, String, String) {
    let mut args = vec![
        "segment",
        s(scan),
        "--device",
        "cpu",
        "--width",
        "512",
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    fidnet(&args)
}

fn read_labels(p: &Path) -> Vec<u32> {
    fidnet::io::scan::read_labels(p).unwrap()
}

/// 100 points with a NaN, ±inf or 1e38 intensity: a warning with the count, and exactly the labels of
/// the same scan with those intensities set to 0 (never all 0).
fn bad_intensities_are_zeroed_with_a_warning() {
    let dir = common::temp_dir("hostile-intensity");
    let mut pts = sample_points();
    let clean = dir.join("clean.bin");
    let mut zeroed = pts.clone();
    for (k, v) in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e38]
        .iter()
        .enumerate()
    {
        for i in (k * 25..(k + 1) * 25).map(|i| i * 1000) {
            pts[i][3] = *v;
            zeroed[i][3] = 0.0;
        }
    }
    fidnet::io::scan::write_kitti_bin(&clean, &zeroed).unwrap();
    let bad = dir.join("bad.bin");
    fidnet::io::scan::write_kitti_bin(&bad, &pts).unwrap();
    let (code, _, err) = segment_cpu(&bad, &dir.join("out"), &[]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("100 of 124668 points have a non-finite"),
        "{err}"
    );
    let (code, _, err) = segment_cpu(&clean, &dir.join("out"), &[]);
    assert_eq!(code, 0, "{err}");
    let got = read_labels(&dir.join("out/bad.label"));
    assert_eq!(got, read_labels(&dir.join("out/clean.label")));
    assert!(got.iter().filter(|&&l| l != 0).count() > 100_000);
}

/// The same on the GPU: its labels equal the CPU's for the scan with the bad intensities.
fn bad_intensities_on_the_gpu_match_the_cpu(_ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let dir = common::temp_dir("hostile-intensity-gpu");
    let mut pts = sample_points();
    for i in 0..100 {
        pts[i * 1000][3] = if i % 2 == 0 { f32::NAN } else { 1e38 };
    }
    let bad = dir.join("bad.bin");
    fidnet::io::scan::write_kitti_bin(&bad, &pts).unwrap();
    let (code, _, err) = segment_cpu(&bad, &dir.join("cpu"), &[]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = fidnet(&[
        "segment",
        s(&bad),
        "--device",
        "gpu",
        "--width",
        "512",
        "--out",
        s(&dir.join("gpu")),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("100 of 124668 points"), "{err}");
    assert_eq!(
        read_labels(&dir.join("gpu/bad.label")),
        read_labels(&dir.join("cpu/bad.label"))
    );
}

/// `fidnet segment` on the GPU follows the tune cache it is given (no "no tuned kernel" note once
/// `fidnet tune` has measured the model's shapes, labels as with the default kernels), and a damaged
/// cache is ignored with a note instead of failing the run.
fn segment_follows_the_tune_cache_and_survives_a_damaged_one(_ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let dir = common::temp_dir("hostile-tune-cache");
    let scan = common::sample_scan();
    let size = ["--height", "8", "--width", "256"];
    let cache = dir.join("tune.tsv");
    let mut tune = vec!["tune", "--weights", "demo", "--tune-cache", s(&cache)];
    tune.extend(size);
    let (code, _, err) = fidnet(&tune);
    assert_eq!(code, 0, "{err}");
    let segment = |out: &str, cache: &Path| {
        let out = dir.join(out);
        let mut args = vec!["segment", s(&scan), "--device", "gpu", "--no-eval"];
        args.extend(size);
        args.extend(["--tune-cache", s(cache), "--out", s(&out)]);
        let (code, _, err) = fidnet(&args);
        assert_eq!(code, 0, "{err}");
        (err, read_labels(&out.join("000000.label")))
    };
    let (err, tuned) = segment("tuned", &cache);
    assert!(!err.contains("no tuned kernel"), "{err}");
    let (err, plain) = segment("plain", &dir.join("missing.tsv"));
    assert!(err.contains("have no tuned kernel"), "{err}");
    // The variants round differently (≤ 1e-6 relative), so a near-tie may flip a point or two.
    let same = tuned.iter().zip(&plain).filter(|(a, b)| a == b).count();
    assert!(
        same * 1000 >= plain.len() * 999,
        "{same} of {} labels equal",
        plain.len()
    );
    let damaged = dir.join("damaged.tsv");
    std::fs::write(&damaged, b"not a tune cache\n\0\xff").unwrap();
    let (err, labels) = segment("damaged", &damaged);
    assert!(err.contains("ignoring the tune cache"), "{err}");
    assert_eq!(labels, plain);
    // A FIFO as the cache would block a plain read: it is refused from its metadata.
    let fifo = dir.join("fifo.tsv");
    if Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        let (err, labels) = segment("fifo", &fifo);
        assert!(err.contains("not a regular file"), "{err}");
        assert_eq!(labels, plain);
    } else {
        eprintln!("SKIPPED fifo case: mkfifo is not available");
    }
}

/// `--tune-budget`: a run that meets untuned shapes tunes them and stores the choices, so the next
/// run is tuned (no "no tuned kernel" note) with the same labels; a damaged cache is left byte for
/// byte as it was, the run going on with the default rule.
fn segment_tunes_on_first_use_within_its_budget(_ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let dir = common::temp_dir("hostile-tune-budget");
    let scan = common::sample_scan();
    let segment = |out: &str, cache: &Path, budget: &str| {
        let out = dir.join(out);
        let mut args = vec!["segment", s(&scan), "--device", "gpu", "--no-eval"];
        args.extend(["--height", "8", "--width", "256", "--weights", "demo"]);
        args.extend([
            "--tune-cache",
            s(cache),
            "--tune-budget",
            budget,
            "--out",
            s(&out),
        ]);
        let (code, _, err) = fidnet(&args);
        assert_eq!(code, 0, "{err}");
        (err, read_labels(&out.join("000000.label")))
    };
    let cache = dir.join("tune.tsv");
    let (err, first) = segment("first", &cache, "600");
    assert!(err.contains("untuned layer shapes in"), "{err}");
    assert!(!err.contains("left for the next run"), "{err}");
    assert!(cache.is_file(), "{err}");
    let (err, second) = segment("second", &cache, "0");
    assert!(
        !err.contains("no tuned kernel") && !err.contains("tuning"),
        "{err}"
    );
    assert_eq!(first, second);
    let damaged = dir.join("damaged.tsv");
    let bytes = b"not a tune cache\n\0\xff";
    std::fs::write(&damaged, bytes).unwrap();
    let (err, _) = segment("damaged", &damaged, "600");
    assert!(err.contains("not tuning on first use"), "{err}");
    assert_eq!(std::fs::read(&damaged).unwrap(), bytes);
}

fn demo_tensors() -> Tensors {
    let wf = fidnet::model::weights::WeightFile::load(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/demo_w4.safetensors"),
    )
    .unwrap();
    wf.tensors
        .into_iter()
        .map(|(k, t)| (k, t.shape, t.data))
        .collect()
}

fn set(t: &mut Tensors, name: &str, f: impl Fn(&mut Vec<usize>, &mut Vec<f32>)) {
    let e = t.iter_mut().find(|e| e.0 == name).expect(name);
    f(&mut e.1, &mut e.2);
}

fn write(dir: &Path, name: &str, t: &Tensors) -> PathBuf {
    let p = dir.join(name);
    write_safetensors(&p, t, "F32").unwrap();
    p
}

/// Finite weights whose BatchNorm folding overflows f32 are refused at load, naming the layer; finite
/// folded weights whose activations overflow are an error naming the scan and the first stage.
fn weights_that_overflow_are_errors_not_zero_labels() {
    let dir = common::temp_dir("hostile-bn");
    let mut t = demo_tensors();
    set(&mut t, "backend.layer2.0.bn1.weight", |_, d| d[0] = 3e38);
    set(&mut t, "backend.layer2.0.bn1.running_var", |_, d| {
        d[0] = 0.0
    });
    let folded = write(&dir, "fold.safetensors", &t);
    let out = dir.join("out");
    let err = assert_refused(
        &[
            "segment",
            s(&common::sample_scan()),
            "--device",
            "cpu",
            "--weights",
            s(&folded),
            "--out",
            s(&out),
        ],
        &["fold.safetensors", "backend.layer2.0.conv1", "non-finite"],
    );
    assert!(err.contains("BatchNorm"), "{err}");
    let huge = overflowing_weights(&dir);
    assert_refused(
        &[
            "segment",
            s(&common::sample_scan()),
            "--device",
            "cpu",
            "--width",
            "512",
            "--weights",
            s(&huge),
            "--out",
            s(&out),
        ],
        &["000000.bin", "non-finite", "layer3", "no labels written"],
    );
    assert!(!out.join("000000.label").exists());
}

/// Demo weights whose folded values are finite (≈1e20 in two consecutive layers of layer3) but whose
/// product overflows f32 in the activations.
fn overflowing_weights(dir: &Path) -> PathBuf {
    let mut t = demo_tensors();
    for conv in [
        "backend.layer3.0.conv1.weight",
        "backend.layer3.0.conv2.weight",
    ] {
        set(&mut t, conv, |_, d| d.iter_mut().for_each(|v| *v *= 1e20));
    }
    write(dir, "huge.safetensors", &t)
}

/// On the GPU the argmax flags non-finite logits: the same error as on the CPU, no labels written.
fn non_finite_logits_on_the_gpu_are_an_error(_ctx: &GpuContext) {
    let _lock = common::gpu_lock();
    let dir = common::temp_dir("hostile-nonfinite-gpu");
    let huge = overflowing_weights(&dir);
    let out = dir.join("out");
    let scan = common::sample_scan();
    assert_refused(
        &[
            "segment",
            s(&scan),
            "--device",
            "gpu",
            "--width",
            "512",
            "--weights",
            s(&huge),
            "--out",
            s(&out),
        ],
        &["000000.bin", "non-finite", "layer3", "no labels written"],
    );
    assert!(!out.join("000000.label").exists());
}

/// A model with 1 or 300 classes is refused when it is loaded, naming the file and the count.
fn class_counts_other_than_20_are_refused_at_load() {
    let dir = common::temp_dir("hostile-classes");
    for classes in [1usize, 300] {
        let topo = Topology {
            classes,
            ..Topology::narrow(16)
        };
        let p = write(
            &dir,
            &format!("c{classes}.safetensors"),
            &random_state_dict(&topo, 1),
        );
        let t = Instant::now();
        assert_refused(
            &[
                "segment",
                s(&common::sample_scan()),
                "--device",
                "cpu",
                "--weights",
                s(&p),
                "--out",
                s(&dir),
            ],
            &[
                &format!("c{classes}.safetensors"),
                &format!("outputs {classes} classes"),
            ],
        );
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "refused only after running"
        );
    }
}

/// A stem wider than fidnet runs is refused from the shapes, before any activation is allocated.
fn too_wide_a_model_is_refused() {
    let dir = common::temp_dir("hostile-wide");
    let topo = Topology {
        stem: [8, 8, 8, 4096],
        ..Topology::narrow(32)
    };
    let p = write(&dir, "wide.safetensors", &random_state_dict(&topo, 2));
    assert_refused(
        &["info", s(&p)],
        &["wide.safetensors", "4096 channels", "2048"],
    );
}

fn bad_field_of_view_and_flags_are_refused() {
    let scan = common::sample_scan();
    for (up, down) in [("-25", "3"), ("3", "3"), ("3", "-400"), ("nan", "-25")] {
        assert_refused(
            &["project", s(&scan), "--fov-up", up, "--fov-down", down],
            &["field of view"],
        );
    }
    let out = common::temp_dir("hostile-flags");
    for search in ["301", "1000001", "4"] {
        assert_refused(
            &[
                "segment",
                s(&scan),
                "--device",
                "cpu",
                "--post",
                "knn",
                "--knn-search",
                search,
                "--out",
                s(&out),
            ],
            &["search window"],
        );
    }
    assert_refused(
        &["bench", s(&scan), "--cpu", "--iters", "100000000"],
        &["iters"],
    );
    assert_refused(&["project", s(&scan), "--width", "100000"], &["image size"]);
}

/// Outputs are never written over inputs: the scan, its ground truth, the weights.
fn outputs_never_replace_inputs() {
    let dir = common::temp_dir("hostile-overwrite");
    let scan = dir.join("scan.ply");
    let pts = sample_points();
    let labels: Vec<u32> = vec![40; pts.len()];
    fidnet::tools::viz::write_ply(&scan, &pts, &vec![9; pts.len()]).unwrap();
    let before = std::fs::read(&scan).unwrap();
    assert_refused(
        &[
            "segment",
            s(&scan),
            "--device",
            "cpu",
            "--out",
            s(&dir),
            "--ply",
        ],
        &["scan.ply", "refusing to write there"],
    );
    assert_eq!(std::fs::read(&scan).unwrap(), before);
    let bin = dir.join("000000.bin");
    std::fs::copy(common::sample_scan(), &bin).unwrap();
    let gt = dir.join("000000.label");
    fidnet::io::scan::write_labels(&gt, &labels).unwrap();
    let gt_before = std::fs::read(&gt).unwrap();
    // The predictions, the logits, a report or the input tensor written over an input.
    assert_refused(
        &["segment", s(&bin), "--device", "cpu", "--out", s(&dir)],
        &["000000.label", "refusing"],
    );
    assert_refused(
        &[
            "segment",
            s(&bin),
            "--device",
            "cpu",
            "--out",
            s(&dir.join("o")),
            "--save-logits",
            s(&bin),
        ],
        &["000000.bin", "refusing"],
    );
    assert_refused(
        &["eval", "--gt", s(&gt), "--pred", s(&gt), "--json", s(&gt)],
        &["000000.label", "refusing"],
    );
    assert_refused(
        &["project", s(&bin), "--save-input", s(&bin)],
        &["refusing"],
    );
    // Through a symbolic link to the scan.
    #[cfg(unix)]
    {
        let link = dir.join("link.npy");
        std::os::unix::fs::symlink(&bin, &link).unwrap();
        assert_refused(
            &["project", s(&bin), "--save-input", s(&link)],
            &["refusing", "000000.bin"],
        );
    }
    assert_eq!(std::fs::read(&gt).unwrap(), gt_before);
    assert_eq!(
        std::fs::read(&bin).unwrap(),
        std::fs::read(common::sample_scan()).unwrap()
    );
}

/// Scans that would write the same `.label` are an error listing them, before anything is written.
fn colliding_outputs_are_an_error_listing_the_inputs() {
    let dir = common::temp_dir("hostile-collide");
    let (a, b) = (dir.join("a"), dir.join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let pts = sample_points();
    fidnet::io::scan::write_kitti_bin(&a.join("000000.bin"), &pts[..5000]).unwrap();
    fidnet::io::scan::write_kitti_bin(&b.join("000000.bin"), &pts[5000..10000]).unwrap();
    let out = dir.join("out");
    let err = assert_refused(
        &["segment", s(&a), s(&b), "--device", "cpu", "--out", s(&out)],
        &[
            "2 inputs would write this output",
            "a/000000.bin",
            "b/000000.bin",
        ],
    );
    assert!(err.contains("000000.label"), "{err}");
    assert!(!out.exists(), "nothing may be written");
}

/// A temporary file left by an interrupted write (its process gone) is removed by the next run; a
/// file that only looks like one (the scheme before the `fidnet-` marker, a hard link, or one given
/// as the run's input) is never touched.
fn stale_temporary_files_are_removed() {
    let dir = common::temp_dir("hostile-stale");
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let dead_pid = (4_000_000..4_194_304u32)
        .find(|p| !Path::new(&format!("/proc/{p}")).exists())
        .unwrap();
    let stale = out.join(format!(".000000.label.fidnet-{dead_pid}-0.tmp"));
    std::fs::write(&stale, b"partial").unwrap();
    let user_file = out.join(".notes.txt.1.tmp");
    std::fs::write(&user_file, b"mine").unwrap();
    let old_scheme = out.join(format!(".x.label.{dead_pid}.tmp"));
    std::fs::write(&old_scheme, b"a user's").unwrap();
    let keep = dir.join("keep.bin");
    std::fs::write(&keep, b"linked").unwrap();
    let linked = out.join(format!(".y.label.fidnet-{dead_pid}-3.tmp"));
    std::fs::hard_link(&keep, &linked).unwrap();
    let (code, _, err) = segment_cpu(&common::sample_scan(), &out, &[]);
    assert_eq!(code, 0, "{err}");
    assert!(!stale.exists(), "stale temporary file left");
    assert!(user_file.exists(), "a file that is not ours was removed");
    assert!(old_scheme.exists(), "a name without the marker was removed");
    assert!(linked.exists(), "a hard link was removed");
    assert!(err.contains("removed 1 temporary file"), "{err}");
}

/// A scan named exactly like a stale temporary file of a dead process, given as the input of a run
/// into its own folder, is read and segmented, not deleted (it used to be deleted before it was read).
fn an_input_named_like_a_stale_temporary_file_is_kept() {
    let dir = common::temp_dir("hostile-stale-input");
    let dead_pid = (4_000_000..4_194_304u32)
        .find(|p| !Path::new(&format!("/proc/{p}")).exists())
        .unwrap();
    let pts = sample_points();
    for (k, name) in [
        format!(".000000.label.fidnet-{dead_pid}-0.tmp"),
        format!(".000000.label.{dead_pid}.tmp"),
    ]
    .iter()
    .enumerate()
    {
        let dir = dir.join(k.to_string());
        std::fs::create_dir_all(&dir).unwrap();
        let scan = dir.join(name);
        fidnet::io::scan::write_kitti_bin(&scan, &pts[..20_000]).unwrap();
        let before = std::fs::read(&scan).unwrap();
        let (code, _, err) = segment_cpu(&scan, &dir, &["--format", "bin"]);
        assert_eq!(code, 0, "{name}: {err}");
        assert_eq!(
            std::fs::read(&scan).unwrap(),
            before,
            "{name}: input changed"
        );
        let label = fidnet::io::output::label_path(&scan, &dir);
        assert_eq!(read_labels(&label).len(), 20_000, "{name}");
        assert!(!err.contains("removed"), "{name}: {err}");
    }
}

/// A scan's outputs are written together: when its picture cannot be written (a folder has the
/// picture's name), its `.label` is not left behind either; the batch error says which scans'
/// outputs were written.
fn a_scan_that_fails_leaves_none_of_its_outputs() {
    let dir = common::temp_dir("hostile-scan-all-or-nothing");
    let scans = dir.join("scans");
    std::fs::create_dir_all(&scans).unwrap();
    let pts = sample_points();
    for (i, name) in ["a.bin", "b.bin"].iter().enumerate() {
        fidnet::io::scan::write_kitti_bin(&scans.join(name), &pts[i * 30_000..(i + 1) * 30_000])
            .unwrap();
    }
    let out = dir.join("out");
    std::fs::create_dir_all(out.join("b_bev.png")).unwrap();
    let (code, _, err) = segment_cpu(&scans, &out, &["--png"]);
    assert_ne!(code, 0);
    assert!(
        err.contains("1 of 2 scans failed")
            && err.contains(
                "the outputs of the other 1 scans were written, none of the failed ones'"
            ),
        "{err}"
    );
    assert_eq!(read_labels(&out.join("a.label")).len(), 30_000);
    assert!(out.join("a.png").is_file() && out.join("a_bev.png").is_file());
    assert!(!out.join("b.label").exists(), "b's label was left");
    assert!(!out.join("b.png").exists(), "b's picture was left");
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["a.label", "a.png", "a_bev.png", "b_bev.png"]);
}

/// A nuScenes scan whose ring counts to 199 under a 64-row sensor: an error with the count,
/// not label 0 for 68 % of the points; with `--projection spherical` the rings are not used.
fn rings_past_the_rows_are_an_error() {
    let dir = common::temp_dir("hostile-ring");
    let pts = sample_points();
    let n = 20_000;
    let mut bytes = vec![];
    for (i, p) in pts[..n].iter().enumerate() {
        for v in p {
            bytes.extend(v.to_le_bytes());
        }
        bytes.extend(((i % 200) as f32).to_le_bytes());
    }
    let scan = dir.join("s.pcd.bin");
    std::fs::write(&scan, &bytes).unwrap();
    let out = dir.join("out");
    // Of every 200 points, rings 64..=199 (136) are past the rows: 13,600 of 20,000.
    assert_refused(
        &[
            "segment",
            s(&scan),
            "--device",
            "cpu",
            "--width",
            "512",
            "--out",
            s(&out),
        ],
        &[
            "s.pcd.bin",
            "13600 of 20000 points have a ring value of 64 or more (largest 199)",
        ],
    );
    assert!(!out.join("s.label").exists());
    let (code, _, err) = segment_cpu(&scan, &out, &["--projection", "spherical"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(read_labels(&out.join("s.label")).len(), n);
}

/// Huge (sparse) scan and weight files are refused from their size before being read.
fn oversized_files_are_refused_before_reading() {
    let dir = common::temp_dir("hostile-size");
    let big = dir.join("big.bin");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(2 << 30)
        .unwrap();
    let t = Instant::now();
    assert_refused(&["project", s(&big)], &["big.bin", "exceeds the limit"]);
    let w = dir.join("big.safetensors");
    let f = std::fs::File::create(&w).unwrap();
    f.set_len(4 << 30).unwrap();
    assert_refused(&["info", s(&w)], &["big.safetensors", "exceeds the limit"]);
    // Under the size limit but with a lying 8-byte header: refused before the rest is read.
    let lie = dir.join("lie.safetensors");
    let f = std::fs::File::create(&lie).unwrap();
    f.set_len(512 << 20).unwrap();
    std::fs::write(&lie, u64::MAX.to_le_bytes()).unwrap();
    assert_refused(&["info", s(&lie)], &["lie.safetensors", "header length"]);
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "took {:?}",
        t.elapsed()
    );
}

/// A FIFO given as a scan or as weights is refused at once instead of blocking forever.
fn fifos_are_refused_without_blocking() {
    let dir = common::temp_dir("hostile-fifo");
    let fifo = dir.join("scan.bin");
    let ok = Command::new("mkfifo").arg(&fifo).status();
    if !ok.is_ok_and(|s| s.success()) {
        eprintln!("SKIPPED fifo case: mkfifo is not available");
        return;
    }
    assert_refused(&["project", s(&fifo)], &["scan.bin", "not a regular file"]);
    let w = dir.join("w.safetensors");
    Command::new("mkfifo").arg(&w).status().unwrap();
    assert_refused(&["info", s(&w)], &["w.safetensors", "not a regular file"]);
}

/// One unreadable scan in a folder is reported and skipped; the others are written; the exit is
/// non-zero with a summary. `--fail-fast` stops at the first failure.
fn a_batch_keeps_going_past_a_bad_scan() {
    let dir = common::temp_dir("hostile-batch");
    let scans = dir.join("scans");
    std::fs::create_dir_all(&scans).unwrap();
    let pts = sample_points();
    for (i, name) in ["a.bin", "b.bin", "c.bin"].iter().enumerate() {
        fidnet::io::scan::write_kitti_bin(&scans.join(name), &pts[i * 30_000..(i + 1) * 30_000])
            .unwrap();
    }
    std::fs::write(scans.join("b.bin"), [0u8; 17]).unwrap();
    let out = dir.join("out");
    let (code, _, err) = segment_cpu(&scans, &out, &[]);
    assert_ne!(code, 0);
    assert!(
        err.contains("b.bin") && err.contains("1 of 3 scans failed"),
        "{err}"
    );
    assert_eq!(read_labels(&out.join("a.label")).len(), 30_000);
    assert_eq!(read_labels(&out.join("c.label")).len(), 30_000);
    assert!(!out.join("b.label").exists());
    let out2 = dir.join("out2");
    let (code, _, err) = segment_cpu(&scans, &out2, &["--fail-fast"]);
    assert_ne!(code, 0);
    assert!(err.contains("b.bin"), "{err}");
    assert!(out2.join("a.label").exists() && !out2.join("c.label").exists());
}

test_main!(
    cpu: [
        bad_intensities_are_zeroed_with_a_warning,
        weights_that_overflow_are_errors_not_zero_labels,
        class_counts_other_than_20_are_refused_at_load,
        too_wide_a_model_is_refused,
        bad_field_of_view_and_flags_are_refused,
        outputs_never_replace_inputs,
        colliding_outputs_are_an_error_listing_the_inputs,
        stale_temporary_files_are_removed,
        an_input_named_like_a_stale_temporary_file_is_kept,
        a_scan_that_fails_leaves_none_of_its_outputs,
        rings_past_the_rows_are_an_error,
        oversized_files_are_refused_before_reading,
        fifos_are_refused_without_blocking,
        a_batch_keeps_going_past_a_bad_scan,
    ],
    gpu: [
        bad_intensities_on_the_gpu_match_the_cpu,
        non_finite_logits_on_the_gpu_are_an_error,
        segment_follows_the_tune_cache_and_survives_a_damaged_one,
        segment_tunes_on_first_use_within_its_budget,
    ],
);
