//! The fast CPU executor's kernel choice by measurement (`fidnet tune --device cpu`,
//! `cpu::fast::tune`): the cache holds one line per 3×3 stride-1 shape under this CPU's key, the
//! executor follows it on this CPU only, every choice keeps the reference's labels, and a damaged
//! cache is a note, never a failed run. Also: a closed stdout ends `fidnet` without a panic.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};

use fidnet::cpu::fast::tune::{cpu_key, CpuTuning, WinoChoice, CANDIDATES};
use fidnet::cpu::fast::{FastCpuNetwork, FastOptions};
use fidnet::io::tune_file::TuneFile;
use fidnet::model::Model;

const SIZE: [&str; 4] = ["--height", "16", "--width", "64"];

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The shape keys of the demo model's single-input 3×3 stride-1 layers at 16×64, worked out here
/// from the network description (not from the tuner).
fn demo_3x3_keys() -> Vec<String> {
    let model = Model::load_spec("demo", 0).unwrap();
    let sizes = model.net.shapes(16, 64);
    let mut keys: Vec<String> = vec![];
    for c in &model.net.convs {
        if c.kernel == 3 && c.stride == 1 && c.inputs.len() == 1 {
            let (h, w) = sizes[c.inputs[0]];
            let key = format!("k3s1 {}>{} {h}x{w}", c.cin, c.cout);
            if !keys.contains(&key) {
                keys.push(key);
            }
        }
    }
    keys
}

#[test]
fn tune_writes_a_line_per_shape_and_segment_follows_it_on_this_cpu_only() {
    let dir = common::temp_dir("cpu-tune-cli");
    let cache = dir.join("tune.tsv");
    // Another device's line, which the CPU tuner must keep.
    std::fs::write(
        &cache,
        "gpu X | d | b | kernels v1\tk3s1 1>1 1x1\tdirect\t1.000\n",
    )
    .unwrap();
    let mut tune = vec![
        "tune",
        "--device",
        "cpu",
        "--weights",
        "demo",
        "--tune-cache",
        s(&cache),
    ];
    tune.extend(SIZE);
    let (code, _, err) = common::fidnet_bin(&tune);
    assert_eq!(code, 0, "{err}");
    let file = TuneFile::load(&cache).unwrap();
    assert!(
        file.lines.iter().any(|l| l.device.starts_with("gpu X")),
        "the GPU line was dropped"
    );
    let key = cpu_key(&FastOptions::default());
    let mut stored: Vec<&str> = file.choices(&key).map(|(shape, _)| shape).collect();
    let mut expected = demo_3x3_keys();
    stored.sort();
    expected.sort();
    assert_eq!(stored, expected);
    assert!(file
        .choices(&key)
        .all(|(_, c)| WinoChoice::parse(c).is_some()));

    let segment = |out: &str, cache: &Path| {
        let out = dir.join(out);
        let scan = common::sample_scan();
        let mut args = vec!["segment", s(&scan), "--device", "cpu", "--no-eval"];
        args.extend(SIZE);
        args.extend(["--tune-cache", s(cache), "--out", s(&out)]);
        let (code, stdout, err) = common::fidnet_bin(&args);
        assert_eq!(code, 0, "{err}");
        let labels = std::fs::read(out.join("000000.label")).unwrap();
        (stdout, err, labels)
    };
    let model = Model::load_spec("demo", 0).unwrap();
    let tunable = model
        .net
        .convs
        .iter()
        .filter(|c| c.kernel == 3 && c.stride == 1 && c.inputs.len() == 1)
        .count();
    let (out, _, tuned) = segment("tuned", &cache);
    assert!(out.contains(&format!(", {tunable} layers tuned")), "{out}");
    let (out, _, plain) = segment("plain", &dir.join("missing.tsv"));
    assert!(!out.contains("layers tuned"), "{out}");
    let same = tuned
        .chunks(4)
        .zip(plain.chunks(4))
        .filter(|(a, b)| a == b)
        .count();
    assert!(
        same * 1000 >= plain.len() / 4 * 999,
        "{same} of {} labels equal",
        plain.len() / 4
    );

    // The same lines under another CPU's model are not this CPU's choices.
    let text = std::fs::read_to_string(&cache).unwrap();
    let other = dir.join("other-cpu.tsv");
    std::fs::write(
        &other,
        text.replace(&key, &key.replace(" | ", " (other) | ")),
    )
    .unwrap();
    let (out, _, _) = segment("other", &other);
    assert!(!out.contains("layers tuned"), "{out}");

    let damaged = dir.join("damaged.tsv");
    std::fs::write(&damaged, b"not a tune cache\n\0\xff").unwrap();
    let (_, err, labels) = segment("damaged", &damaged);
    assert!(err.contains("ignoring the CPU tune cache"), "{err}");
    assert_eq!(labels, plain);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every candidate, chosen for every 3×3 stride-1 layer of the golden model, keeps the reference
/// executor's labels (the candidates are exact alternatives, as `tests/cpu_fast.rs` holds the
/// Winograd variants), and the number of tuned layers is what the tuning names.
#[test]
fn every_candidate_keeps_the_reference_labels() {
    let (model, input) = common::golden_model_and_input();
    let reference = fidnet::cpu::forward(&model, &input, false).unwrap();
    let frame = (input.height, input.width);
    let sizes = model.net.shapes(frame.0, frame.1);
    let layers: Vec<_> = (model.net.convs.iter())
        .filter(|c| c.kernel == 3 && c.stride == 1 && c.inputs.len() == 1)
        .collect();
    for choice in CANDIDATES {
        let mut tuning = CpuTuning {
            frame,
            ..CpuTuning::default()
        };
        for c in &layers {
            let (h, w) = sizes[c.inputs[0]];
            tuning
                .choices
                .insert(format!("k3s1 {}>{} {h}x{w}", c.cin, c.cout), choice);
        }
        let net = FastCpuNetwork::with_tuning(&model, FastOptions::default(), Some(&tuning));
        let net = net.unwrap();
        assert_eq!(net.tuned_layers(), layers.len(), "{}", choice.name());
        let fast = net.forward(&input, false).unwrap();
        assert_eq!(fast.labels, reference.labels, "{}", choice.name());
    }
}

/// `fidnet segment … | head -1`: when the reader goes, fidnet ends by SIGPIPE as Unix tools do,
/// not with a panic in `println!`.
#[test]
fn a_closed_stdout_ends_fidnet_without_a_panic() {
    let dir = common::temp_dir("closed-stdout");
    let scan = common::sample_scan();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args([
            "segment",
            s(&scan),
            "--device",
            "cpu",
            "--out",
            s(&dir.join("out")),
        ])
        .args(SIZE)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run fidnet");
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(
            out.status.signal(),
            Some(13),
            "status {:?}: {err}",
            out.status
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
