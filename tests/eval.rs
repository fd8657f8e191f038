//! The semantic-kitti-api evaluation protocol (`docs/reference.md` §7): hand-computed confusion matrices,
//! the sample against itself and against a known corruption, distance bins, folder pairing and errors.

mod common;

use std::path::Path;

use fidnet::classes::NUM_CLASSES;
use fidnet::io::scan::{read_labels, read_scan, write_kitti_bin, write_labels};
use fidnet::tools::eval::{distance_bin, evaluate, learning_class, Confusion, EPSILON};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

/// gt (raw) = [10,10,10,40,40,0,0,48], pred = [10,10,40,40,48,10,0,0] → learning
/// gt [1,1,1,9,9,0,0,11], pred [1,1,9,9,11,1,0,0].
const GT: [u32; 8] = [10, 10, 10, 40, 40, 0, 0, 48];
const PRED: [u32; 8] = [10, 10, 40, 40, 48, 10, 0, 0];

fn check_small(c: &Confusion) {
    let (tp, fp, fne) = c.stats();
    // car: 2 right, 1 taken for road; the car predicted on a GT-0 point does not count.
    assert_eq!((tp[1], fp[1], fne[1]), (2, 0, 1));
    // road: 1 right, 1 car predicted as road (FP), 1 road predicted as sidewalk (FN).
    assert_eq!((tp[9], fp[9], fne[9]), (1, 1, 1));
    // sidewalk: the one GT point predicted 0 is an FN; one road predicted sidewalk is an FP.
    assert_eq!((tp[11], fp[11], fne[11]), (0, 1, 1));
    // Class 0: its column is zeroed, the labelled point predicted 0 is its FP.
    assert_eq!((tp[0], fp[0], fne[0]), (0, 1, 0));
    let iou = c.iou();
    assert!(close(iou[1], 2.0 / 3.0));
    assert!(close(iou[9], 1.0 / 3.0));
    assert_eq!(iou[11], 0.0);
    assert_eq!(iou[0], 0.0);
    // Absent classes count 0: (2/3 + 1/3 + 0) / 19.
    assert!(close(c.miou(), 1.0 / 19.0));
    assert!(close(c.miou_present(), 1.0 / 3.0));
    assert_eq!(c.present().iter().filter(|&&p| p).count(), 3);
    // ΣTP / (ΣTP + ΣFP of classes 1–19): the prediction 0 is not in the denominator → 3/5, not 3/6.
    assert!(close(c.accuracy(), 3.0 / 5.0));
    assert_eq!(c.labelled_points(), 6);
}

#[test]
fn hand_computed_small_matrix() {
    let mut c = Confusion::new();
    c.add(&GT, &PRED).unwrap();
    // Raw matrix keeps the GT-0 points (rows = prediction, columns = ground truth).
    assert_eq!(c.matrix()[1][0], 1);
    assert_eq!(c.matrix()[0][0], 1);
    assert_eq!(c.matrix()[0][11], 1);
    assert_eq!(c.matrix()[9][1], 1);
    assert_eq!(c.matrix().iter().flatten().sum::<u64>(), 8);
    check_small(&c);
}

#[test]
fn accumulates_over_scans_not_per_scan_mean() {
    // Split the same points into two "scans": the result is identical to one batch.
    let mut c = Confusion::new();
    c.add(&GT[..3], &PRED[..3]).unwrap();
    c.add(&GT[3..], &PRED[3..]).unwrap();
    check_small(&c);
    let mut a = Confusion::new();
    a.add(&GT[..5], &PRED[..5]).unwrap();
    let mut b = Confusion::new();
    b.add(&GT[5..], &PRED[5..]).unwrap();
    a.merge(&b);
    assert_eq!(a, c);
}

#[test]
fn instance_bits_are_masked() {
    let gt: Vec<u32> = GT
        .iter()
        .enumerate()
        .map(|(i, &g)| g | ((i as u32 + 7) << 16))
        .collect();
    let pred: Vec<u32> = PRED.iter().map(|&p| p | (0xABCD << 16)).collect();
    let mut c = Confusion::new();
    c.add(&gt, &pred).unwrap();
    check_small(&c);
    assert_eq!(learning_class(40 | (0xFFFF << 16)), 9);
}

#[test]
fn moving_classes_and_unknown_ids_map() {
    // 252–259 (moving-*) map onto their static classes.
    let moving = [252, 253, 254, 255, 256, 257, 258, 259];
    let expected = [1, 7, 6, 8, 5, 5, 4, 5];
    for (m, e) in moving.iter().zip(expected) {
        assert_eq!(learning_class(*m), e, "id {m}");
    }
    let gt = [10u32, 31, 30, 32, 20, 16, 18, 13];
    let mut c = Confusion::new();
    c.add(&gt, &moving).unwrap();
    let (tp, fp, fne) = c.stats();
    assert_eq!(tp.iter().sum::<u64>(), 8);
    assert_eq!(fp.iter().sum::<u64>() + fne.iter().sum::<u64>(), 0);
    assert_eq!(tp[5], 3);
    // Outlier 1, other-structure 52, other-object 99, lane-marking 60, unknown ids.
    for (id, class) in [(1, 0), (52, 0), (99, 0), (60, 9), (999, 0), (0x1_0028, 9)] {
        assert_eq!(learning_class(id), class, "id {id}");
    }
}

#[test]
fn epsilon_and_absent_classes() {
    let mut c = Confusion::new();
    c.add(&[10], &[10]).unwrap();
    let iou = c.iou();
    // A single TP: 1/(1 + 1e-15), which is not 1.0 in f64.
    assert_eq!(iou[1], 1.0 / (1.0 + EPSILON));
    assert!(iou[1] < 1.0);
    // Absent from both sides: 0/(0 + 1e-15) = 0, and it counts in the mean.
    assert_eq!(iou[2], 0.0);
    assert_eq!(c.miou(), iou[1] / 19.0);
    assert_eq!(c.miou_present(), iou[1]);
    assert_eq!(c.accuracy(), 1.0 / (1.0 + EPSILON));
    // Nothing at all: everything is 0, nothing is NaN.
    let e = Confusion::new();
    assert_eq!(e.miou(), 0.0);
    assert_eq!(e.miou_present(), 0.0);
    assert_eq!(e.accuracy(), 0.0);
    // Only GT-0 points: still nothing counted.
    let mut z = Confusion::new();
    z.add(&[0, 0, 1, 52], &[10, 40, 0, 48]).unwrap();
    assert_eq!(z.labelled_points(), 0);
    assert_eq!(z.miou(), 0.0);
    assert!(z.present().iter().all(|&p| !p));
}

#[test]
fn length_mismatch_is_an_error_and_adds_nothing() {
    let mut c = Confusion::new();
    let e = c.add(&[10, 10], &[10]).unwrap_err().to_string();
    assert!(e.contains('2') && e.contains('1'), "{e}");
    assert_eq!(c, Confusion::new());
    assert!(c.add_classes(&[1, 20], &[1, 1]).is_err());
    assert_eq!(c, Confusion::new());
    c.add_classes(&[1, 9], &[1, 0]).unwrap();
    assert_eq!(c.stats().2[9], 1);
}

#[test]
fn table_and_json() {
    let mut c = Confusion::new();
    c.add(&GT, &PRED).unwrap();
    let t = c.table();
    assert!(
        t.contains("car") && t.contains("traffic-sign") && t.contains("mIoU"),
        "{t}"
    );
    let j = c.to_json();
    assert!(j.starts_with('{') && j.ends_with('}'));
    assert_eq!(j.matches('{').count(), j.matches('}').count());
    assert_eq!(j.matches('[').count(), j.matches(']').count());
    // 3/(5 + 1e-15) is 0.5999999999999999 in f64, as in the API; the JSON keeps every digit.
    assert_eq!(c.accuracy(), 3.0 / (5.0 + EPSILON));
    assert!(
        j.contains(&format!("\"accuracy\": {:?}", c.accuracy())),
        "{j}"
    );
    assert!(j.contains(&format!("\"car\": {:?}", c.iou()[1])), "{j}");
    assert!(j.contains("\"present_classes\": 3"), "{j}");
    assert!(!j.contains("NaN") && !j.contains("inf"));
}

#[test]
fn sample_against_itself() {
    let labels = read_labels(&common::sample_labels()).unwrap();
    let mut c = Confusion::new();
    c.add(&labels, &labels).unwrap();
    let present = c.present().iter().filter(|&&p| p).count();
    println!(
        "sample vs itself: mIoU (API) = {:.6} ({} present classes), mean over present = {:.6}, \
         accuracy = {:.6}",
        c.miou(),
        present,
        c.miou_present(),
        c.accuracy()
    );
    assert_eq!(present, 12);
    assert!(close(c.miou(), 12.0 / 19.0), "{}", c.miou());
    assert!(close(c.miou_present(), 1.0));
    assert!(close(c.accuracy(), 1.0));
    // The same through the file interface.
    let r = evaluate(&common::sample_labels(), &common::sample_labels(), None).unwrap();
    assert_eq!(r.confusion, c);
    assert_eq!(r.scans(), 1);
    assert!(r.bins.is_none());
}

#[test]
fn sample_with_known_corruption() {
    let gt = read_labels(&common::sample_labels()).unwrap();
    // Every 10th point of raw id 40 (road) becomes 48 (sidewalk).
    let mut pred = gt.clone();
    let mut seen = 0usize;
    for p in pred.iter_mut() {
        if *p & 0xFFFF == 40 {
            if seen.is_multiple_of(10) {
                *p = 48;
            }
            seen += 1;
        }
    }
    // Count independently of the library: road = ids 40 and 60 (lane-marking), sidewalk = 48,
    // unlabelled = ids 0, 1, 52, 99.
    let sem = |v: u32| v & 0xFFFF;
    let changed = (seen as u64).div_ceil(10);
    let road = gt.iter().filter(|&&v| matches!(sem(v), 40 | 60)).count() as u64;
    let sidewalk = gt.iter().filter(|&&v| sem(v) == 48).count() as u64;
    let unlabelled = gt
        .iter()
        .filter(|&&v| matches!(sem(v), 0 | 1 | 52 | 99))
        .count() as u64;
    let labelled = gt.len() as u64 - unlabelled;
    let road_iou = (road - changed) as f64 / road as f64;
    let sidewalk_iou = sidewalk as f64 / (sidewalk + changed) as f64;

    let mut c = Confusion::new();
    c.add(&gt, &pred).unwrap();
    let iou = c.iou();
    println!(
        "corrupted sample: {changed} of {seen} road(40) points → sidewalk; road IoU {:.6} (expected \
         {road_iou:.6}), sidewalk IoU {:.6} (expected {sidewalk_iou:.6}), mIoU {:.6}, present mean \
         {:.6}, accuracy {:.6}",
        iou[9],
        iou[11],
        c.miou(),
        c.miou_present(),
        c.accuracy()
    );
    assert_eq!(changed, 3423);
    assert!(close(iou[9], road_iou));
    assert!(close(iou[11], sidewalk_iou));
    assert!(close(c.miou(), (10.0 + road_iou + sidewalk_iou) / 19.0));
    assert!(close(
        c.miou_present(),
        (10.0 + road_iou + sidewalk_iou) / 12.0
    ));
    assert!(close(
        c.accuracy(),
        (labelled - changed) as f64 / labelled as f64
    ));
    assert_eq!(c.labelled_points(), labelled);
}

#[test]
fn distance_bin_edges() {
    assert_eq!(distance_bin(0.0), Some(0));
    assert_eq!(distance_bin(9.999), Some(0));
    assert_eq!(distance_bin(10.0), Some(1));
    assert_eq!(distance_bin(49.99), Some(4));
    assert_eq!(distance_bin(50.0), Some(5));
    assert_eq!(distance_bin(1e6), Some(5));
    assert_eq!(distance_bin(f32::NAN), None);
    assert_eq!(distance_bin(f32::INFINITY), None);
}

#[test]
fn distance_bins_on_sample() {
    let r = evaluate(
        &common::sample_labels(),
        &common::sample_labels(),
        Some(&common::sample_scan()),
    )
    .unwrap();
    let bins = r.bins.as_ref().expect("bins");
    assert_eq!(bins.len(), 6);
    let counts: Vec<u64> = bins.iter().map(Confusion::labelled_points).collect();
    println!("sample labelled points per distance bin: {counts:?}");
    assert_eq!(r.unbinned_points, 0);
    assert_eq!(counts.iter().sum::<u64>(), r.confusion.labelled_points());
    // The bins partition the matrix itself, not only the counts.
    let mut sum = Confusion::new();
    bins.iter().for_each(|b| sum.merge(b));
    assert_eq!(sum, r.confusion);
    // Independent count per bin (10 m steps, > 50 m last).
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let labels = read_labels(&common::sample_labels()).unwrap();
    let mut expected = [0u64; 6];
    for (p, &l) in scan.points.iter().zip(&labels) {
        let unlabelled = matches!(l & 0xFFFF, 0 | 1 | 52 | 99);
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if !unlabelled {
            expected[((r / 10.0) as usize).min(5)] += 1;
        }
    }
    assert_eq!(counts, expected);
    // In this frame every point beyond 50 m (2,085 of them) is unlabelled.
    assert_eq!(counts[5], 0);
    assert!(counts[..5].iter().all(|&n| n > 0));
    let t = r.table();
    assert!(t.contains(">50 m") && t.contains("0-10 m"), "{t}");
    assert!(r.to_json().contains("\"max_m\": null"));
}

/// Writes `root/sequences/08/{labels,predictions,velodyne}` for two scans of 6 points at ranges 5, 15,
/// …, 55 m; returns (dataset root, prediction root).
fn sequence_layout(name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = common::temp_dir(name);
    let data = dir.join("dataset");
    let preds = dir.join("method_predictions");
    let seq = data.join("sequences/08");
    let pseq = preds.join("sequences/08/predictions");
    for d in [seq.join("labels"), seq.join("velodyne"), pseq.clone()] {
        std::fs::create_dir_all(d).unwrap();
    }
    let points: Vec<[f32; 4]> = (0..6)
        .map(|i| [5.0 + 10.0 * i as f32, 0.0, 0.0, 0.5])
        .collect();
    for (n, (g, p)) in [
        ([10u32, 10, 40, 40, 48, 0], [10u32, 40, 40, 40, 0, 10]),
        ([40, 40, 40, 40, 40, 40], [40, 40, 40, 40, 40, 48]),
    ]
    .iter()
    .enumerate()
    {
        let file = format!("{n:06}.label");
        write_labels(&seq.join("labels").join(&file), g).unwrap();
        write_labels(&pseq.join(&file), p).unwrap();
        write_kitti_bin(&seq.join("velodyne").join(format!("{n:06}.bin")), &points).unwrap();
    }
    (data, preds)
}

fn check_layout(r: &fidnet::tools::eval::EvalReport) {
    assert_eq!(r.scans(), 2);
    let (tp, fp, fne) = r.confusion.stats();
    // Scan 0: car TP 1, car→road 1, road TP 2, sidewalk→0, GT 0 ignored. Scan 1: road TP 5, road→sidewalk.
    assert_eq!((tp[1], fp[1], fne[1]), (1, 0, 1));
    assert_eq!((tp[9], fp[9], fne[9]), (7, 1, 1));
    assert_eq!((tp[11], fp[11], fne[11]), (0, 1, 1));
    assert_eq!(r.confusion.labelled_points(), 11);
}

#[test]
fn folder_pairing_in_sequence_layout() {
    let (data, preds) = sequence_layout("eval-layout");
    let seq = data.join("sequences/08");
    let pseq = preds.join("sequences/08");
    let cases: [(&Path, &Path); 4] = [
        (&seq, &pseq),
        (&seq.join("labels"), &pseq.join("predictions")),
        (&data, &preds),
        (&seq, &pseq.join("predictions")),
    ];
    for (g, p) in cases {
        let r =
            evaluate(g, p, None).unwrap_or_else(|e| panic!("{} {}: {e}", g.display(), p.display()));
        check_layout(&r);
        assert!(r.unmatched_predictions.is_empty());
        assert!(r.pairs[0].gt.ends_with("sequences/08/labels/000000.label"));
        assert!(r.pairs[1]
            .pred
            .ends_with("sequences/08/predictions/000001.label"));
    }
    // With the scans (sequence folder holding velodyne/, the velodyne folder, or the dataset root):
    // one labelled point per 10 m bin in each scan except where GT is 0 (scan 0, 55 m).
    let with_scans: [(&Path, &Path, &Path); 3] = [
        (&seq, &pseq, &seq),
        (&seq.join("labels"), &pseq, &seq.join("velodyne")),
        (&data, &preds, &data),
    ];
    for (g, p, s) in with_scans {
        let r = evaluate(g, p, Some(s)).unwrap();
        check_layout(&r);
        let counts: Vec<u64> = r
            .bins
            .unwrap()
            .iter()
            .map(Confusion::labelled_points)
            .collect();
        assert_eq!(counts, vec![2, 2, 2, 2, 2, 1]);
    }
    // An extra prediction is reported, not evaluated.
    write_labels(&pseq.join("predictions/000009.label"), &[10]).unwrap();
    let r = evaluate(&seq, &pseq, None).unwrap();
    check_layout(&r);
    assert_eq!(r.unmatched_predictions.len(), 1);
    assert!(r.table().contains("000009.label"));
    let _ = std::fs::remove_dir_all(data.parent().unwrap());
}

#[test]
fn errors_name_the_files() {
    let (data, preds) = sequence_layout("eval-errors");
    let seq = data.join("sequences/08");
    let pseq = preds.join("sequences/08");
    // GT/prediction count mismatch: both files named.
    let bad = pseq.join("predictions/000001.label");
    write_labels(&bad, &[40, 40]).unwrap();
    let e = evaluate(&seq, &pseq, None).unwrap_err().to_string();
    assert!(e.contains("predictions/000001.label"), "{e}");
    assert!(e.contains("labels/000001.label"), "{e}");
    assert!(e.contains('2') && e.contains('6'), "{e}");
    // Scan/label count mismatch: both files named.
    write_labels(&bad, &[40; 6]).unwrap();
    write_kitti_bin(&seq.join("velodyne/000000.bin"), &[[1.0, 0.0, 0.0, 0.0]]).unwrap();
    let e = evaluate(&seq, &pseq, Some(&seq)).unwrap_err().to_string();
    assert!(
        e.contains("velodyne/000000.bin") && e.contains("labels/000000.label"),
        "{e}"
    );
    // Missing prediction: the GT file and the expected prediction path named.
    std::fs::remove_file(&bad).unwrap();
    let e = evaluate(&seq, &pseq, None).unwrap_err().to_string();
    assert!(e.contains("labels/000001.label"), "{e}");
    assert!(e.contains("predictions/000001.label"), "{e}");
    // Missing scan for the bins.
    std::fs::remove_file(seq.join("velodyne/000000.bin")).unwrap();
    write_labels(&bad, &[40; 6]).unwrap();
    let e = evaluate(&seq, &pseq, Some(&seq)).unwrap_err().to_string();
    assert!(e.contains("000000") && e.contains("velodyne"), "{e}");
    // A file against a folder, and a missing path.
    assert!(evaluate(&seq.join("labels/000000.label"), &pseq, None).is_err());
    let e = evaluate(&seq.join("nope"), &pseq, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope"), "{e}");
    let _ = std::fs::remove_dir_all(data.parent().unwrap());
}

#[test]
fn num_classes_is_twenty() {
    assert_eq!(NUM_CLASSES, 20);
    assert_eq!(Confusion::new().iou().len(), 20);
}

/// `fidnet eval` through the binary: (exit code, stdout, stderr).
fn fidnet_cli(args: &[&str]) -> (i32, String, String) {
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

/// Ids that are not SemanticKITTI classes (999, 0xFFFF) are an error by default naming the file, the
/// count and the first point; with `--unknown-ids warn` they are scored as class 0 and counted. The
/// scores then equal a matrix built by hand from the learning classes.
#[test]
fn unknown_ids_are_reported() {
    let dir = common::temp_dir("eval-unknown-ids");
    let (gt, pred) = (dir.join("gt.label"), dir.join("pred.label"));
    write_labels(&gt, &[10, 999, 40, 0xFFFF, 10, 52]).unwrap();
    write_labels(&pred, &[10, 10, 40, 40, 48, 1]).unwrap();
    let (g, p) = (gt.to_str().unwrap(), pred.to_str().unwrap());
    let (code, _, e) = fidnet_cli(&["eval", "--gt", g, "--pred", p]);
    assert_ne!(code, 0);
    assert!(
        e.contains("gt.label")
            && e.contains("2 of 6 labels have ids that are not SemanticKITTI classes")
            && e.contains("first: point 1, value 999"),
        "{e}"
    );
    let json = dir.join("r.json");
    let (code, o, e) = fidnet_cli(&[
        "eval",
        "--gt",
        g,
        "--pred",
        p,
        "--unknown-ids",
        "warn",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{o}{e}");
    assert!(
        e.contains("warning: 2 ground-truth and 0 predicted label(s)"),
        "{e}"
    );
    let js = std::fs::read_to_string(&json).unwrap();
    let report: serde_json::Value = serde_json::from_str(&js).unwrap();
    assert_eq!(
        report["unknown_ids"],
        serde_json::json!({"gt": 2, "pred": 0}),
        "{js}"
    );
    // By hand: gt classes [1, 0, 9, 0, 1, 0], predictions [1, 1, 9, 9, 11, 0].
    let mut c = Confusion::new();
    c.add_classes(&[1, 0, 9, 0, 1, 0], &[1, 1, 9, 9, 11, 0])
        .unwrap();
    let r =
        fidnet::tools::eval::evaluate_with(&gt, &pred, None, fidnet::tools::eval::UnknownIds::Warn)
            .unwrap();
    assert_eq!(r.confusion, c);
    assert_eq!(r.unknown_ids, (2, 0));
    assert!(close(c.accuracy(), 2.0 / (3.0 + EPSILON)));
    // Predictions with unknown ids are named too.
    let (code, _, e) = fidnet_cli(&["eval", "--gt", p, "--pred", g]);
    assert_ne!(code, 0);
    assert!(e.contains("gt.label"), "{e}");
}
