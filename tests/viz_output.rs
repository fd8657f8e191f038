//! Output paths and prediction files (`fidnet::io::output`) and pictures / PLY (`fidnet::tools::viz`).

mod common;

use std::path::{Path, PathBuf};

use fidnet::classes::{learning_map, LEARNING_MAP_INV, NUM_CLASSES};
use fidnet::io::output::{gt_label_for, label_path, list_scans, scan_stem, write_predictions};
use fidnet::io::scan::{read_labels, read_scan, write_kitti_bin, write_labels};
use fidnet::sensor::Sensor;
use fidnet::stages::projection::project;
use fidnet::tools::viz::{
    bev_rgb, comparison_rgb, label_image_rgb, labels_to_image, ply_header, write_ply,
    write_png_rgb, AGREE_RGB, DISAGREE_RGB, PLY_VERTEX_BYTES,
};

/// Decodes an RGB8 PNG: (width, height, pixels).
fn decode_png(path: &Path) -> (usize, usize, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width as usize, info.height as usize, buf)
}

fn pixel(rgb: &[u8], width: usize, x: usize, y: usize) -> [u8; 3] {
    let o = (y * width + x) * 3;
    [rgb[o], rgb[o + 1], rgb[o + 2]]
}

/// No `.tmp` leftovers of atomic writes in `dir`.
fn no_temp_files(dir: &Path) -> bool {
    std::fs::read_dir(dir)
        .unwrap()
        .all(|e| !e.unwrap().file_name().to_string_lossy().ends_with(".tmp"))
}

const CAR_RGB: [u8; 3] = [100, 150, 245]; // BGR 245,150,100
const ROAD_RGB: [u8; 3] = [255, 0, 255];
const SIDEWALK_RGB: [u8; 3] = [75, 0, 75];
const VEGETATION_RGB: [u8; 3] = [0, 175, 0];

#[test]
fn label_paths_plain_and_sequence() {
    let out = Path::new("/out");
    let cases = [
        ("/data/scans/000123.bin", "/out/000123.label"),
        ("/x/n015-2018.pcd.bin", "/out/n015-2018.label"),
        ("/x/N015.PCD.BIN", "/out/N015.label"),
        ("cloud.pcd", "/out/cloud.label"),
        ("rel/dir/cloud.PLY", "/out/cloud.label"),
        ("/x/noext", "/out/noext.label"),
        (
            "/kitti/dataset/sequences/08/velodyne/000042.bin",
            "/out/sequences/08/predictions/000042.label",
        ),
        (
            "sequences/00/velodyne/000000.bin",
            "/out/sequences/00/predictions/000000.label",
        ),
        // A velodyne folder outside `sequences/` is not the SemanticKITTI layout.
        ("/x/08/velodyne/000001.bin", "/out/000001.label"),
    ];
    for (scan, want) in cases {
        assert_eq!(
            label_path(Path::new(scan), out),
            PathBuf::from(want),
            "{scan}"
        );
    }
    assert_eq!(scan_stem(Path::new("a.b.bin")), "a.b");
}

#[test]
fn predictions_round_trip_and_create_folders() {
    let dir = common::temp_dir("viz-output-roundtrip");
    let learning: Vec<u32> = (0..3 * NUM_CLASSES as u32).map(|i| i % 20).collect();
    let path = label_path(
        Path::new("/kitti/sequences/08/velodyne/000007.bin"),
        &dir.join("not/yet/there"),
    );
    write_predictions(&path, &learning).unwrap();
    assert!(path.ends_with("not/yet/there/sequences/08/predictions/000007.label"));
    let raw = read_labels(&path).unwrap();
    assert_eq!(raw.len(), learning.len());
    for (r, &l) in raw.iter().zip(&learning) {
        assert_eq!(*r >> 16, 0, "instance 0");
        assert_eq!(*r, LEARNING_MAP_INV[l as usize] as u32);
        assert_eq!(learning_map(*r as u16), l);
    }
    assert_eq!(
        std::fs::metadata(&path).unwrap().len(),
        4 * learning.len() as u64
    );
    assert!(no_temp_files(path.parent().unwrap()));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn failed_writes_leave_nothing() {
    let dir = common::temp_dir("viz-output-fail");
    // A class out of range: an error, no file.
    let p = dir.join("bad.label");
    assert!(write_predictions(&p, &[1, 20]).is_err());
    assert!(!p.exists());
    // The target is a folder: the rename fails, the temporary file is removed.
    let target = dir.join("is_a_dir.label");
    std::fs::create_dir(&target).unwrap();
    assert!(write_predictions(&target, &[1, 2, 3]).is_err());
    assert!(no_temp_files(&dir));
    // Same for pictures and PLY.
    let png_target = dir.join("img.png");
    std::fs::create_dir(&png_target).unwrap();
    assert!(write_png_rgb(&png_target, 1, 1, &[0, 0, 0]).is_err());
    let ply_target = dir.join("cloud.ply");
    std::fs::create_dir(&ply_target).unwrap();
    assert!(write_ply(&ply_target, &[[0.0; 4]], &[1]).is_err());
    assert!(write_ply(&dir.join("mismatch.ply"), &[[0.0; 4]], &[1, 2]).is_err());
    assert!(!dir.join("mismatch.ply").exists());
    assert!(no_temp_files(&dir));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn list_scans_and_ground_truth() {
    let dir = common::temp_dir("viz-output-list");
    let flat = dir.join("flat");
    std::fs::create_dir_all(&flat).unwrap();
    let pt = [[1.0f32, 2.0, 3.0, 0.5]];
    for name in ["b.bin", "a.bin", "c.pcd.bin"] {
        std::fs::write(flat.join(name), [0u8; 20]).unwrap();
    }
    std::fs::write(flat.join("notes.txt"), "x").unwrap();
    std::fs::write(flat.join(".hidden.bin.123.tmp"), "x").unwrap();
    write_labels(&flat.join("a.label"), &[10]).unwrap();
    let got: Vec<String> = list_scans(&flat)
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(got, ["a.bin", "b.bin", "c.pcd.bin"]);
    assert_eq!(
        gt_label_for(&flat.join("a.bin")),
        Some(flat.join("a.label"))
    );
    assert_eq!(gt_label_for(&flat.join("b.bin")), None);

    // Sequence layout: the sequence folder lists velodyne/, GT is ../labels/NAME.label.
    let seq = dir.join("dataset/sequences/08");
    std::fs::create_dir_all(seq.join("labels")).unwrap();
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    for n in [1, 0] {
        write_kitti_bin(&seq.join(format!("velodyne/{n:06}.bin")), &pt).unwrap();
    }
    write_labels(&seq.join("labels/000000.label"), &[10]).unwrap();
    let scans = list_scans(&seq).unwrap();
    assert_eq!(
        scans,
        vec![
            seq.join("velodyne/000000.bin"),
            seq.join("velodyne/000001.bin")
        ]
    );
    assert_eq!(list_scans(&dir.join("dataset")).unwrap(), scans);
    assert_eq!(
        gt_label_for(&scans[0]),
        Some(seq.join("labels/000000.label"))
    );
    assert_eq!(gt_label_for(&scans[1]), None);
    assert_eq!(
        label_path(&scans[1], &dir.join("out")),
        dir.join("out/sequences/08/predictions/000001.label")
    );
    // A file is itself; a missing path and an empty folder are errors naming them.
    assert_eq!(list_scans(&scans[0]).unwrap(), vec![scans[0].clone()]);
    let e = list_scans(&dir.join("missing")).unwrap_err().to_string();
    assert!(e.contains("missing"), "{e}");
    std::fs::create_dir_all(dir.join("empty")).unwrap();
    let e = list_scans(&dir.join("empty")).unwrap_err().to_string();
    assert!(e.contains("empty"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn label_image_png_small() {
    let dir = common::temp_dir("viz-output-png");
    // 2×3 image: car, road, (empty road), sidewalk, vegetation, (out-of-range class, grey).
    let labels = [1u32, 9, 9, 11, 15, 42];
    let mask = [true, true, false, true, true, true];
    let rgb = label_image_rgb(&labels, &mask, 2, 3, 2);
    let path = dir.join("new/folder/labels.png");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    write_png_rgb(&path, 3, 4, &rgb).unwrap();
    let (w, h, px) = decode_png(&path);
    assert_eq!((w, h), (3, 4));
    for y in [0, 1] {
        assert_eq!(pixel(&px, w, 0, y), CAR_RGB);
        assert_eq!(pixel(&px, w, 1, y), ROAD_RGB);
        assert_eq!(pixel(&px, w, 2, y), [0, 0, 0]);
    }
    for y in [2, 3] {
        assert_eq!(pixel(&px, w, 0, y), SIDEWALK_RGB);
        assert_eq!(pixel(&px, w, 1, y), VEGETATION_RGB);
        assert_eq!(pixel(&px, w, 2, y), [128, 128, 128]);
    }
    assert!(no_temp_files(path.parent().unwrap()));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn label_image_of_the_sample() {
    let dir = common::temp_dir("viz-output-sample");
    let scan = read_scan(&common::sample_scan(), None).unwrap();
    let raw = read_labels(&common::sample_labels()).unwrap();
    let learning: Vec<u32> = raw.iter().map(|&l| learning_map(l as u16)).collect();
    let proj = project(&scan, &Sensor::default()).unwrap();
    let (h, w) = (proj.height, proj.width);
    let image = labels_to_image(&learning, &proj.idx);
    let mask: Vec<bool> = proj.range.iter().map(|&r| r > 0.0).collect();
    let rgb = label_image_rgb(&image, &mask, h, w, 4);
    let path = dir.join("sample_labels.png");
    write_png_rgb(&path, w, h * 4, &rgb).unwrap();
    let (pw, ph, px) = decode_png(&path);
    assert_eq!((pw, ph), (w, 4 * h));
    // The pixel won by the first road point and by the first car point.
    for (class, colour) in [(9u32, ROAD_RGB), (1, CAR_RGB)] {
        let p = proj
            .idx
            .iter()
            .position(|&i| i >= 0 && learning[i as usize] == class)
            .unwrap();
        let (y, x) = (p / w, p % w);
        for k in 0..4 {
            assert_eq!(
                pixel(&px, pw, x, 4 * y + k),
                colour,
                "class {class} at ({y},{x})"
            );
        }
    }
    // An empty pixel is black.
    let empty = proj.range.iter().position(|&r| r <= 0.0).unwrap();
    assert_eq!(pixel(&px, pw, empty % w, 4 * (empty / w)), [0, 0, 0]);

    // Comparison against a corrupted copy: three panels, red where they differ.
    let mut pred = image.clone();
    let road_px = image
        .iter()
        .zip(&mask)
        .position(|(&c, &m)| m && c == 9)
        .unwrap();
    pred[road_px] = 11;
    let (cmp, cw, ch) = comparison_rgb(&pred, &image, &mask, h, w, 2);
    assert_eq!((cw, ch), (w, 6 * h));
    let cpath = dir.join("comparison.png");
    write_png_rgb(&cpath, cw, ch, &cmp).unwrap();
    let (dw, dh, dpx) = decode_png(&cpath);
    assert_eq!((dw, dh), (w, 6 * h));
    let (y, x) = (road_px / w, road_px % w);
    assert_eq!(pixel(&dpx, dw, x, 2 * y), SIDEWALK_RGB);
    assert_eq!(pixel(&dpx, dw, x, 2 * h + 2 * y), ROAD_RGB);
    assert_eq!(pixel(&dpx, dw, x, 4 * h + 2 * y), DISAGREE_RGB);
    let reds = (0..h * w)
        .filter(|&p| pixel(&dpx, dw, p % w, 4 * h + 2 * (p / w)) == DISAGREE_RGB)
        .count();
    assert_eq!(reds, 1);
    let greys = (0..h * w)
        .filter(|&p| pixel(&dpx, dw, p % w, 4 * h + 2 * (p / w)) == AGREE_RGB)
        .count();
    let expected_greys = (0..h * w).filter(|&p| mask[p] && image[p] != 0).count() - 1;
    assert_eq!(greys, expected_greys);

    // Bird's-eye view of the sample.
    let bev = bev_rgb(&scan.points, &learning, 400, 100.0);
    let bpath = dir.join("bev.png");
    write_png_rgb(&bpath, 400, 400, &bev).unwrap();
    let (bw, bh, bpx) = decode_png(&bpath);
    assert_eq!((bw, bh), (400, 400));
    let coloured = bpx.chunks_exact(3).filter(|c| c != &[0, 0, 0]).count();
    assert!(coloured > 10_000, "{coloured} coloured BEV pixels");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn comparison_small() {
    // 1×4: agree, disagree, GT 0, empty.
    let pred = [9u32, 11, 1, 9];
    let gt = [9u32, 9, 0, 9];
    let mask = [true, true, true, false];
    let (rgb, w, h) = comparison_rgb(&pred, &gt, &mask, 1, 4, 1);
    assert_eq!((w, h), (4, 3));
    assert_eq!(rgb.len(), 4 * 3 * 3);
    assert_eq!(pixel(&rgb, w, 1, 0), SIDEWALK_RGB);
    assert_eq!(pixel(&rgb, w, 2, 0), CAR_RGB);
    assert_eq!(pixel(&rgb, w, 3, 0), [0, 0, 0]);
    assert_eq!(pixel(&rgb, w, 1, 1), ROAD_RGB);
    assert_eq!(pixel(&rgb, w, 0, 2), AGREE_RGB);
    assert_eq!(pixel(&rgb, w, 1, 2), DISAGREE_RGB);
    assert_eq!(pixel(&rgb, w, 2, 2), [0, 0, 0]);
    assert_eq!(pixel(&rgb, w, 3, 2), [0, 0, 0]);
}

#[test]
fn bev_geometry_and_draw_order() {
    // 100 px over 40 m: 2.5 px per metre, ego at pixel (50, 50).
    let points = [
        [10.0f32, 0.0, -1.7, 0.0], // road, 10 m ahead → row 25, column 50
        [9.9, -0.1, 0.5, 0.0],     // car above it, same pixel, listed later
        [0.0, 8.0, 0.0, 0.0],      // vegetation 8 m left → row 50, column 30
        [-4.0, -4.0, 0.0, 0.0],    // sidewalk behind-right → row 60, column 60
        [0.0, 30.0, 0.0, 0.0],     // outside the square
        [f32::NAN, 0.0, 0.0, 0.0], // skipped
    ];
    let labels = [9u32, 1, 15, 11, 1, 1];
    let rgb = bev_rgb(&points, &labels, 100, 40.0);
    assert_eq!(rgb.len(), 100 * 100 * 3);
    assert_eq!(pixel(&rgb, 100, 50, 25), CAR_RGB);
    assert_eq!(pixel(&rgb, 100, 30, 50), VEGETATION_RGB);
    assert_eq!(pixel(&rgb, 100, 60, 60), SIDEWALK_RGB);
    assert_eq!(rgb.chunks_exact(3).filter(|c| c != &[0, 0, 0]).count(), 3);
    // Order in the input does not matter: the highest point wins its pixel.
    let swapped = bev_rgb(&[points[1], points[0]], &[labels[1], labels[0]], 100, 40.0);
    assert_eq!(pixel(&swapped, 100, 50, 25), CAR_RGB);
}

#[test]
fn ply_header_and_size_are_exact() {
    let dir = common::temp_dir("viz-output-ply");
    let points = [
        [1.0f32, 2.0, 3.0, 0.25],
        [-4.5, 0.0, 1.5, 0.0],
        [100.0, -50.0, -2.0, 1.0],
    ];
    let labels = [1u32, 9, 19];
    let path = dir.join("sub/cloud.ply");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    write_ply(&path, &points, &labels).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let header = "ply\nformat binary_little_endian 1.0\n\
                  comment fidnet semantic segmentation; label = SemanticKITTI learning class 0-19\n\
                  element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                  property float intensity\nproperty uchar red\nproperty uchar green\n\
                  property uchar blue\nproperty uint label\nend_header\n";
    assert_eq!(ply_header(3), header);
    assert_eq!(PLY_VERTEX_BYTES, 23);
    assert_eq!(bytes.len(), header.len() + 3 * 23);
    assert!(bytes.starts_with(header.as_bytes()));
    // Second vertex: road colour and label 9 at its end.
    let v = &bytes[header.len() + 23..header.len() + 46];
    assert_eq!(f32::from_le_bytes(v[0..4].try_into().unwrap()), -4.5);
    assert_eq!(&v[16..19], &ROAD_RGB);
    assert_eq!(u32::from_le_bytes(v[19..23].try_into().unwrap()), 9);
    // fidnet's own PLY reader reads the points back.
    let back = read_scan(&path, None).unwrap();
    assert_eq!(back.points, points.to_vec());
    assert!(no_temp_files(path.parent().unwrap()));
    let _ = std::fs::remove_dir_all(&dir);
}
