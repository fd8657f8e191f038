//! Scan readers and `.label` I/O on the real scans in `tests/data/` and `data/sample/` (their README.md
//! says where each file comes from and lists the numbers asserted here). PCD and PLY files are written by the tests themselves
//! from those real scans and must read back exactly.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use fidnet::io::scan::{
    instance, read_labels, read_labels_bytes, read_scan, read_scan_bytes, semantic,
    write_kitti_bin, write_labels, Scan, ScanFormat,
};
use fidnet::Error;

// ---------------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------------

const OUSTER: &str = "rellis3d_ouster_os1_64_000104";
const VLP32C: &str = "rellis3d_velodyne_vlp32c_000104.bin";
const NUSCENES: &str = "nuscenes_hdl32e_LIDAR_TOP_1532402927647951.pcd.bin";

/// A real scan from `tests/data/` (part of the repository).
fn real(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name);
    assert!(p.is_file(), "real test scan {} is missing", p.display());
    p
}

/// The bundled SemanticKITTI frame (`data/sample/000000.{ext}`).
fn kitti(ext: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("data/sample/000000.{ext}"))
}

/// A fresh, empty folder under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("fidnet-scan-io-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
    /// Names of the entries in the folder, sorted.
    fn entries(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(&self.0, std::fs::Permissions::from_mode(0o755));
        }
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn file_name(p: &Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

/// The message of an `Error::Format`, checked to name the file.
fn format_error(r: fidnet::Result<Scan>, path: &Path) -> String {
    match r {
        Err(e @ Error::Format { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains(&file_name(path)),
                "message does not name the file: {msg}"
            );
            msg
        }
        Err(other) => panic!("expected Error::Format, got {other:?}"),
        Ok(s) => panic!(
            "expected Error::Format, got a scan of {} points",
            s.points.len()
        ),
    }
}

fn assert_contains(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "message lacks '{p}': {msg}");
    }
}

fn min_max(points: &[[f32; 4]], c: usize) -> (f32, f32) {
    points
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[c]), hi.max(p[c]))
        })
}

/// `actual` equals the README's 3-decimal figure `expected`.
fn assert_near(actual: f32, expected: f64, what: &str) {
    assert!(
        (actual as f64 - expected).abs() < 6e-4,
        "{what}: {actual} is not {expected}"
    );
}

fn counts<T: Ord + Copy>(v: impl IntoIterator<Item = T>) -> BTreeMap<T, usize> {
    let mut m = BTreeMap::new();
    for x in v {
        *m.entry(x).or_insert(0) += 1;
    }
    m
}

fn kitti_scan() -> Scan {
    read_scan(&kitti("bin"), None).unwrap()
}

fn nuscenes_scan() -> Scan {
    read_scan(&real(NUSCENES), None).unwrap()
}

/// The first `n` points of the SemanticKITTI frame.
fn kitti_head(n: usize) -> Vec<[f32; 4]> {
    kitti_scan().points[..n].to_vec()
}

fn put_f32(b: &mut Vec<u8>, v: f32) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn put_f64(b: &mut Vec<u8>, v: f64) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn bin_bytes(points: &[[f32; 4]]) -> Vec<u8> {
    let mut b = Vec::new();
    for p in points {
        for &v in p {
            put_f32(&mut b, v);
        }
    }
    b
}

// ---------------------------------------------------------------------------------------------------
// Real scans
// ---------------------------------------------------------------------------------------------------

#[test]
fn semantickitti_bin_matches_readme() {
    let path = kitti("bin");
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points.len(), 124668);
    assert_eq!(scan.ring, None);
    assert_eq!(scan.source, path);
    let (xlo, xhi) = min_max(&scan.points, 0);
    assert_near(xlo, -78.087, "x min");
    assert_near(xhi, 77.967, "x max");
    let (ylo, yhi) = min_max(&scan.points, 1);
    assert_near(ylo, -55.723, "y min");
    assert_near(yhi, 44.879, "y max");
    let (zlo, zhi) = min_max(&scan.points, 2);
    assert_near(zlo, -11.557, "z min");
    assert_near(zhi, 2.825, "z max");
    let (ilo, ihi) = min_max(&scan.points, 3);
    assert_eq!(ilo, 0.0);
    assert_eq!(ihi, 0.99);
    assert!(scan.points.iter().all(|p| p.iter().all(|v| v.is_finite())));
    assert!(!scan.points.iter().any(|p| p[..3] == [0.0; 3]));
}

#[test]
fn semantickitti_labels_match_readme() {
    let labels = read_labels(&kitti("label")).unwrap();
    assert_eq!(labels.len(), 124668);
    let sem = counts(labels.iter().map(|&l| semantic(l)));
    let expected: BTreeMap<u16, usize> = [
        (0, 2184),
        (1, 4),
        (10, 4234),
        (40, 34228),
        (44, 3268),
        (48, 26360),
        (50, 18268),
        (51, 370),
        (52, 1471),
        (60, 1053),
        (70, 27123),
        (71, 1192),
        (72, 2964),
        (80, 532),
        (81, 102),
        (99, 1227),
        (255, 88),
    ]
    .into_iter()
    .collect();
    assert_eq!(sem, expected);
    let instances: BTreeSet<u16> = labels.iter().map(|&l| instance(l)).collect();
    assert_eq!(instances.len(), 15, "{instances:?}");
}

#[test]
fn ouster_bin_and_labels_match_readme() {
    let scan = read_scan(&real(&format!("{OUSTER}.bin")), None).unwrap();
    assert_eq!(scan.points.len(), 131072);
    assert_eq!(scan.points.len(), 64 * 2048);
    // README's "all-zero (no return)" points: x = y = z = 0; 7266 of them also have intensity 0.
    let no_return: Vec<bool> = scan.points.iter().map(|p| p[..3] == [0.0; 3]).collect();
    assert_eq!(no_return.iter().filter(|&&z| z).count(), 53364);
    assert_eq!(scan.points.iter().filter(|p| **p == [0.0; 4]).count(), 7266);
    let (xlo, xhi) = min_max(&scan.points, 0);
    assert_near(xlo, -49.540, "x min");
    assert_near(xhi, 91.349, "x max");
    let (_, ihi) = min_max(&scan.points, 3);
    assert!(ihi > 0.0115 && ihi < 0.0116, "intensity max {ihi}");

    let labels = read_labels(&real(&format!("{OUSTER}.label"))).unwrap();
    assert_eq!(labels.len(), 131072);
    let sem = counts(labels.iter().map(|&l| semantic(l)));
    let expected: BTreeMap<u16, usize> = [
        (0, 68284),
        (3, 18040),
        (4, 17872),
        (17, 1310),
        (18, 595),
        (19, 3360),
        (23, 20242),
        (31, 1269),
        (33, 100),
    ]
    .into_iter()
    .collect();
    assert_eq!(sem, expected);
    assert!(labels.iter().all(|&l| instance(l) == 0));
    assert!(labels.iter().zip(&no_return).all(|(&l, &z)| !z || l == 0));
}

#[test]
fn vlp32c_bin_matches_readme() {
    let scan = read_scan(&real(VLP32C), None).unwrap();
    assert_eq!(scan.points.len(), 37334);
    let (xlo, xhi) = min_max(&scan.points, 0);
    assert_near(xlo, -109.829, "x min");
    assert_near(xhi, 109.822, "x max");
    let (zlo, zhi) = min_max(&scan.points, 2);
    assert_near(zlo, -4.437, "z min");
    assert_near(zhi, 12.383, "z max");
    assert_eq!(min_max(&scan.points, 3), (0.0, 235.0));
}

#[test]
fn nuscenes_pcd_bin_has_rings() {
    let path = real(NUSCENES);
    assert_eq!(ScanFormat::from_path(&path), Some(ScanFormat::NuScenesBin));
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points.len(), 34688);
    let ring = scan.ring.as_ref().expect("nuScenes scans carry rings");
    assert_eq!(ring.len(), 34688);
    let distinct: BTreeSet<u16> = ring.iter().copied().collect();
    assert_eq!(distinct, (0..=31).collect());
    let (xlo, xhi) = min_max(&scan.points, 0);
    assert_near(xlo, -57.996, "x min");
    assert_near(xhi, 96.853, "x max");
    assert_eq!(min_max(&scan.points, 3), (0.0, 255.0));
}

#[test]
fn read_scan_bytes_matches_read_scan() {
    for path in [kitti("bin"), real(NUSCENES)] {
        let bytes = std::fs::read(&path).unwrap();
        let a = read_scan(&path, None).unwrap();
        let b = read_scan_bytes(&bytes, None, &path).unwrap();
        assert_eq!(a, b);
    }
}

#[test]
fn format_from_argument_or_name() {
    let dir = TempDir::new("format");
    let odd = dir.path("frame.xyz");
    std::fs::copy(kitti("bin"), &odd).unwrap();
    let msg = format_error(read_scan(&odd, None), &odd);
    assert_contains(
        &msg,
        &["unknown extension", "--format bin|nuscenes|pcd|ply"],
    );
    let scan = read_scan(&odd, Some(ScanFormat::KittiBin)).unwrap();
    assert_eq!(scan.points, kitti_scan().points);
    assert_eq!(
        ScanFormat::from_path(Path::new("A.PCD.BIN")),
        Some(ScanFormat::NuScenesBin)
    );
    assert_eq!(
        ScanFormat::from_path(Path::new("x.ply")),
        Some(ScanFormat::Ply)
    );
}

#[test]
fn non_finite_coordinates_are_kept() {
    let pts = [
        [f32::NAN, 1.0, 2.0, 0.5],
        [f32::INFINITY, f32::NEG_INFINITY, 0.0, 0.0],
        [1.0, 2.0, 3.0, 4.0],
    ];
    let scan = read_scan_bytes(
        &bin_bytes(&pts),
        Some(ScanFormat::KittiBin),
        Path::new("n.bin"),
    )
    .unwrap();
    assert_eq!(scan.points.len(), 3);
    assert!(scan.points[0][0].is_nan());
    assert_eq!(scan.points[1][..2], [f32::INFINITY, f32::NEG_INFINITY]);
    assert_eq!(scan.points[2], pts[2]);

    let pcd = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n\
               POINTS 2\nDATA ascii\nnan nan nan\n1.5 -inf 2\n";
    let scan = read_scan_bytes(pcd.as_bytes(), None, Path::new("n.pcd")).unwrap();
    assert!(scan.points[0][..3].iter().all(|v| v.is_nan()));
    assert_eq!(scan.points[1], [1.5, f32::NEG_INFINITY, 2.0, 0.0]);
}

// ---------------------------------------------------------------------------------------------------
// PCD written from real scans
// ---------------------------------------------------------------------------------------------------

#[test]
fn pcd_ascii_round_trip_semantickitti() {
    let pts = kitti_head(1000);
    let dir = TempDir::new("pcd-ascii");
    let path = dir.path("kitti.pcd");
    // Extra fields interleaved: `t` (uint32) between y and z, packed `rgb` at the end.
    let mut s = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y t z intensity rgb\n\
         SIZE 4 4 4 4 4 4\nTYPE F F U F F F\nCOUNT 1 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\n\
         VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n",
        n = pts.len()
    );
    for (i, p) in pts.iter().enumerate() {
        s += &format!(
            "{:?} {:?} {} {:?} {:?} 4.2108e+06\n",
            p[0],
            p[1],
            i * 100,
            p[2],
            p[3]
        );
    }
    std::fs::write(&path, s).unwrap();
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points, pts);
    assert_eq!(scan.ring, None);
}

#[test]
fn pcd_binary_round_trip_nuscenes_with_ring() {
    let src = nuscenes_scan();
    let ring = src.ring.clone().unwrap();
    let dir = TempDir::new("pcd-binary");
    let path = dir.path("nuscenes.pcd");
    let n = src.points.len();
    // Padding `_` (3 bytes), ring as uint16, a float64 `t` after it.
    let mut b = format!(
        "VERSION 0.7\r\nFIELDS x y z _ intensity ring t\r\nSIZE 4 4 4 1 4 2 8\r\nTYPE F F F U F U F\r\n\
         COUNT 1 1 1 3 1 1 1\r\nWIDTH {n}\r\nHEIGHT 1\r\nPOINTS {n}\r\nDATA binary\r\n"
    )
    .into_bytes();
    for (i, (p, r)) in src.points.iter().zip(&ring).enumerate() {
        for &v in &p[..3] {
            put_f32(&mut b, v);
        }
        b.extend_from_slice(&[0xAB, 0xCD, 0xEF]);
        put_f32(&mut b, p[3]);
        b.extend_from_slice(&r.to_le_bytes());
        put_f64(&mut b, i as f64 * 1e-6);
    }
    std::fs::write(&path, &b).unwrap();
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points, src.points);
    assert_eq!(scan.ring, Some(ring));
}

#[test]
fn pcd_binary_double_xyz_semantickitti() {
    let pts = kitti_head(1000);
    let dir = TempDir::new("pcd-f64");
    let path = dir.path("kitti_f64.pcd");
    // x, y, z as float64, intensity under the alias `remission`, an `rgb` between them.
    let mut b = b"VERSION 0.7\nFIELDS x y z rgb remission\nSIZE 8 8 8 4 4\nTYPE F F F U F\n\
        COUNT 1 1 1 1 1\nWIDTH 1000\nHEIGHT 1\nPOINTS 1000\nDATA binary\n"
        .to_vec();
    for p in &pts {
        for &v in &p[..3] {
            put_f64(&mut b, v as f64);
        }
        b.extend_from_slice(&0x00FF8040u32.to_le_bytes());
        put_f32(&mut b, p[3]);
    }
    std::fs::write(&path, &b).unwrap();
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points, pts);
}

#[test]
fn pcd_ascii_nuscenes_ring_as_float_and_double_xyz() {
    let src = nuscenes_scan();
    let ring = src.ring.clone().unwrap();
    let dir = TempDir::new("pcd-ascii-ring");
    let path = dir.path("nuscenes_ascii.pcd");
    // No COUNT line (PCD 0.6 style), POINTS from WIDTH × HEIGHT, intensity named `i`, ring as float32.
    let n = src.points.len();
    let mut s = format!(
        "FIELDS x y z i ring\nSIZE 8 8 8 4 4\nTYPE F F F F F\nWIDTH {}\nHEIGHT 2\nDATA ascii\n",
        n / 2
    );
    assert_eq!(n % 2, 0);
    for (p, r) in src.points.iter().zip(&ring) {
        s += &format!(
            "{:?} {:?} {:?} {:?} {:?}\n",
            p[0] as f64, p[1] as f64, p[2] as f64, p[3], *r as f32
        );
    }
    std::fs::write(&path, s).unwrap();
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points, src.points);
    assert_eq!(scan.ring, Some(ring));
}

#[test]
fn pcd_without_intensity_reads_zero() {
    let pts = kitti_head(10);
    let mut s =
        String::from("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 10\nDATA ascii\n");
    for p in &pts {
        s += &format!("{:?} {:?} {:?}\n", p[0], p[1], p[2]);
    }
    let scan = read_scan_bytes(s.as_bytes(), Some(ScanFormat::Pcd), Path::new("noi.pcd")).unwrap();
    let expected: Vec<[f32; 4]> = pts.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect();
    assert_eq!(scan.points, expected);
}

// ---------------------------------------------------------------------------------------------------
// PLY written from real scans
// ---------------------------------------------------------------------------------------------------

#[test]
fn ply_ascii_round_trip_semantickitti() {
    let pts = kitti_head(1000);
    let dir = TempDir::new("ply-ascii");
    let path = dir.path("kitti.ply");
    // A fixed-size element before the vertices (skipped), colours interleaved, faces after (ignored).
    let mut s = String::from(
        "ply\nformat ascii 1.0\ncomment written by scan_io test\nelement camera 1\nproperty float view_px\n\
         property float view_py\nelement vertex 1000\nproperty float x\nproperty float y\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float z\n\
         property float intensity\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n\
         0.5 0.25\n",
    );
    for p in &pts {
        s += &format!("{:?} {:?} 255 128 0 {:?} {:?}\n", p[0], p[1], p[2], p[3]);
    }
    s += "3 0 1 2\n4 3 4 5 6\n";
    std::fs::write(&path, s).unwrap();
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points, pts);
    assert_eq!(scan.ring, None);
}

/// A binary little-endian PLY of the nuScenes scan: double x, y, z, CloudCompare-style
/// `scalar_Intensity`, colours, ring as ushort, then a face element.
fn nuscenes_ply_binary(src: &Scan) -> Vec<u8> {
    let ring = src.ring.as_ref().unwrap();
    let mut b = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty double x\nproperty double y\n\
         property double z\nproperty float scalar_Intensity\nproperty uchar red\nproperty uchar green\n\
         property uchar blue\nproperty ushort ring\nproperty float t\nelement face 1\n\
         property list uchar int vertex_indices\nend_header\n",
        src.points.len()
    )
    .into_bytes();
    for (i, (p, r)) in src.points.iter().zip(ring).enumerate() {
        for &v in &p[..3] {
            put_f64(&mut b, v as f64);
        }
        put_f32(&mut b, p[3]);
        b.extend_from_slice(&[10, 20, 30]);
        b.extend_from_slice(&r.to_le_bytes());
        put_f32(&mut b, i as f32);
    }
    b.push(3);
    for v in [0i32, 1, 2] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b
}

#[test]
fn ply_binary_round_trip_nuscenes_with_ring() {
    let src = nuscenes_scan();
    let dir = TempDir::new("ply-binary");
    let path = dir.path("nuscenes.ply");
    std::fs::write(&path, nuscenes_ply_binary(&src)).unwrap();
    let scan = read_scan(&path, None).unwrap();
    assert_eq!(scan.points, src.points);
    assert_eq!(scan.ring, src.ring);
}

#[test]
fn ply_binary_float_xyz_semantickitti() {
    let pts = kitti_head(1000);
    let dir = TempDir::new("ply-binary-f32");
    let path = dir.path("kitti.ply");
    let mut b = b"ply\r\nformat binary_little_endian 1.0\r\nelement vertex 1000\r\nproperty float32 x\r\n\
        property float32 y\r\nproperty float32 z\r\nproperty uint8 alpha\r\nproperty float32 remission\r\n\
        end_header\r\n"
        .to_vec();
    for p in &pts {
        for &v in &p[..3] {
            put_f32(&mut b, v);
        }
        b.push(7);
        put_f32(&mut b, p[3]);
    }
    std::fs::write(&path, &b).unwrap();
    assert_eq!(read_scan(&path, None).unwrap().points, pts);
}

// ---------------------------------------------------------------------------------------------------
// Bad inputs
// ---------------------------------------------------------------------------------------------------

#[test]
fn bin_size_not_multiple_of_16() {
    let dir = TempDir::new("bin-size");
    let path = dir.path("cut.bin");
    let mut b = bin_bytes(&kitti_head(1000));
    b.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7]);
    std::fs::write(&path, &b).unwrap();
    let msg = format_error(read_scan(&path, None), &path);
    assert_contains(&msg, &["16007", "multiple of 16 bytes"]);
}

#[test]
fn nuscenes_size_not_multiple_of_20() {
    let dir = TempDir::new("nus-size");
    let path = dir.path("cut.pcd.bin");
    let b = std::fs::read(real(NUSCENES)).unwrap();
    std::fs::write(&path, &b[..20 * 100 + 16]).unwrap();
    let msg = format_error(read_scan(&path, None), &path);
    assert_contains(&msg, &["2016", "multiple of 20 bytes"]);
}

#[test]
fn nuscenes_bad_ring_names_the_point() {
    let real = std::fs::read(real(NUSCENES)).unwrap();
    let path = Path::new("bad_ring.pcd.bin");
    for bad in [-1.0f32, 0.5, f32::NAN, 70000.0, f32::INFINITY] {
        let mut b = real[..20 * 100].to_vec();
        b[20 * 7 + 16..20 * 8].copy_from_slice(&bad.to_le_bytes());
        let msg = format_error(read_scan_bytes(&b, None, path), path);
        assert_contains(&msg, &["point 7", "ring"]);
    }
}

#[test]
fn empty_file_is_unusable() {
    let dir = TempDir::new("empty");
    for name in ["empty.bin", "empty.pcd.bin", "empty.pcd", "empty.ply"] {
        let path = dir.path(name);
        std::fs::write(&path, b"").unwrap();
        match read_scan(&path, None) {
            Err(e @ Error::UnusableScan { .. }) => {
                assert_contains(&e.to_string(), &[name, "contains no points"])
            }
            other => panic!("{name}: expected UnusableScan, got {other:?}"),
        }
    }
}

#[test]
fn header_with_zero_points_is_unusable() {
    let pcd = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 0\nDATA binary\n";
    let ply = "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
               property float z\nend_header\n";
    for (bytes, name) in [(pcd, "zero.pcd"), (ply, "zero.ply")] {
        match read_scan_bytes(bytes.as_bytes(), None, Path::new(name)) {
            Err(e @ Error::UnusableScan { .. }) => {
                assert_contains(&e.to_string(), &[name, "contains no points"])
            }
            other => panic!("{name}: expected UnusableScan, got {other:?}"),
        }
    }
}

#[test]
fn missing_file_is_io_error_naming_the_path() {
    let dir = TempDir::new("missing");
    for name in ["nothing_here.bin", "nothing_here.label"] {
        let path = dir.path(name);
        let err = if name.ends_with(".label") {
            read_labels(&path).unwrap_err()
        } else {
            read_scan(&path, None).unwrap_err()
        };
        assert!(matches!(err, Error::Io { .. }), "{err:?}");
        assert_contains(&err.to_string(), &[&path.display().to_string()]);
    }
}

/// A small valid ascii PCD header for the given field lines, followed by `data`.
fn pcd_text(fields: &str, size: &str, ty: &str, count: &str, points: usize, data: &str) -> String {
    format!(
        "VERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\nCOUNT {count}\nWIDTH {points}\nHEIGHT 1\n\
         POINTS {points}\nDATA {data}\n"
    )
}

#[test]
fn pcd_bad_layouts_are_format_errors() {
    let dir = TempDir::new("pcd-bad");
    let rows = "1 2 3\n4 5 6\n";
    let cases: Vec<(&str, String, &[&str])> = vec![
        (
            "no_z.pcd",
            pcd_text("x y intensity", "4 4 4", "F F F", "1 1 1", 2, "ascii") + rows,
            &["'z'", "x, y and z are required"],
        ),
        (
            "size_count.pcd",
            pcd_text("x y z", "4 4", "F F F", "1 1 1", 2, "ascii") + rows,
            &["SIZE has 2 values", "FIELDS names 3 fields"],
        ),
        (
            "type_count.pcd",
            pcd_text("x y z", "4 4 4", "F F F F", "1 1 1", 2, "ascii") + rows,
            &["TYPE has 4 values"],
        ),
        (
            "type_letter.pcd",
            pcd_text("x y z", "4 4 4", "F D F", "1 1 1", 2, "ascii") + rows,
            &["'D'", "F, U or I"],
        ),
        (
            "int_x.pcd",
            pcd_text("x y z", "4 4 4", "I F F", "1 1 1", 2, "ascii") + rows,
            &["'x'", "float"],
        ),
        (
            "half_z.pcd",
            pcd_text("x y z", "4 4 2", "F F F", "1 1 1", 2, "ascii") + rows,
            &["'z'", "SIZE 2"],
        ),
        (
            "points_size.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", 3, "binary") + "0123456789ab0123456789ab",
            &["truncated", "3 points × 12 bytes", "24 bytes"],
        ),
        (
            "ascii_short.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", 3, "ascii") + rows,
            &["truncated", "3 points"],
        ),
        (
            "ascii_extra.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", 1, "ascii") + rows,
            &["more than the 1 points"],
        ),
        (
            "ascii_columns.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", 2, "ascii") + "1 2 3\n44 55\n",
            &["point 1", "2 values, expected 3"],
        ),
        (
            "ascii_value.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", 2, "ascii") + "1 2 3\n4 five 6\n",
            &["point 1", "'five'", "'y'"],
        ),
        (
            "width.pcd",
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 5\nHEIGHT 1\nPOINTS 2\nDATA ascii\n"
                .to_string()
                + rows,
            &["POINTS 2", "WIDTH × HEIGHT = 5"],
        ),
        (
            "compressed.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", 2, "binary_compressed") + "\0\0\0\0",
            &[
                "DATA binary_compressed",
                "must start with the compressed and uncompressed sizes",
            ],
        ),
        (
            "no_data.pcd",
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2\n".to_string(),
            &["no DATA line"],
        ),
        (
            "dup_x.pcd",
            pcd_text("x y z x", "4 4 4 4", "F F F F", "1 1 1 1", 2, "ascii") + rows,
            &["'x' appears more than once"],
        ),
        (
            "huge.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", 1 << 60, "ascii") + rows,
            &["truncated"],
        ),
        (
            "huge_bin.pcd",
            pcd_text("x y z", "4 4 4", "F F F", "1 1 1", usize::MAX, "binary") + rows,
            &["truncated"],
        ),
        (
            "count_overflow.pcd",
            pcd_text(
                "x y z _",
                "4 4 4 1",
                "F F F U",
                &format!("1 1 1 {}", usize::MAX),
                2,
                "ascii",
            ) + rows,
            &["overflows"],
        ),
        (
            "count_huge.pcd",
            pcd_text(
                "x y z _",
                "4 4 4 1",
                "F F F U",
                &format!("1 1 1 {}", 1usize << 62),
                1,
                "ascii",
            ) + rows,
            &["truncated"],
        ),
        (
            "count_huge_bin.pcd",
            pcd_text(
                "x y z _",
                "4 4 4 1",
                "F F F U",
                &format!("1 1 1 {}", 1usize << 62),
                1,
                "binary",
            ) + rows,
            &["truncated"],
        ),
        (
            "ring_frac.pcd",
            pcd_text("x y z ring", "4 4 4 4", "F F F F", "1 1 1 1", 2, "ascii")
                + "1 2 3 4\n4 5 6 2.5\n",
            &["point 1", "ring value 2.5"],
        ),
    ];
    for (name, text, parts) in cases {
        let path = dir.path(name);
        std::fs::write(&path, text).unwrap();
        let msg = format_error(read_scan(&path, None), &path);
        assert_contains(&msg, parts);
    }
}

#[test]
fn ply_bad_inputs_are_format_errors() {
    let dir = TempDir::new("ply-bad");
    let head = |fmt: &str, props: &str, n: usize| {
        format!("ply\nformat {fmt} 1.0\nelement vertex {n}\n{props}end_header\n")
    };
    let xyz = "property float x\nproperty float y\nproperty float z\n";
    let cases: Vec<(&str, String, &[&str])> = vec![
        (
            "no_xyz.ply",
            head("ascii", "property float a\nproperty float b\n", 1) + "1 2\n",
            &["no property 'x'", "x, y and z are required"],
        ),
        (
            "no_z.ply",
            head("ascii", "property float x\nproperty float y\n", 1) + "1 2\n",
            &["no property 'z'"],
        ),
        (
            "no_vertex.ply",
            "ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
                .into(),
            &["no 'element vertex'"],
        ),
        (
            "int_xyz.ply",
            head("ascii", "property int x\nproperty float y\nproperty float z\n", 1) + "1 2 3\n",
            &["'x' is int32", "float"],
        ),
        (
            "big_endian.ply",
            head("binary_big_endian", xyz, 1) + "\0\0\0\0\0\0\0\0\0\0\0\0",
            &["binary_big_endian", "not supported"],
        ),
        (
            "list_in_vertex.ply",
            head("ascii", &format!("{xyz}property list uchar int idx\n"), 1) + "1 2 3 1 0\n",
            &["list property 'idx'", "not supported"],
        ),
        (
            "list_before.ply",
            "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\n\
             element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n3 0 0 0\n1 2 3\n"
                .into(),
            &["element 'face'", "list property"],
        ),
        (
            "no_end.ply",
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n".into(),
            &["end_header"],
        ),
        (
            "not_ply.ply",
            "PCD\nformat ascii 1.0\n".into(),
            &["not a PLY file"],
        ),
        (
            "type.ply",
            head("ascii", "property float x\nproperty float y\nproperty half z\n", 1) + "1 2 3\n",
            &["unknown PLY property type 'half'"],
        ),
        (
            "ascii_short.ply",
            head("ascii", xyz, 3) + "1 2 3\n4 5 6\n",
            &["truncated", "3 points"],
        ),
        (
            "huge.ply",
            head("binary_little_endian", xyz, usize::MAX) + "0123456789ab",
            &["truncated"],
        ),
        (
            "huge_ascii.ply",
            head("ascii", xyz, 1 << 62) + "1 2 3\n",
            &["truncated"],
        ),
        (
            "huge_count.ply",
            head("ascii", xyz, 1) .replace("vertex 1", "vertex 99999999999999999999999") + "1 2 3\n",
            &["not a whole number"],
        ),
    ];
    for (name, text, parts) in cases {
        let path = dir.path(name);
        std::fs::write(&path, text).unwrap();
        let msg = format_error(read_scan(&path, None), &path);
        assert_contains(&msg, parts);
    }
}

#[test]
fn truncated_binary_ply() {
    let src = nuscenes_scan();
    let full = nuscenes_ply_binary(&src);
    let dir = TempDir::new("ply-trunc");
    let path = dir.path("truncated.ply");
    // Cut in the middle of the vertex data (the face element after it is lost as well).
    std::fs::write(&path, &full[..full.len() / 2]).unwrap();
    let msg = format_error(read_scan(&path, None), &path);
    assert_contains(&msg, &["truncated", "34688 points"]);
    // Only the trailing face element is cut: the vertices are intact, and later elements are ignored.
    std::fs::write(&path, &full[..full.len() - 5]).unwrap();
    assert_eq!(read_scan(&path, None).unwrap().points, src.points);
}

#[test]
fn corrupted_inputs_never_panic() {
    let pts = kitti_head(12);
    let nus = nuscenes_scan();
    let small_nus = Scan {
        points: nus.points[..12].to_vec(),
        ring: nus.ring.as_ref().map(|r| r[..12].to_vec()),
        source: PathBuf::new(),
    };
    let mut pcd_ascii = pcd_text(
        "x y t z intensity ring",
        "4 4 4 4 4 2",
        "F F U F F U",
        "1 1 1 1 1 1",
        12,
        "ascii",
    );
    for (i, p) in pts.iter().enumerate() {
        pcd_ascii += &format!(
            "{:?} {:?} {i} {:?} {:?} {}\n",
            p[0],
            p[1],
            p[2],
            p[3],
            i % 3
        );
    }
    let mut pcd_bin = pcd_text(
        "x y z _ intensity",
        "8 8 8 1 4",
        "F F F U F",
        "1 1 1 2 1",
        12,
        "binary",
    )
    .into_bytes();
    for p in &pts {
        for &v in &p[..3] {
            put_f64(&mut pcd_bin, v as f64);
        }
        pcd_bin.extend_from_slice(&[0, 0]);
        put_f32(&mut pcd_bin, p[3]);
    }
    let mut ply_ascii = String::from(
        "ply\nformat ascii 1.0\nelement vertex 12\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar ring\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
    );
    for (i, p) in pts.iter().enumerate() {
        ply_ascii += &format!("{:?} {:?} {:?} {}\n", p[0], p[1], p[2], i);
    }
    ply_ascii += "3 0 1 2\n";
    let inputs: Vec<(Vec<u8>, &str)> = vec![
        (pcd_ascii.into_bytes(), "f.pcd"),
        (pcd_bin, "f.pcd"),
        (ply_ascii.into_bytes(), "f.ply"),
        (nuscenes_ply_binary(&small_nus), "f.ply"),
        (bin_bytes(&pts), "f.bin"),
        (
            std::fs::read(real(NUSCENES)).unwrap()[..240].to_vec(),
            "f.pcd.bin",
        ),
    ];
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for (bytes, name) in &inputs {
        let path = Path::new(name);
        assert!(
            read_scan_bytes(bytes, None, path).is_ok(),
            "{name} should be valid"
        );
        // Every truncation.
        for n in 0..bytes.len() {
            let _ = read_scan_bytes(&bytes[..n], None, path);
        }
        // Random byte changes, with digits and separators favoured so that counts and sizes change.
        for _ in 0..3000 {
            let mut b = bytes.clone();
            for _ in 0..1 + next() % 3 {
                let at = (next() as usize) % b.len();
                b[at] = match next() % 4 {
                    0 => b"0123456789"[(next() % 10) as usize],
                    1 => b" \n-."[(next() % 4) as usize],
                    _ => next() as u8,
                };
            }
            let _ = read_scan_bytes(&b, None, path);
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Labels and writers
// ---------------------------------------------------------------------------------------------------

#[test]
fn label_size_not_multiple_of_4() {
    let dir = TempDir::new("label-size");
    let path = dir.path("odd.label");
    let mut b = std::fs::read(kitti("label")).unwrap();
    b.truncate(4 * 1000 + 3);
    std::fs::write(&path, &b).unwrap();
    let err = read_labels(&path).unwrap_err();
    assert!(matches!(err, Error::Format { .. }), "{err:?}");
    assert_contains(&err.to_string(), &["odd.label", "4003", "multiple of 4"]);
}

#[test]
fn label_write_round_trip() {
    let labels = read_labels(&kitti("label")).unwrap();
    let dir = TempDir::new("label-rt");
    let path = dir.path("copy.label");
    write_labels(&path, &labels).unwrap();
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(kitti("label")).unwrap()
    );
    assert_eq!(read_labels(&path).unwrap(), labels);
    assert_eq!(
        read_labels_bytes(&std::fs::read(&path).unwrap(), &path).unwrap(),
        labels
    );
    // Overwriting an existing file works and leaves only the target behind.
    write_labels(&path, &labels[..10]).unwrap();
    assert_eq!(read_labels(&path).unwrap(), labels[..10].to_vec());
    assert_eq!(dir.entries(), vec!["copy.label".to_string()]);
    assert_eq!(semantic(0x00D0_0028), 40);
    assert_eq!(instance(0x00D0_0028), 0xD0);
}

#[test]
fn kitti_bin_write_round_trip() {
    let scan = kitti_scan();
    let dir = TempDir::new("bin-rt");
    let path = dir.path("copy.bin");
    write_kitti_bin(&path, &scan.points).unwrap();
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(kitti("bin")).unwrap()
    );
    assert_eq!(read_scan(&path, None).unwrap().points, scan.points);
    assert_eq!(dir.entries(), vec!["copy.bin".to_string()]);
}

#[test]
fn label_write_onto_directory_fails_cleanly() {
    let dir = TempDir::new("label-dir");
    let target = dir.path("out.label");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("keep.txt"), b"keep").unwrap();
    let err = write_labels(&target, &[1, 2, 3]).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
    assert_contains(&err.to_string(), &["out.label"]);
    assert!(target.is_dir());
    assert_eq!(std::fs::read(target.join("keep.txt")).unwrap(), b"keep");
    assert_eq!(
        dir.entries(),
        vec!["out.label".to_string()],
        "a temporary file was left"
    );
}

#[cfg(unix)]
#[test]
fn label_write_into_read_only_directory_fails_cleanly() {
    use std::os::unix::fs::PermissionsExt;
    let dir = TempDir::new("label-ro");
    let target = dir.path("existing.label");
    write_labels(&target, &[7, 8, 9]).unwrap();
    std::fs::set_permissions(&dir.0, std::fs::Permissions::from_mode(0o555)).unwrap();
    // Root (and CAP_DAC_OVERRIDE) ignores directory permissions; the check is only meaningful without.
    let probe = dir.path("probe");
    let enforced = std::fs::write(&probe, b"").is_err();
    let _ = std::fs::remove_file(&probe);
    if enforced {
        let err = write_labels(&target, &[1, 2, 3]).unwrap_err();
        assert!(matches!(err, Error::Io { .. }), "{err:?}");
        assert_contains(&err.to_string(), &["existing.label"]);
        assert_eq!(
            read_labels(&target).unwrap(),
            vec![7, 8, 9],
            "the existing file was clobbered"
        );
        assert_eq!(dir.entries(), vec!["existing.label".to_string()]);
    } else {
        eprintln!("running with permission override: read-only directory check replaced by /proc");
    }
    std::fs::set_permissions(&dir.0, std::fs::Permissions::from_mode(0o755)).unwrap();

    // A folder nobody can create files in, root included.
    #[cfg(target_os = "linux")]
    if Path::new("/proc/self").is_dir() {
        let target = Path::new("/proc/fidnet-scan-io-test.label");
        let err = write_labels(target, &[1, 2, 3]).unwrap_err();
        assert!(matches!(err, Error::Io { .. }), "{err:?}");
        assert_contains(&err.to_string(), &["fidnet-scan-io-test.label"]);
        assert!(!target.exists());
        let leftovers = std::fs::read_dir("/proc")
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| {
                e.file_name()
                    .to_string_lossy()
                    .contains("fidnet-scan-io-test")
            })
            .count();
        assert_eq!(leftovers, 0);
    }
}
