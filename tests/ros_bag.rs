//! `fidnet bag` on rosbag2 MCAP files built from the real scans: labels equal `fidnet segment` on
//! the same points (KITTI intensity, nuScenes ring, VLP-32C; point steps 16, 22 and 32; zstd, lz4
//! and uncompressed chunks), outputs with the input's header, timestamps, schemas and metadata, and
//! hostile bags (truncated, wrong field types, big-endian, short data, missing fields) refused with
//! errors naming the message index and log time. Offline: no network.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use fidnet::io::scan::{read_scan, Scan};
use fidnet::ros::bag;
use fidnet::ros::pointcloud2::{self, datatype, Header, PointCloud2, Time};

const TOPIC: &str = "/sensing/lidar/top/pointcloud";
const SEG: &str = "/fidnet/output/pointcloud/segmentation";
const VIS: &str = "/fidnet/output/pointcloud/visualization";
const FIL: &str = "/fidnet/output/pointcloud/filtered";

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

/// `fidnet bag INPUT --topic TOPIC --out OUT --device cpu EXTRA…`.
fn bag_on_cpu(input: &Path, topic: &str, out: &Path, extra: &[&str]) -> (i32, String, String) {
    let mut args = vec![
        "bag",
        s(input),
        "--topic",
        topic,
        "--out",
        s(out),
        "--device",
        "cpu",
    ];
    args.extend_from_slice(extra);
    fidnet(&args)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn header(i: usize) -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_000 + i as i32,
            nanosec: 123_000_000 + i as u32,
        },
        frame_id: "lidar_top".into(),
    }
}

fn log_time(i: usize) -> u64 {
    1_700_000_000_000_000_000 + i as u64 * 100_000_000
}

fn clouds_of(scan: &Scan, n: usize, step: u32) -> Vec<(u64, PointCloud2<'static>)> {
    (0..n)
        .map(|i| {
            (
                log_time(i),
                pointcloud2::cloud_from_points(header(i), &scan.points, scan.ring.as_deref(), step),
            )
        })
        .collect()
}

/// `fidnet segment` on the scan file: its .label values.
fn segment_labels(scan: &Path, sensor: &str, dir: &Path) -> Vec<u32> {
    let out = dir.join("segment-out");
    let (code, o, e) = fidnet(&[
        "segment",
        s(scan),
        "--device",
        "cpu",
        "--sensor",
        sensor,
        "--no-eval",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 0, "segment failed: {o}{e}");
    let label = fidnet::io::output::label_path(scan, &out);
    fidnet::io::scan::read_labels(&label).unwrap()
}

/// The `label` field of every segmentation cloud in the output bag, with its header and log time.
fn bag_labels(out: &Path) -> Vec<(u64, Header, Vec<u32>, Vec<u8>)> {
    let mut v = vec![];
    bag::for_each_cloud(out, SEG, &mut |_, t, c| {
        let lf = c.field("label").expect("label field");
        assert_eq!(lf.datatype, datatype::UINT32);
        let cf = c.field("class_id").expect("class_id field");
        assert_eq!(cf.datatype, datatype::UINT8);
        let (lo, co) = (lf.offset as usize, cf.offset as usize);
        let labels = c
            .point_bytes()
            .map(|p| u32::from_le_bytes(p[lo..lo + 4].try_into().unwrap()))
            .collect();
        let classes = c.point_bytes().map(|p| p[co]).collect();
        v.push((t, c.header.clone(), labels, classes));
        Ok(())
    })
    .unwrap();
    v
}

struct Case {
    name: &'static str,
    scan: PathBuf,
    sensor: &'static str,
    step: u32,
    compression: Option<mcap::Compression>,
    scans: usize,
}

fn run_case(c: &Case) {
    let dir = common::temp_dir(&format!("ros-bag-{}", c.name));
    let scan = read_scan(&c.scan, None).unwrap();
    let input = dir.join("in.mcap");
    bag::write_point_cloud_bag(
        &input,
        TOPIC,
        &clouds_of(&scan, c.scans, c.step),
        c.compression,
        Some(1 << 20),
    )
    .unwrap();
    let out = dir.join("out.mcap");
    let labels_dir = dir.join("labels");
    let (code, o, e) = bag_on_cpu(
        &input,
        TOPIC,
        &out,
        &[
            "--sensor",
            c.sensor,
            "--labels-dir",
            s(&labels_dir),
            "--filter",
            "road,sidewalk",
        ],
    );
    assert_eq!(code, 0, "{}: bag failed: {o}{e}", c.name);
    println!("{}: {o}", c.name);
    let expected = segment_labels(&c.scan, c.sensor, &dir);
    assert_eq!(expected.len(), scan.points.len());
    let got = bag_labels(&out);
    assert_eq!(
        got.len(),
        c.scans,
        "{}: one segmentation cloud per scan",
        c.name
    );
    for (i, (t, h, labels, classes)) in got.iter().enumerate() {
        assert_eq!(*t, log_time(i), "log time copied");
        assert_eq!(*h, header(i), "header copied");
        assert_eq!(
            labels, &expected,
            "{}: scan {i}: labels differ from fidnet segment",
            c.name
        );
        for (l, &k) in labels.iter().zip(classes) {
            assert_eq!(fidnet::classes::learning_map(*l as u16), k as u32);
        }
        let file =
            fidnet::io::scan::read_labels(&labels_dir.join(format!("{i:06}.label"))).unwrap();
        assert_eq!(&file, &expected, "--labels-dir file equals fidnet segment");
    }
    // Visualization: rgb is the class colour; filtered: the input's points without road/sidewalk.
    let removed = [9u32, 11];
    let kept = expected
        .iter()
        .filter(|&&l| !removed.contains(&fidnet::classes::learning_map(l as u16)))
        .count();
    let mut nvis = 0;
    bag::for_each_cloud(&out, VIS, &mut |_, _, v| {
        assert_eq!(v.num_points() as usize, scan.points.len());
        let o = v.field("rgb").unwrap().offset as usize;
        for (p, l) in v.point_bytes().zip(&expected) {
            let rgb = f32::from_le_bytes(p[o..o + 4].try_into().unwrap());
            assert_eq!(
                bag::class_of_rgb(rgb),
                fidnet::classes::learning_map(*l as u16)
            );
        }
        nvis += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(nvis, c.scans);
    let mut nfil = 0;
    bag::for_each_cloud(&out, FIL, &mut |_, _, f| {
        assert_eq!(f.num_points() as usize, kept);
        assert_eq!(f.point_step, clouds_of(&scan, 1, c.step)[0].1.point_step);
        nfil += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(nfil, c.scans);
    // The original messages are all there, byte for byte.
    let mut orig = 0;
    bag::for_each_cloud(&out, TOPIC, &mut |_, _, cl| {
        assert_eq!(cl.to_scan(PathBuf::new()).unwrap().points, scan.points);
        orig += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(orig, c.scans);
    check_channels(&out);
}

/// Schemas and channel metadata as rosbag2 writes them.
fn check_channels(out: &Path) {
    let bytes = std::fs::read(out).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
    let mut topics = vec![];
    for ch in summary.channels.values() {
        let schema = ch.schema.as_ref().expect("schema");
        assert_eq!(schema.name, "sensor_msgs/msg/PointCloud2");
        assert_eq!(schema.encoding, "ros2msg");
        assert_eq!(ch.message_encoding, "cdr");
        assert_eq!(
            ch.metadata.get("topic_type_hash").map(String::as_str),
            Some(fidnet::ros::typehash::POINT_CLOUD2_DOCUMENTED)
        );
        assert!(ch.metadata["offered_qos_profiles"].contains("reliability: 2"));
        topics.push(ch.topic.clone());
    }
    topics.sort();
    assert_eq!(topics, [FIL, SEG, VIS, TOPIC]);
    let mut reader = std::io::Cursor::new(&bytes);
    let _ = &mut reader;
    assert!(bytes.starts_with(mcap::MAGIC));
}

#[test]
fn kitti_sample_zstd_point_step_32() {
    run_case(&Case {
        name: "kitti",
        scan: common::sample_scan(),
        sensor: "hdl64",
        step: 32,
        compression: Some(mcap::Compression::Zstd),
        scans: 2,
    });
}

#[test]
fn nuscenes_ring_lz4_point_step_22() {
    run_case(&Case {
        name: "nuscenes",
        scan: common::test_data().join("nuscenes_hdl32e_LIDAR_TOP_1532402927647951.pcd.bin"),
        sensor: "hdl32e",
        step: 22,
        compression: Some(mcap::Compression::Lz4),
        scans: 2,
    });
}

#[test]
fn vlp32c_uncompressed_point_step_16() {
    run_case(&Case {
        name: "vlp32c",
        scan: common::test_data().join("rellis3d_velodyne_vlp32c_000104.bin"),
        sensor: "vlp32c",
        step: 16,
        compression: None,
        scans: 1,
    });
}

#[test]
fn the_type_hash_is_the_distributions() {
    assert_eq!(
        fidnet::ros::typehash::point_cloud2(),
        fidnet::ros::typehash::POINT_CLOUD2_DOCUMENTED
    );
}

#[test]
fn cdr_round_trip_and_layout() {
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let c = pointcloud2::cloud_from_points(header(3), &scan.points[..10], None, 16);
    let bytes = c.to_cdr();
    assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
    // sec, nanosec, frame_id length 10 ("lidar_top\0").
    assert_eq!(&bytes[4..8], &(1_700_000_003i32).to_le_bytes());
    assert_eq!(&bytes[12..16], &10u32.to_le_bytes());
    assert_eq!(&bytes[16..26], b"lidar_top\0");
    let back = PointCloud2::from_cdr(&bytes).unwrap();
    assert_eq!(back, c);
}

/// A hostile bag: the error names the message and its log time.
fn assert_refused(name: &str, cloud: PointCloud2<'_>, needle: &str) {
    let dir = common::temp_dir(&format!("ros-bag-hostile-{name}"));
    let input = dir.join("in.mcap");
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let good = pointcloud2::cloud_from_points(header(0), &scan.points[..1000], None, 16);
    bag::write_point_cloud_bag(
        &input,
        TOPIC,
        &[(log_time(0), good), (log_time(1), cloud)],
        None,
        None,
    )
    .unwrap();
    let out = dir.join("out.mcap");
    let (code, o, e) = bag_on_cpu(&input, TOPIC, &out, &[]);
    assert_ne!(code, 0, "{name}: should fail: {o}");
    assert!(!e.contains("panicked"), "{name}: {e}");
    assert!(
        e.contains("message 1 (log time 1700000000.100000000 s)"),
        "{name}: {e}"
    );
    assert!(e.contains(needle), "{name}: stderr lacks `{needle}`: {e}");
    assert!(!out.exists(), "{name}: no partial output");
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(
        leftovers.len(),
        1,
        "{name}: only the input remains: {leftovers:?}"
    );
}

fn small() -> PointCloud2<'static> {
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    pointcloud2::cloud_from_points(header(1), &scan.points[..1000], None, 16)
}

#[test]
fn hostile_big_endian() {
    let mut c = small();
    c.is_bigendian = true;
    assert_refused("big-endian", c, "big-endian");
}

#[test]
fn hostile_wrong_field_type() {
    let mut c = small();
    c.fields[0].datatype = datatype::INT16;
    assert_refused("type", c, "field `x` is INT16");
}

#[test]
fn hostile_missing_intensity() {
    let mut c = small();
    c.fields.truncate(3);
    assert_refused("missing", c, "has no `intensity` field");
}

#[test]
fn hostile_short_data() {
    let mut c = small();
    c.width += 1; // the data holds 1000 points, the header claims 1001
    c.row_step += 16;
    assert_refused("short", c, "fewer than the 16016");
}

#[test]
fn hostile_field_past_point_step() {
    let mut c = small();
    c.fields[3].offset = 14;
    assert_refused("past", c, "past point_step 16");
}

#[test]
fn hostile_truncated_bag() {
    let dir = common::temp_dir("ros-bag-truncated");
    let input = dir.join("in.mcap");
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let clouds = clouds_of(
        &Scan {
            points: scan.points[..20000].to_vec(),
            ..scan.clone()
        },
        3,
        16,
    );
    bag::write_point_cloud_bag(
        &input,
        TOPIC,
        &clouds,
        Some(mcap::Compression::Zstd),
        Some(100_000),
    )
    .unwrap();
    let bytes = std::fs::read(&input).unwrap();
    std::fs::write(&input, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = dir.join("out.mcap");
    let (code, o, e) = bag_on_cpu(&input, TOPIC, &out, &[]);
    assert_ne!(code, 0, "should fail: {o}");
    assert!(!e.contains("panicked"), "{e}");
    assert!(e.contains("truncated or corrupt"), "{e}");
    assert!(!out.exists());
}

#[test]
fn hostile_garbage_cdr_and_wrong_topic() {
    // A message that is not CDR at all.
    let dir = common::temp_dir("ros-bag-garbage");
    let input = dir.join("in.mcap");
    bag::write_point_cloud_bag(&input, TOPIC, &[(5, small())], None, None).unwrap();
    let (code, _, e) = bag_on_cpu(&input, "/nope", &dir.join("o.mcap"), &[]);
    assert_ne!(code, 0);
    assert!(e.contains("no message on topic `/nope`"), "{e}");
    for bytes in [
        &b"\x00\x01\x00\x00\xff\xff\xff\x7f"[..],
        &b"\x07\x07"[..],
        &[][..],
    ] {
        let err = PointCloud2::from_cdr(bytes).unwrap_err();
        assert!(!err.to_string().is_empty());
    }
    // An output over the input is refused.
    let (code, _, e) = bag_on_cpu(&input, TOPIC, &input, &[]);
    assert_ne!(code, 0);
    assert!(e.contains("refusing to write there"), "{e}");
}

/// The sample rotated about z by `deg` degrees (a different scan for the network, same points).
fn rotated(points: &[[f32; 4]], deg: f32) -> Vec<[f32; 4]> {
    let (s, c) = deg.to_radians().sin_cos();
    points
        .iter()
        .map(|p| [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2], p[3]])
        .collect()
}

/// A 20-scan bag (the sample rotated by 0°, 18°, … 342°, zstd chunks, plus a second topic):
/// labels equal `fidnet segment` on the same points for every scan; prints the time per scan and
/// the peak memory `fidnet bag` reports.
#[test]
fn twenty_scan_bag_equals_segment() {
    let dir = common::temp_dir("ros-bag-twenty");
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let scans: Vec<Vec<[f32; 4]>> = (0..20)
        .map(|i| rotated(&scan.points, 18.0 * i as f32))
        .collect();
    let bins = dir.join("bins");
    std::fs::create_dir_all(&bins).unwrap();
    let mut clouds = vec![];
    for (i, pts) in scans.iter().enumerate() {
        fidnet::io::scan::write_kitti_bin(&bins.join(format!("{i:06}.bin")), pts).unwrap();
        clouds.push((
            log_time(i),
            pointcloud2::cloud_from_points(header(i), pts, None, 16),
        ));
    }
    let input = dir.join("twenty.mcap");
    bag::write_point_cloud_bag(&input, TOPIC, &clouds, Some(mcap::Compression::Zstd), None)
        .unwrap();
    drop(clouds);
    let out = dir.join("out.mcap");
    let t = std::time::Instant::now();
    let (code, o, e) = bag_on_cpu(&input, TOPIC, &out, &["--png", s(&dir.join("png"))]);
    let secs = t.elapsed().as_secs_f64();
    assert_eq!(code, 0, "{o}{e}");
    println!("{o}");
    let seg_out = dir.join("segment-out");
    let (code, o2, e2) = fidnet(&[
        "segment",
        s(&bins),
        "--device",
        "cpu",
        "--no-eval",
        "--out",
        s(&seg_out),
    ]);
    assert_eq!(code, 0, "{o2}{e2}");
    let got = bag_labels(&out);
    assert_eq!(got.len(), 20);
    for (i, (_, _, labels, _)) in got.iter().enumerate() {
        let bin = bins.join(format!("{i:06}.bin"));
        let exp =
            fidnet::io::scan::read_labels(&fidnet::io::output::label_path(&bin, &seg_out)).unwrap();
        assert_eq!(labels, &exp, "scan {i}: labels differ from fidnet segment");
    }
    assert!(dir.join("png/000019_bev.png").is_file());
    println!(
        "twenty-scan bag: {} MB in, {} MB out, labels of all 20 scans equal fidnet segment; {:.2} s per scan (fidnet bag wall time {secs:.1} s)",
        std::fs::metadata(&input).unwrap().len() / 1_000_000,
        std::fs::metadata(&out).unwrap().len() / 1_000_000,
        secs / 20.0
    );
    if let Ok(keep) = std::env::var("FIDNET_KEEP_BEV") {
        std::fs::copy(dir.join("png/000000_bev.png"), keep).unwrap();
    }
}

// ------------------------------------------------------------------------------------------------
// Issue 25: one output rule, all or nothing, declared sizes, topics, field names, rings.

/// The files in `dir` (none when it does not exist).
fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// A small bag of `n` good clouds of the sample on TOPIC.
fn good_bag(path: &Path, n: usize) {
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let clouds: Vec<_> = (0..n)
        .map(|i| {
            (
                log_time(i),
                pointcloud2::cloud_from_points(header(i), &scan.points[..3000], None, 16),
            )
        })
        .collect();
    bag::write_point_cloud_bag(path, TOPIC, &clouds, None, None).unwrap();
}

/// `--labels-dir` and `--png` outputs are compared with the input bag: a bag carrying the name
/// a label or picture file would get, or hard-linked under one, is refused and unchanged; `--out`
/// under a label file's name is refused as two outputs of one file. Nothing is written.
#[test]
fn bag_outputs_never_replace_the_input_or_each_other() {
    let dir = common::temp_dir("ros-bag-out-over-in");
    let labels = dir.join("labels");
    std::fs::create_dir_all(&labels).unwrap();
    let input = labels.join("000000.label");
    good_bag(&input, 2);
    let before = std::fs::read(&input).unwrap();
    let out = dir.join("out.mcap");
    let (code, _, e) = bag_on_cpu(&input, TOPIC, &out, &["--labels-dir", s(&labels)]);
    assert_ne!(code, 0);
    assert!(
        e.contains("refusing to write there") && e.contains("000000.label"),
        "{e}"
    );
    assert_eq!(std::fs::read(&input).unwrap(), before);
    // A picture name.
    let png = dir.join("png");
    std::fs::create_dir_all(&png).unwrap();
    let input2 = png.join("000001_bev.png");
    std::fs::copy(&input, &input2).unwrap();
    let (code, _, e) = bag_on_cpu(&input2, TOPIC, &out, &["--png", s(&png)]);
    assert_ne!(code, 0);
    assert!(
        e.contains("refusing to write there") && e.contains("000001_bev.png"),
        "{e}"
    );
    // A hard link of the input under a label file's name.
    let plain = dir.join("in.mcap");
    good_bag(&plain, 2);
    let plain_before = std::fs::read(&plain).unwrap();
    let linked = dir.join("linked");
    std::fs::create_dir_all(&linked).unwrap();
    std::fs::hard_link(&plain, linked.join("000001.label")).unwrap();
    let (code, _, e) = bag_on_cpu(&plain, TOPIC, &out, &["--labels-dir", s(&linked)]);
    assert_ne!(code, 0);
    assert!(
        e.contains("refusing to write there") && e.contains("in.mcap"),
        "{e}"
    );
    assert_eq!(std::fs::read(&plain).unwrap(), plain_before);
    // --out equal to one of the --labels-dir files.
    let l2 = dir.join("l2");
    let (code, _, e) = bag_on_cpu(
        &plain,
        TOPIC,
        &l2.join("000001.label"),
        &["--labels-dir", s(&l2)],
    );
    assert_ne!(code, 0);
    assert!(
        e.contains("it is both the output bag and the label file"),
        "{e}"
    );
    assert!(files_in(&l2).is_empty(), "{:?}", files_in(&l2));
    assert!(!out.exists());
}

/// A bag whose second message is invalid, or whose last chunk has a bad CRC: exit 1, and none of
/// the run's outputs (bag, labels, pictures) are left, although the first message was segmented.
#[test]
fn a_failed_bag_run_leaves_no_output() {
    let dir = common::temp_dir("ros-bag-all-or-nothing");
    let input = dir.join("in.mcap");
    let mut bad = small();
    bad.is_bigendian = true;
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let good = pointcloud2::cloud_from_points(header(0), &scan.points[..3000], None, 16);
    bag::write_point_cloud_bag(
        &input,
        TOPIC,
        &[(log_time(0), good), (log_time(1), bad)],
        None,
        None,
    )
    .unwrap();
    let (labels, png, out) = (dir.join("labels"), dir.join("png"), dir.join("out.mcap"));
    let run = |input: &Path| {
        bag_on_cpu(
            input,
            TOPIC,
            &out,
            &["--labels-dir", s(&labels), "--png", s(&png)],
        )
    };
    let (code, o, e) = run(&input);
    assert_ne!(code, 0, "{o}");
    assert!(
        o.contains("[scan 1]"),
        "the first message was segmented: {o}"
    );
    assert!(e.contains("message 1"), "{e}");
    assert!(files_in(&labels).is_empty(), "{:?}", files_in(&labels));
    assert!(files_in(&png).is_empty(), "{:?}", files_in(&png));
    assert!(!out.exists());
    // A bad CRC in the last of three chunks (uncompressed, one message each).
    let crc = dir.join("crc.mcap");
    let clouds: Vec<_> = (0..3)
        .map(|i| {
            (
                log_time(i),
                pointcloud2::cloud_from_points(header(i), &scan.points[..3000], None, 16),
            )
        })
        .collect();
    bag::write_point_cloud_bag(&crc, TOPIC, &clouds, None, Some(1000)).unwrap();
    let mut bytes = std::fs::read(&crc).unwrap();
    let chunks: Vec<_> = chunk_records(&bytes)
        .into_iter()
        .filter(|c| c.1 > 40_000)
        .collect();
    assert_eq!(chunks.len(), 3, "one chunk per message: {chunks:?}");
    let (at, len) = chunks[2];
    bytes[at + len / 2] ^= 0x55;
    std::fs::write(&crc, &bytes).unwrap();
    let (code, o, e) = run(&crc);
    assert_ne!(code, 0, "{o}");
    assert!(e.to_lowercase().contains("crc"), "{e}");
    assert!(o.contains("[scan 2]"), "two messages were segmented: {o}");
    assert!(files_in(&labels).is_empty(), "{:?}", files_in(&labels));
    assert!(files_in(&png).is_empty(), "{:?}", files_in(&png));
    assert!(!out.exists());
    // And the same bag intact writes all of them.
    bag::write_point_cloud_bag(&crc, TOPIC, &clouds, None, Some(1000)).unwrap();
    let (code, o, e) = run(&crc);
    assert_eq!(code, 0, "{o}{e}");
    assert_eq!(
        files_in(&labels),
        ["000000.label", "000001.label", "000002.label"]
    );
    assert_eq!(
        files_in(&png),
        ["000000_bev.png", "000001_bev.png", "000002_bev.png"]
    );
}

/// (offset, length) of the body of every top-level chunk record (opcode 0x06), walked from the
/// MCAP specification independently of fidnet's reader.
fn chunk_records(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut v = vec![];
    let mut pos = 8;
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if op == 0x06 {
            v.push((pos + 9, len));
        }
        if op == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    v
}

/// A 33 KB chunk that honestly declares 1 GiB (and 2 GiB, 4 GiB) of zeros, one declaring 512 MiB
/// (the record limit) in 16 KB, and lengths past the end are refused from their headers: the error
/// names the declared size, so nothing was decompressed to find it. (The time and peak memory are
/// measured outside the tests: see the report of issue 25.)
#[test]
fn declared_sizes_are_refused_before_decompressing() {
    let dir = common::temp_dir("ros-bag-declared");
    let out = dir.join("out.mcap");
    for (name, size, needle) in [
        (
            "1g",
            1u64 << 30,
            "1073741824 bytes exceeds the limit of 536870912",
        ),
        (
            "2g",
            2 << 30,
            "2147483648 bytes exceeds the limit of 536870912",
        ),
        ("4g", (4 << 30) - 1, "4294967295 bytes exceeds the limit"),
        ("512m", 512 << 20, "exceeds the limit of 1000:1"),
    ] {
        let input = dir.join(format!("zeros-{name}.mcap"));
        let bytes = fidnet::ros::declared::zeros_chunk_bag(size);
        assert!(bytes.len() < 140_000, "{name}: {} bytes", bytes.len());
        std::fs::write(&input, bytes).unwrap();
        let (code, _, e) = bag_on_cpu(&input, TOPIC, &out, &[]);
        assert_ne!(code, 0, "{name}");
        assert!(e.contains(needle) && e.contains(s(&input)), "{name}: {e}");
        assert!(!out.exists());
    }
    // A record whose length runs past the end of the file.
    let input = dir.join("long.mcap");
    good_bag(&input, 1);
    let mut bytes = std::fs::read(&input).unwrap();
    let (at, _) = chunk_records(&bytes)[0];
    bytes[at - 8..at].copy_from_slice(&(1u64 << 40).to_le_bytes());
    std::fs::write(&input, &bytes).unwrap();
    let (code, _, e) = bag_on_cpu(&input, TOPIC, &out, &[]);
    assert_ne!(code, 0);
    assert!(
        e.contains("truncated or corrupt bag") && e.contains("declares 1099511627776 bytes"),
        "{e}"
    );
}

/// `--namespace` that puts an output topic on the input topic, or on another topic of the bag, is
/// refused before anything is written.
#[test]
fn output_topics_never_land_on_input_topics() {
    let dir = common::temp_dir("ros-bag-topics");
    let input = dir.join("in.mcap");
    let topic = "/x/output/pointcloud/segmentation";
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let c = pointcloud2::cloud_from_points(header(0), &scan.points[..3000], None, 16);
    bag::write_point_cloud_bag(&input, topic, &[(log_time(0), c)], None, None).unwrap();
    let out = dir.join("out.mcap");
    let (code, _, e) = bag_on_cpu(&input, topic, &out, &["--namespace", "/x"]);
    assert_ne!(code, 0);
    assert!(e.contains("is the input topic"), "{e}");
    assert!(!out.exists());
    // Segmenting another topic of the same bag: its copy would share a topic with an output.
    let two = dir.join("two.mcap");
    write_two_topics(&two, topic);
    let (code, _, e) = bag_on_cpu(&two, TOPIC, &out, &["--namespace", "/x"]);
    assert_ne!(code, 0);
    assert!(
        e.contains("already has a topic /x/output/pointcloud/segmentation"),
        "{e}"
    );
    assert!(!out.exists());
    // The default namespace is fine.
    let (code, o, e) = bag_on_cpu(&two, TOPIC, &out, &[]);
    assert_eq!(code, 0, "{o}{e}");
}

/// A bag with a cloud on TOPIC and one on `other`.
fn write_two_topics(path: &Path, other: &str) {
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let c = pointcloud2::cloud_from_points(header(0), &scan.points[..3000], None, 16);
    let f = std::fs::File::create(path).unwrap();
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(f))
        .unwrap();
    let schema = w
        .add_schema(
            pointcloud2::TYPE_NAME,
            "ros2msg",
            fidnet::ros::POINT_CLOUD2_MSG_DEFINITION.as_bytes(),
        )
        .unwrap();
    let meta = bag::point_cloud2_channel_metadata();
    for (i, t) in [TOPIC, other].iter().enumerate() {
        let ch = w.add_channel(schema, t, "cdr", &meta).unwrap();
        let h = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: log_time(i),
            publish_time: log_time(i),
        };
        w.write_to_known_channel(&h, &c.to_cdr()).unwrap();
    }
    w.finish().unwrap();
}

/// Two fields named `x`: refused, naming both (the first used to win silently).
#[test]
fn hostile_duplicate_field_names() {
    let mut c = small();
    c.fields[1].name = "x".into();
    assert_refused("dup", c, "fields 0 and 1 are both named `x`");
}

/// A ring field counting to 199 with 64 rows: an error with the count (68 % of the cloud), not
/// label 0 for those points.
#[test]
fn hostile_ring_past_the_rows() {
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let rings: Vec<u16> = (0..1000).map(|i| (i % 200) as u16).collect();
    let c = pointcloud2::cloud_from_points(header(1), &scan.points[..1000], Some(&rings), 18);
    // 136 of every 200 points have a ring of 64..=199.
    assert_refused(
        "ring",
        c,
        "680 of 1000 points have a ring value of 64 or more (largest 199)",
    );
}

/// Writes the hostile bags of issue 25's before/after table to `$FIDNET_ISSUE25_CASES` (topic `/t`):
/// good.mcap (2 clouds), bad2.mcap (second cloud big-endian), ring.mcap (ring to 199),
/// dup.mcap (two `x` fields), nstopic.mcap (topic /x/output/pointcloud/segmentation), and
/// gt999.label / pred999.label.
#[test]
#[ignore]
fn write_issue25_cases() {
    let Ok(root) = std::env::var("FIDNET_ISSUE25_CASES") else {
        return;
    };
    let dir = Path::new(&root);
    std::fs::create_dir_all(dir).unwrap();
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let cloud = |i| pointcloud2::cloud_from_points(header(i), &scan.points[..3000], None, 16);
    let write = |name: &str, topic: &str, clouds: Vec<PointCloud2<'_>>| {
        let c: Vec<_> = clouds
            .into_iter()
            .enumerate()
            .map(|(i, c)| (log_time(i), c))
            .collect();
        bag::write_point_cloud_bag(&dir.join(name), topic, &c, None, None).unwrap();
    };
    write("good.mcap", "/t", vec![cloud(0), cloud(1)]);
    let mut bad = cloud(1);
    bad.is_bigendian = true;
    write("bad2.mcap", "/t", vec![cloud(0), bad]);
    let rings: Vec<u16> = (0..3000).map(|i| (i % 200) as u16).collect();
    let ring = pointcloud2::cloud_from_points(header(0), &scan.points[..3000], Some(&rings), 18);
    write("ring.mcap", "/t", vec![ring]);
    let mut dup = cloud(0);
    dup.fields[1].name = "x".into();
    write("dup.mcap", "/t", vec![dup]);
    write(
        "nstopic.mcap",
        "/x/output/pointcloud/segmentation",
        vec![cloud(0)],
    );
    fidnet::io::scan::write_labels(&dir.join("gt999.label"), &[10, 999, 40, 0xFFFF]).unwrap();
    fidnet::io::scan::write_labels(&dir.join("pred999.label"), &[10, 10, 40, 40]).unwrap();
}
