//! The JSON that `fidnet bench --json` and `fidnet eval --json` write, read back with serde_json (a
//! parser independent of the writers): strings that need escaping (quotes, backslash, control
//! characters, non-ASCII, a file name like `a"b\c⏎.bin`) come back as they went in, and the keys and
//! nesting are those of the format the hand-written writers had (fixtures below, written from their
//! format strings: old field names, old nesting, numbers as they printed them).

use std::path::PathBuf;

use serde_json::{json, Value};

use fidnet::cpu::fast::LayerStat;
use fidnet::gpu::network::VariantRow;
use fidnet::tools::bench::{BenchReport, LayerRow, StageStat};
use fidnet::tools::eval::{Confusion, EvalPair, EvalReport, EPSILON, NUM_DISTANCE_BINS};

/// Quotes, backslashes, a newline in a file name, every kind of control character, DEL, non-ASCII
/// (2-, 3- and 4-byte UTF-8) and the line separators JavaScript once refused in string literals.
const NASTY: &str = "a\"b\\c\n.bin\t\r\u{0}\u{1}\u{1f}\u{7f} é → 🚗 \u{2028}\u{2029} </script>";

fn parse(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("not JSON ({e}):\n{text}"))
}

fn bench_report(s: &str) -> BenchReport {
    BenchReport {
        kind: s.into(),
        device: format!("{s} (driver {s})"),
        precision: s.into(),
        post: s.into(),
        height: 64,
        width: 2048,
        points: 123_456,
        iters: 10,
        warmup: 2,
        stages: vec![
            StageStat {
                name: format!("projection {s}"),
                median_ms: 0.5,
                min_ms: 0.25,
                max_ms: 0.75,
                flops: 0,
            },
            StageStat {
                name: "network".into(),
                median_ms: 2.0,
                min_ms: 1.5,
                max_ms: 2.5,
                flops: 3_000_000,
            },
        ],
        frame_ms: (12.5, 11.25, 14.0),
        frame_flops: 3_000_000,
        gpu_memory_bytes: Some(1_050_624),
        gpu_memory: vec![(s.into(), 1_048_576), ("weights".into(), 2048)],
        allocator_bytes: None,
        layers: vec![LayerRow {
            threads: 2,
            stat: LayerStat {
                name: format!("stem.conv1+{s}"),
                algo: s.into(),
                ms: 0.125,
                direct_macs: 1000,
                done_macs: 1200,
            },
        }],
        peak_rss_bytes: Some(123_456_789),
        variants: vec![VariantRow {
            layer: format!("layer1.0.conv1 {s}"),
            stage: s.into(),
            shape: s.into(),
            variant: s.into(),
            tuned: true,
        }],
    }
}

#[test]
fn bench_json_round_trips_strings_that_need_escaping() {
    let j = parse(&bench_report(NASTY).to_json());
    for key in ["kind", "precision", "post"] {
        assert_eq!(j[key], NASTY, "{key}");
    }
    assert_eq!(j["device"], format!("{NASTY} (driver {NASTY})"));
    assert_eq!(j["stages"][0]["name"], format!("projection {NASTY}"));
    assert_eq!(j["layers"][0]["name"], format!("stem.conv1+{NASTY}"));
    assert_eq!(j["layers"][0]["algo"], NASTY);
    assert_eq!(j["variants"][0]["layer"], format!("layer1.0.conv1 {NASTY}"));
    for key in ["stage", "shape", "variant"] {
        assert_eq!(j["variants"][0][key], NASTY, "variants[0].{key}");
    }
    // A memory category is an object key.
    assert_eq!(j["gpu_memory"][NASTY], 1_048_576);
}

/// What the hand-written `BenchReport::to_json` printed for [`bench_report`]`("x")`, from its format
/// strings: milliseconds with 6 decimals, GFLOP/s with 3 (null without FLOPs), absent byte counts
/// null, the memory categories as an object.
const OLD_BENCH_JSON: &str = r#"{
  "kind": "x",
  "device": "x (driver x)",
  "precision": "x",
  "post": "x",
  "height": 64,
  "width": 2048,
  "points": 123456,
  "iters": 10,
  "warmup": 2,
  "frame_ms": {"median": 12.500000, "min": 11.250000, "max": 14.000000},
  "frame_flops": 3000000,
  "gpu_memory_bytes": 1050624,
  "gpu_memory": {"x": 1048576, "weights": 2048},
  "allocator_bytes": null,
  "peak_rss_bytes": 123456789,
  "layers": [
    {"threads": 2, "name": "stem.conv1+x", "algo": "x", "ms": 0.125000, "direct_macs": 1000, "done_macs": 1200}
  ],
  "variants": [
    {"layer": "layer1.0.conv1 x", "stage": "x", "shape": "x", "variant": "x", "tuned": true}
  ],
  "stages": [
    {"name": "projection x", "median_ms": 0.500000, "min_ms": 0.250000, "max_ms": 0.750000, "flops": 0, "gflops": null},
    {"name": "network", "median_ms": 2.000000, "min_ms": 1.500000, "max_ms": 2.500000, "flops": 3000000, "gflops": 1.500}
  ]
}
"#;

#[test]
fn bench_json_keeps_the_old_keys_and_nesting() {
    let text = bench_report("x").to_json();
    assert_eq!(parse(&text), parse(OLD_BENCH_JSON));
    assert!(text.ends_with("}\n"), "one trailing newline, as before");
    // The top-level keys in the old order.
    let keys = [
        "kind",
        "device",
        "precision",
        "post",
        "height",
        "width",
        "points",
        "iters",
        "warmup",
        "frame_ms",
        "frame_flops",
        "gpu_memory_bytes",
        "gpu_memory",
        "allocator_bytes",
        "peak_rss_bytes",
        "layers",
        "variants",
        "stages",
    ];
    let at: Vec<usize> = keys
        .iter()
        .map(|k| text.find(&format!("\n  \"{k}\":")).expect(k))
        .collect();
    assert!(at.windows(2).all(|w| w[0] < w[1]), "{text}");
}

/// Ground truth [1, 1, 2] against predictions [1, 2, 2] (learning classes): car TP 1, FN 1;
/// bicycle TP 1, FP 1.
fn small_confusion() -> Confusion {
    let mut c = Confusion::new();
    c.add_classes(&[1, 1, 2], &[1, 2, 2]).unwrap();
    c
}

fn eval_report(unmatched: &str) -> EvalReport {
    let mut bins = vec![Confusion::new(); NUM_DISTANCE_BINS];
    bins[0] = small_confusion();
    EvalReport {
        confusion: small_confusion(),
        bins: Some(bins),
        unbinned_points: 7,
        pairs: vec![EvalPair {
            gt: PathBuf::from("gt/000000.label"),
            pred: PathBuf::from("pred/000000.label"),
            scan: Some(PathBuf::from("scans/000000.bin")),
        }],
        unmatched_predictions: vec![PathBuf::from(unmatched), PathBuf::from("plain.label")],
        unknown_ids: (4, 5),
    }
}

#[test]
fn eval_json_round_trips_a_file_name_that_needs_escaping() {
    let name = format!("pred/{NASTY}.label");
    let j = parse(&eval_report(&name).to_json());
    assert_eq!(j["unmatched_predictions"], json!([name, "plain.label"]));
}

/// A JSON number as the old writer printed an f64 (`{:?}`, the shortest round-trip form).
fn num(v: f64) -> String {
    format!("{v:?}")
}

/// `[0, …, 0]` of `n` with `at` set.
fn counts(n: usize, at: &[(usize, u64)]) -> String {
    let mut v = vec![0u64; n];
    for &(i, x) in at {
        v[i] = x;
    }
    let items: Vec<String> = v.iter().map(u64::to_string).collect();
    format!("[{}]", items.join(", "))
}

/// The old `iou` object: the names of classes 1–19, `car` and `bicycle` given, the others 0.0.
fn iou_object(car: f64, bicycle: f64) -> String {
    let names = [
        "car",
        "bicycle",
        "motorcycle",
        "truck",
        "other-vehicle",
        "person",
        "bicyclist",
        "motorcyclist",
        "road",
        "parking",
        "sidewalk",
        "other-ground",
        "building",
        "fence",
        "vegetation",
        "trunk",
        "terrain",
        "pole",
        "traffic-sign",
    ];
    let items: Vec<String> = names
        .iter()
        .map(|n| {
            let v = match *n {
                "car" => car,
                "bicycle" => bicycle,
                _ => 0.0,
            };
            format!("\"{n}\": {}", num(v))
        })
        .collect();
    format!("{{{}}}", items.join(", "))
}

#[test]
fn eval_json_keeps_the_old_keys_and_nesting() {
    // The semantic-kitti-api figures of `small_confusion`, by hand: IoU = TP/(TP+FP+FN+ε) = 1/(2+ε)
    // for car and bicycle, mIoU over 19 classes, accuracy ΣTP/(ΣTP+ΣFP+ε) = 2/(3+ε).
    let iou = 1.0 / (2.0 + EPSILON);
    let overall = format!(
        "{{\"miou\": {}, \"miou_present\": {}, \"present_classes\": 2, \"accuracy\": {}, \
         \"labelled_points\": 3, \"iou\": {}, \"tp\": {}, \"fp\": {}, \"fn\": {}, \
         \"confusion\": [{}]}}",
        num((iou + iou) / 19.0),
        num((iou + iou) / 2.0),
        num(2.0 / (3.0 + EPSILON)),
        iou_object(iou, iou),
        counts(20, &[(1, 1), (2, 1)]),
        counts(20, &[(2, 1)]),
        counts(20, &[(1, 1)]),
        (0..20)
            .map(|row| match row {
                1 => counts(20, &[(1, 1)]),
                2 => counts(20, &[(1, 1), (2, 1)]),
                _ => counts(20, &[]),
            })
            .collect::<Vec<_>>()
            .join(", ")
    );
    let bin = |min: &str, max: &str, points: u64, miou: f64, present: f64, iou: f64| {
        format!(
            "{{\"min_m\": {min}, \"max_m\": {max}, \"points\": {points}, \"miou\": {}, \
             \"miou_present\": {}, \"iou\": {}}}",
            num(miou),
            num(present),
            iou_object(iou, iou)
        )
    };
    let bins = [
        bin("0.0", "10.0", 3, (iou + iou) / 19.0, (iou + iou) / 2.0, iou),
        bin("10.0", "20.0", 0, 0.0, 0.0, 0.0),
        bin("20.0", "30.0", 0, 0.0, 0.0, 0.0),
        bin("30.0", "40.0", 0, 0.0, 0.0, 0.0),
        bin("40.0", "50.0", 0, 0.0, 0.0, 0.0),
        bin("50.0", "null", 0, 0.0, 0.0, 0.0),
    ];
    let old_report = format!(
        "{{\"scans\": 1, \"overall\": {overall}, \"distance_bins\": [{}], \"unbinned_points\": 7, \
         \"unmatched_predictions\": [\"x.label\", \"plain.label\"], \
         \"unknown_ids\": {{\"gt\": 4, \"pred\": 5}}}}",
        bins.join(", ")
    );
    let r = eval_report("x.label");
    assert_eq!(parse(&r.to_json()), parse(&old_report));
    assert_eq!(parse(&r.confusion.to_json()), parse(&overall));
    // Without scans, `distance_bins` is null.
    let no_bins = EvalReport { bins: None, ..r };
    assert_eq!(parse(&no_bins.to_json())["distance_bins"], Value::Null);
}
