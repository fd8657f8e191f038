//! `fidnet bag` on rosbag2 MCAP files built from the real scans: labels equal `fidnet segment` on
//! the same points (KITTI intensity, nuScenes ring, VLP-32C; point steps 16, 22 and 32; zstd, lz4
//! and uncompressed chunks), outputs with the input's header, timestamps, schemas and metadata, and
//! hostile bags (truncated, wrong field types, big-endian, short data, missing fields) refused with
//! errors naming the message index and log time. Offline: no network.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use fidnet::ros::bag;
use fidnet::ros::pointcloud2::{self, datatype, Header, PointCloud2, Time};
use fidnet::scan::{read_scan, Scan};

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
    let label = fidnet::output::label_path(scan, &out);
    fidnet::scan::read_labels(&label).unwrap()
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
        let file = fidnet::scan::read_labels(&labels_dir.join(format!("{i:06}.label"))).unwrap();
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
        fidnet::scan::write_kitti_bin(&bins.join(format!("{i:06}.bin")), pts).unwrap();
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
        let exp = fidnet::scan::read_labels(&fidnet::output::label_path(&bin, &seg_out)).unwrap();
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
