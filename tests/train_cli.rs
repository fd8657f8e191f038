//! `fidnet train` end to end on tiny data made from the bundled sample (`data/sample/000000.bin`
//! and its labels; a second scan of every other point), at 16×64 (16×256 where the authors' roll
//! needs room) with the demo architecture, so that a step takes a fraction of a second:
//!
//! - one SGD step at rate 1 without decay moves every weight by exactly the gradient that the
//!   library's backward gives for that batch, built here from the projection's definitions;
//! - a run killed between steps and resumed ends with the uninterrupted run's weights, bit for bit;
//! - the run's files (log, validation, checkpoints, picture) and `segment` reading its weights;
//! - bad input: a clear error naming the file, a non-zero exit, nothing lost.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use fidnet::classes::learning_map;
use fidnet::model::weights::WeightFile;
use fidnet::model::Network;
use fidnet::sensor::{Sensor, SensorOverrides};
use fidnet::stages::projection::{build_input, project};
use fidnet::train::batchnorm::BN_MOMENTUM;
use fidnet::train::loss::LossRecipe;
use fidnet::train::network::{loss_and_gradients, update_all_running_stats, Batch};
use fidnet::train::params::{params_from_weights, LayerParams};
use fidnet::train::Dims;

const SMALL: [&str; 4] = ["--height", "16", "--width", "64"];

fn fidnet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args(args)
        .output()
        .expect("run fidnet")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Runs `fidnet train ARGS` and asserts it succeeded.
fn train(args: &[&str]) -> String {
    let mut all = vec!["train"];
    all.extend_from_slice(args);
    let out = fidnet(&all);
    assert!(
        out.status.success(),
        "fidnet {all:?} failed:\n{}{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    text(&out.stdout)
}

/// Runs `fidnet train ARGS`, asserts a clean failure and returns its stderr.
fn train_fails(args: &[&str]) -> String {
    let mut all = vec!["train"];
    all.extend_from_slice(args);
    let out = fidnet(&all);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{all:?} should fail: {err}");
    assert!(!err.contains("panicked"), "{all:?} panicked: {err}");
    err
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A folder with `a.bin` (the sample) and `b.bin` (its every other point), each with its labels.
fn tiny_data(name: &str) -> PathBuf {
    let dir = common::temp_dir(name).join("data");
    std::fs::create_dir_all(&dir).unwrap();
    write_scan(&dir, "a", 1, 1.0);
    write_scan(&dir, "b", 2, 1.0);
    dir
}

/// `dir/NAME.bin` and `NAME.label`: every `step`-th point of the sample, coordinates × `scale`.
fn write_scan(dir: &Path, name: &str, step: usize, scale: f32) {
    let points = std::fs::read(common::sample_scan()).unwrap();
    let labels = std::fs::read(common::sample_labels()).unwrap();
    let mut p = vec![];
    let mut l = vec![];
    for (pt, lab) in points
        .chunks_exact(16)
        .zip(labels.chunks_exact(4))
        .step_by(step)
    {
        for (k, c) in pt.chunks_exact(4).enumerate() {
            let v = f32::from_le_bytes(c.try_into().unwrap());
            let v = if k < 3 { v * scale } else { v };
            p.extend_from_slice(&v.to_le_bytes());
        }
        l.extend_from_slice(lab);
    }
    std::fs::write(dir.join(format!("{name}.bin")), p).unwrap();
    std::fs::write(dir.join(format!("{name}.label")), l).unwrap();
}

/// Every file of a folder with its bytes (to show that a refused command changed nothing).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect()
}

/// Name → (shape, raw bytes) of every tensor of a file.
type Tensors = BTreeMap<String, (Vec<usize>, Vec<u8>)>;

/// Every tensor of a safetensors file, and its dtypes.
fn tensors(path: &Path) -> (Tensors, Vec<String>) {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out = BTreeMap::new();
    let mut dtypes = vec![];
    for (name, view) in st.tensors() {
        dtypes.push(format!("{:?}", view.dtype()));
        out.insert(name, (view.shape().to_vec(), view.data().to_vec()));
    }
    dtypes.sort();
    dtypes.dedup();
    (out, dtypes)
}

// ---- the step is the gradient --------------------------------------------------------------------

/// The batch of the sample at 16×64, from the projection's definitions (`docs/reference.md` §8.1):
/// labels where a point landed (`proj_idx ≥ 0`), weight range/100 where `proj_idx > 0`.
fn sample_batch(sensor: &Sensor) -> (Vec<f32>, Vec<u32>, Vec<f32>) {
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let raw = fidnet::io::scan::read_labels(&common::sample_labels()).unwrap();
    let p = project(&scan, sensor).unwrap();
    let input = build_input(&p, sensor, true).data;
    let labels = p
        .idx
        .iter()
        .map(|&i| {
            if i < 0 {
                0
            } else {
                learning_map(raw[i as usize] as u16)
            }
        })
        .collect();
    let mask = p
        .idx
        .iter()
        .zip(&p.range)
        .map(|(&i, &r)| if i > 0 { r / 100.0 } else { 0.0 })
        .collect();
    (input, labels, mask)
}

/// One SGD step at rate 1 without decay or augmentation on the 16×64 sample (plus `extra`
/// flags), from the demo weights: the run's folder.
fn sgd_step_run(name: &str, extra: &[&str]) -> PathBuf {
    let dir = common::temp_dir(name);
    let data = dir.join("data");
    std::fs::create_dir_all(&data).unwrap();
    write_scan(&data, "a", 1, 1.0);
    let run = dir.join("run");
    let weights = common::repo_path("data/demo_w4.safetensors");
    let mut args = vec![
        s(&data),
        "--out",
        s(&run),
        "--weights",
        s(&weights),
        "--optimizer",
        "sgd",
        "--lr",
        "1",
        "--weight-decay",
        "0",
        "--steps",
        "1",
        "--batch",
        "1",
        "--augment",
        "none",
        "--height",
        "16",
        "--width",
        "64",
    ];
    args.extend(extra);
    train(&args);
    run
}

/// The demo network, its weights, and the 16×64 sensor of [`sgd_step_run`].
fn demo_at_16x64() -> (Network, WeightFile, Vec<LayerParams<f32>>, Sensor) {
    let wf = WeightFile::load(&common::repo_path("data/demo_w4.safetensors")).unwrap();
    let net = Network::from_weights(&wf).unwrap();
    let params: Vec<LayerParams<f32>> = params_from_weights(&net, &wf).unwrap();
    let sensor = Sensor::preset("hdl64")
        .unwrap()
        .with_overrides(&SensorOverrides {
            height: Some(16),
            width: Some(64),
            ..Default::default()
        });
    (net, wf, params, sensor)
}

/// Whether `after` is `params` minus the gradient of `batch` (bit for bit), with the running
/// statistics of that batch; the first difference otherwise.
fn is_sgd_step(
    net: &Network,
    params: &[LayerParams<f32>],
    after: &[LayerParams<f32>],
    batch: &Batch<f32>,
) -> Result<usize, String> {
    let step = loss_and_gradients(net, params, batch, &LossRecipe::authors()).unwrap();
    let mut expected = params.to_vec();
    update_all_running_stats(&mut expected, &step.tape, BN_MOMENTUM).unwrap();
    let mut moved = 0usize;
    for (i, c) in net.convs.iter().enumerate() {
        let (mut p0, mut p1) = (params[i].clone(), after[i].clone());
        let grads = step.grads.layers[i].tensors();
        for ((w0, w1), g) in p0
            .trainable_mut()
            .into_iter()
            .zip(p1.trainable_mut())
            .zip(grads)
        {
            for k in 0..g.len() {
                // SGD at rate 1, no decay: final = init − gradient, one f32 subtraction.
                if w1[k].to_bits() != (w0[k] - g[k]).to_bits() {
                    return Err(format!(
                        "{} [{k}]: init {} final {} gradient {}",
                        c.name, w0[k], w1[k], g[k]
                    ));
                }
                moved += (w1[k] != w0[k]) as usize;
            }
        }
        let stats = |p: &LayerParams<f32>| {
            p.bn.as_ref()
                .map(|b| (b.running_mean.clone(), b.running_var.clone()))
        };
        if stats(&after[i]) != stats(&expected[i]) {
            return Err(format!("{}: running statistics", c.name));
        }
    }
    Ok(moved)
}

#[test]
fn one_sgd_step_at_rate_one_moves_every_weight_by_its_gradient() {
    let run = sgd_step_run("train-sgd", &[]);
    // The gradient of that batch through the library, apart from the command's loop.
    let (net, wf, params, sensor) = demo_at_16x64();
    let (input, labels, mask) = sample_batch(&sensor);
    let batch = Batch {
        input: &input,
        dims: Dims::new(1, 8, 16, 64),
        labels: &labels,
        mask: &mask,
    };
    let out = WeightFile::load(&run.join("final.safetensors")).unwrap();
    assert_eq!(
        out.dtype_summary(),
        "F32",
        "final weights are f32 (the input is f16)"
    );
    let shapes = |w: &WeightFile| -> Vec<(String, Vec<usize>)> {
        w.tensors
            .iter()
            .map(|(k, t)| (k.clone(), t.shape.clone()))
            .collect()
    };
    assert_eq!(shapes(&out), shapes(&wf), "the input's keys and shapes");
    let after: Vec<LayerParams<f32>> = params_from_weights(&net, &out).unwrap();
    let moved = is_sgd_step(&net, &params, &after, &batch).unwrap();
    assert!(moved > 300_000, "only {moved} weights moved");
}

/// Columns `start..start + width` of every `row`-long row of `v`, cut here apart from the library.
fn columns<T: Copy>(v: &[T], row: usize, start: usize, width: usize) -> Vec<T> {
    let mut out = Vec::new();
    for r in v.chunks(row) {
        out.extend_from_slice(&r[start..start + width]);
    }
    out
}

#[test]
fn a_cropped_step_is_the_gradient_of_one_window_of_the_image() {
    const CROP: usize = 24;
    let run = sgd_step_run("train-sgd-crop", &["--crop-width", "24"]);
    let (net, _, params, sensor) = demo_at_16x64();
    let (input, labels, mask) = sample_batch(&sensor);
    let out = WeightFile::load(&run.join("final.safetensors")).unwrap();
    let after: Vec<LayerParams<f32>> = params_from_weights(&net, &out).unwrap();
    // The step must be the gradient of exactly one of the 41 windows (the test does not know
    // which the run's seed drew).
    let mut matches = Vec::new();
    for start in 0..=64 - CROP {
        let (i, l, m) = (
            columns(&input, 64, start, CROP),
            columns(&labels, 64, start, CROP),
            columns(&mask, 64, start, CROP),
        );
        let batch = Batch {
            input: &i,
            dims: Dims::new(1, 8, 16, CROP),
            labels: &l,
            mask: &m,
        };
        if let Ok(moved) = is_sgd_step(&net, &params, &after, &batch) {
            matches.push((start, moved));
        }
    }
    assert_eq!(
        matches.len(),
        1,
        "windows whose gradient the step is: {matches:?}"
    );
    assert!(matches[0].1 > 300_000, "{matches:?}");
}

#[test]
fn a_crop_wider_than_the_image_is_refused() {
    let data = tiny_data("train-crop-wide");
    let run = data.parent().unwrap().join("run");
    let mut args = small_run_args(&data, &run);
    args.extend(["--crop-width", "65"]);
    let err = train_fails(&args);
    assert!(
        err.contains("--crop-width 65 must be between 1 and the image width 64"),
        "{err}"
    );
    assert!(!run.exists());
}

// ---- resume ---------------------------------------------------------------------------------------

/// The rows of `log.csv` without the seconds column.
fn log_rows(run: &Path) -> Vec<String> {
    std::fs::read_to_string(run.join("log.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}

#[test]
fn a_killed_run_resumes_to_the_uninterrupted_runs_weights() {
    let data = tiny_data("train-resume");
    let dir = data.parent().unwrap().to_path_buf();
    let (whole, killed) = (dir.join("whole"), dir.join("killed"));
    // The authors' augmentation and shuffling, seeded: the resumed run must draw what the
    // uninterrupted one drew.
    let args = |out: &Path| -> Vec<String> {
        [
            s(&data),
            "--out",
            s(out),
            "--init",
            "kaiming",
            "--arch",
            "demo",
            "--seed",
            "3",
            "--steps",
            "4",
            "--save-every",
            "1",
            "--batch",
            "1",
            "--height",
            "16",
            "--width",
            "256",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let a: Vec<String> = args(&whole);
    train(&a.iter().map(String::as_str).collect::<Vec<_>>());

    let mut child = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .arg("train")
        .args(args(&killed))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let second = killed.join("checkpoint-0002.safetensors");
    let t = Instant::now();
    while !second.exists() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended early");
        assert!(t.elapsed() < Duration::from_secs(600), "no checkpoint 2");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL: no chance to tidy up
    child.wait().unwrap();
    assert!(
        !killed.join("final.safetensors").exists(),
        "the run finished before it was killed; nothing was resumed"
    );
    // Any later checkpoint the run completed before the kill is fine; it resumes from the newest.
    let out = train(&["--resume", s(&killed)]);
    assert!(out.contains("resumed    after step"), "{out}");

    let (w, _) = tensors(&whole.join("final.safetensors"));
    let (k, _) = tensors(&killed.join("final.safetensors"));
    assert_eq!(w.len(), k.len());
    for (name, (shape, bytes)) in &w {
        assert_eq!(Some(&(shape.clone(), bytes.clone())), k.get(name), "{name}");
    }
    assert_eq!(
        log_rows(&whole),
        log_rows(&killed),
        "the logs but for the seconds"
    );
    assert_eq!(log_rows(&whole).len(), 5, "header and 4 steps");
}

// ---- the run's files ------------------------------------------------------------------------------

#[test]
fn a_run_writes_its_log_validation_checkpoints_and_weights_segment_reads() {
    let data = tiny_data("train-files");
    let dir = data.parent().unwrap().to_path_buf();
    let run = dir.join("run");
    let mut args = vec![
        s(&data),
        "--out",
        s(&run),
        "--weights",
        "demo",
        "--epochs",
        "2",
        "--augment",
        "none",
    ];
    let val = data.join("b.bin");
    args.extend(["--val", s(&val)]);
    args.extend(SMALL);
    let out = train(&args);
    assert!(
        out.contains("validation after step 2 (epoch 2): mIoU"),
        "{out}"
    );

    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines[0], "step,epoch,loss,ce,lovasz,lr,seconds");
    // Two scans in batches of 2: one step an epoch, two epochs, both at the authors' first rate.
    assert_eq!(lines.len(), 3, "{log}");
    for (k, line) in lines[1..].iter().enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 7, "{line}");
        assert_eq!((f[0], f[1]), (&*(k + 1).to_string(), &*(k + 1).to_string()));
        let v: Vec<f64> = f[2..].iter().map(|x| x.parse().unwrap()).collect();
        // The authors' total: 1.0 × cross-entropy + 3.0 × Lovász.
        assert!((v[0] - (v[1] + 3.0 * v[2])).abs() <= 1e-5 * v[0], "{line}");
        assert_eq!(v[3], 4e-4, "{line}");
    }
    let val_log = std::fs::read_to_string(run.join("val.csv")).unwrap();
    let val_lines: Vec<&str> = val_log.lines().collect();
    assert_eq!(val_lines.len(), 3, "{val_log}");
    assert!(val_lines[0].starts_with("step,epoch,miou,miou_present,accuracy,iou_car,"));
    for name in [
        "run.json",
        "init.safetensors",
        "checkpoint-0001.safetensors",
    ] {
        assert!(run.join(name).is_file(), "{name}");
    }
    // Only the newest optimizer state is kept beside its checkpoint.
    assert!(run.join("optimizer-0002.safetensors").is_file());
    assert!(!run.join("optimizer-0001.safetensors").exists());
    let png = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(run.join("curves.png")).unwrap(),
    ))
    .read_info()
    .unwrap();
    assert!(png.info().width > 100 && png.info().height > 100);

    let final_weights = run.join("final.safetensors");
    let (t, dtypes) = tensors(&final_weights);
    let demo = WeightFile::load(&common::repo_path("data/demo_w4.safetensors")).unwrap();
    assert_eq!(dtypes, ["F32"]);
    assert_eq!(
        t.iter()
            .map(|(k, v)| (k.clone(), v.0.clone()))
            .collect::<Vec<_>>(),
        demo.tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.shape.clone()))
            .collect::<Vec<_>>()
    );
    let seg = dir.join("seg");
    let mut seg_args = vec![
        "segment",
        s(&val),
        "--weights",
        s(&final_weights),
        "--device",
        "cpu",
        "--out",
        s(&seg),
    ];
    seg_args.extend(SMALL);
    let o = fidnet(&seg_args);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let labels = std::fs::metadata(seg.join("b.label")).unwrap().len();
    assert_eq!(labels, std::fs::metadata(&val).unwrap().len() / 4);
}

// ---- bad input ------------------------------------------------------------------------------------

fn small_run_args<'a>(data: &'a Path, run: &'a Path) -> Vec<&'a str> {
    let mut v = vec![
        s(data),
        "--out",
        s(run),
        "--weights",
        "demo",
        "--steps",
        "1",
        "--augment",
        "none",
    ];
    v.extend(SMALL);
    v
}

#[test]
fn a_scan_without_labels_is_refused_before_anything_is_written() {
    let data = tiny_data("train-nolabels");
    std::fs::copy(data.join("a.bin"), data.join("c.bin")).unwrap();
    let run = data.parent().unwrap().join("run");
    let err = train_fails(&small_run_args(&data, &run));
    assert!(err.contains("c.bin: no ground truth"), "{err}");
    assert!(!run.exists());
}

#[test]
fn a_label_file_of_the_wrong_length_is_refused_naming_it() {
    let data = tiny_data("train-length");
    let labels = std::fs::read(data.join("b.label")).unwrap();
    std::fs::write(data.join("b.label"), &labels[..labels.len() - 4]).unwrap();
    let run = data.parent().unwrap().join("run");
    let err = train_fails(&small_run_args(&data, &run));
    assert!(err.contains("b.label: has"), "{err}");
    assert!(err.contains("b.bin has"), "{err}");
    assert!(!run.exists());
}

#[test]
fn label_ids_outside_the_learning_map_are_refused_naming_the_file() {
    let data = tiny_data("train-ids");
    let mut labels = std::fs::read(data.join("a.label")).unwrap();
    labels[40..44].copy_from_slice(&999u32.to_le_bytes());
    std::fs::write(data.join("a.label"), &labels).unwrap();
    let run = data.parent().unwrap().join("run");
    let err = train_fails(&small_run_args(&data, &run));
    assert!(err.contains("a.label: 1 of"), "{err}");
    assert!(err.contains("point 10, id 999"), "{err}");
    assert!(!run.exists());
}

#[test]
fn an_empty_data_set_is_refused() {
    let dir = common::temp_dir("train-empty");
    let data = dir.join("nothing");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(data.join("notes.txt"), "no scans here").unwrap();
    let run = dir.join("run");
    let err = train_fails(&small_run_args(&data, &run));
    assert!(err.contains("nothing: no scans found"), "{err}");
    assert!(!run.exists());
}

#[test]
fn out_onto_an_existing_run_or_a_users_folder_is_refused_and_nothing_changes() {
    let data = tiny_data("train-out");
    let dir = data.parent().unwrap().to_path_buf();
    let run = dir.join("run");
    train(&small_run_args(&data, &run));
    let before = snapshot(&run);
    let err = train_fails(&small_run_args(&data, &run));
    assert!(err.contains("is a training run already"), "{err}");
    assert!(err.contains("--resume"), "{err}");
    assert_eq!(snapshot(&run), before);

    let mine = dir.join("mine");
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::write(mine.join("log.csv"), "a user's own file").unwrap();
    let err = train_fails(&small_run_args(&data, &mine));
    assert!(err.contains("exists and is not empty"), "{err}");
    assert_eq!(
        std::fs::read_to_string(mine.join("log.csv")).unwrap(),
        "a user's own file"
    );
}

/// A run of two steps with a checkpoint after each, whose final weights are then removed, as if
/// it had been killed before its end.
fn interrupted_run(data: &Path, run: &Path, seed: &str) {
    let mut args = small_run_args(data, run);
    args[6] = "2"; // --steps 2
    args.extend(["--save-every", "1", "--batch", "1", "--seed", seed]);
    train(&args);
    std::fs::remove_file(run.join("final.safetensors")).unwrap();
}

#[test]
fn resume_refuses_a_checkpoint_of_another_architecture_and_changes_nothing() {
    let data = tiny_data("train-arch");
    let run = data.parent().unwrap().join("run");
    interrupted_run(&data, &run, "0");
    let other =
        fidnet::model::random::random_state_dict(&fidnet::model::random::Topology::narrow(8), 1);
    let ckpt = run.join("checkpoint-0002.safetensors");
    fidnet::model::weights::write_safetensors(&ckpt, &other, "F32").unwrap();
    let before = snapshot(&run);
    let err = train_fails(&["--resume", s(&run)]);
    assert!(err.contains("checkpoint-0002.safetensors"), "{err}");
    assert!(err.contains("another architecture"), "{err}");
    assert_eq!(snapshot(&run), before);
}

#[test]
fn resume_never_overwrites_a_checkpoint_another_run_wrote() {
    let data = tiny_data("train-foreign");
    let dir = data.parent().unwrap().to_path_buf();
    let (mine, theirs) = (dir.join("mine"), dir.join("theirs"));
    interrupted_run(&data, &mine, "0");
    interrupted_run(&data, &theirs, "1");
    let ckpt = mine.join("checkpoint-0002.safetensors");
    std::fs::copy(theirs.join("checkpoint-0002.safetensors"), &ckpt).unwrap();
    let before = snapshot(&mine);
    let err = train_fails(&["--resume", s(&mine)]);
    assert!(
        err.contains("checkpoint-0002.safetensors: was not written by this run"),
        "{err}"
    );
    assert_eq!(snapshot(&mine), before);
}

#[test]
fn a_non_finite_step_stops_naming_it_and_its_scan_and_keeps_the_last_checkpoint() {
    let dir = common::temp_dir("train-nan");
    let data = dir.join("data");
    std::fs::create_dir_all(&data).unwrap();
    write_scan(&data, "a", 1, 1.0);
    // 10¹⁸ m away: finite, but its range-weighted loss and gradients are not representable.
    write_scan(&data, "z", 2, 1e18);
    let run = dir.join("run");
    let mut args = small_run_args(&data, &run);
    args[6] = "3"; // --steps 3
    args.extend([
        "--save-every",
        "1",
        "--batch",
        "1",
        "--shuffle",
        "off",
        "--optimizer",
        "sgd",
        "--lr",
        "1",
    ]);
    let err = train_fails(&args);
    assert!(err.contains("not finite"), "{err}");
    // Step 2 (z.bin) overflows in its loss, or (on the fast path, whose sums differ) in the update
    // it makes, which step 3 (a.bin) then meets: either way the step, its scan and the checkpoint
    // before it are named.
    let (step, scan) = match err.contains("step 2 (epoch 1)") {
        true => (2, "z.bin"),
        false => (3, "a.bin"),
    };
    assert!(err.contains(&format!("step {step} (epoch ")), "{err}");
    assert!(err.contains(scan), "{err}");
    let kept_name = format!("checkpoint-{:04}.safetensors", step - 1);
    assert!(err.contains(&kept_name), "{err}");
    // The checkpoint before it is complete and loads (the loader refuses non-finite values).
    let kept = WeightFile::load(&run.join(&kept_name)).unwrap();
    Network::from_weights(&kept).unwrap();
    assert!(!run
        .join(format!("checkpoint-{step:04}.safetensors"))
        .exists());
    assert!(!run.join("final.safetensors").exists());
}
