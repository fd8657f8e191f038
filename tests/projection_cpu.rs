//! CPU reference of projection, hole filling, normals and the input tensor, against the reference's counts,
//! the authors' pipeline run with NumPy + OpenCV (`weights_tools/reference_input.py`), and values
//! derived by hand.

mod common;

use fidnet::io::scan::{read_scan, Scan};
use fidnet::sensor::Sensor;
use fidnet::stages::projection::{build_input, fill_nearest, normals, project, NOT_PROJECTED};

fn sample() -> Scan {
    read_scan(&common::sample_scan(), None).expect("sample scan")
}

#[test]
fn sample_frame_counts_match_the_spec() {
    let p = project(&sample(), &Sensor::default()).unwrap();
    assert_eq!(p.stats.points, 124_668);
    assert_eq!(p.stats.filled_pixels, 99_545);
    assert_eq!(p.stats.shared, 25_123);
    assert_eq!(p.stats.not_projected, 0);
    // Forward (+x) lands in the middle column, the image is 64×2048.
    assert_eq!(fidnet::stages::projection::column_of(10.0, 0.0, 2048), 1024);
    assert_eq!((p.height, p.width), (64, 2048));
}

#[test]
fn sample_input_is_bit_identical_to_the_authors_pipeline() {
    // tests/fixtures/sample_input_reference.npy: the authors' projection / fill_spherical /
    // calculate_normal transcribed with NumPy and opencv-python (weights_tools/reference_input.py).
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/sample_input_reference.npy");
    let (shape, reference) = fidnet::io::npy::read_f32(&fixture).unwrap();
    assert_eq!(shape, vec![8, 64, 2048]);
    let sensor = Sensor::default();
    let input = build_input(&project(&sample(), &sensor).unwrap(), &sensor, true);
    assert_eq!(input.data.len(), reference.len());
    for c in 0..8 {
        let ours = input.channel(c);
        let theirs = &reference[c * 64 * 2048..(c + 1) * 64 * 2048];
        let differing = ours
            .iter()
            .zip(theirs)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count();
        assert_eq!(
            differing, 0,
            "channel {c}: {differing} values differ from the reference"
        );
    }
}

#[test]
fn empty_pixels_keep_the_reference_fill_values() {
    let sensor = Sensor::default();
    let p = project(&sample(), &sensor).unwrap();
    let input = build_input(&p, &sensor, true);
    let empty = p.idx.iter().position(|&i| i < 0).unwrap();
    let expect = [
        -1.0f32 / 50.0,
        -1.0 / 50.0,
        -1.0 / 3.0,
        -1.0,
        -1.0 / 80.0,
        0.0,
        0.0,
        0.0,
    ];
    for (c, e) in expect.iter().enumerate() {
        assert_eq!(input.channel(c)[empty], *e, "channel {c}");
    }
    // The pixel that holds point #0 counts as empty for the normals (mask = idx > 0).
    let pix0 = p.py[0] as usize * p.width + p.px[0] as usize;
    assert_eq!(p.idx[pix0], 0);
    for c in 5..8 {
        assert_eq!(input.channel(c)[pix0], 0.0);
    }
    assert!(input.channel(4)[pix0] > 0.0);
}

/// The (n1, −n2, n0) output for a ray direction n, L∞-normalised.
fn radial(theta: f64, phi: f64) -> [f32; 3] {
    let n = [theta.cos() * phi.cos(), theta.sin() * phi.cos(), phi.sin()];
    let m = n.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    [(n[1] / m) as f32, (-n[2] / m) as f32, (n[0] / m) as f32]
}

fn angles(h: usize, w: usize, i: usize, j: usize, sensor: &Sensor) -> (f64, f64) {
    let theta = std::f64::consts::PI * (2.0 * (j as f64 + 0.5) / w as f64 - 1.0);
    let phi = (1.0 - (i as f64 + 0.5) / h as f64) * sensor.fov_rad() - sensor.fov_down_rad().abs();
    (theta, phi)
}

#[test]
fn normals_of_a_sphere_are_the_rays() {
    // Constant range: all derivatives vanish (b = c = 0), so n = Rθ·Rφ·(1,0,0) = the pixel's ray.
    let (h, w) = (6, 16);
    let sensor = Sensor::default();
    let r = vec![12.5f64; h * w];
    let mask = vec![true; h * w];
    let n = normals(
        &r,
        &mask,
        h,
        w,
        sensor.fov_rad(),
        sensor.fov_down_rad().abs(),
    );
    for (i, j) in [(0, 0), (2, 5), (5, 15), (3, 8)] {
        let (t, p) = angles(h, w, i, j, &sensor);
        let e = radial(t, p);
        for k in 0..3 {
            assert!(
                (n[k][i * w + j] - e[k]).abs() < 1e-6,
                "pixel ({i},{j}) ch {k}: {} vs {}",
                n[k][i * w + j],
                e[k]
            );
        }
    }
}

#[test]
fn normals_of_a_step_follow_the_prewitt_formula() {
    // Range 10 left of column 4, 20 from column 4 on: at column 3 the Prewitt Py is 3·(20 − 10) = 30,
    // r_θ = 30/6/(2π/W), Px = 0; at column 0 reflect-101 makes Py = 0 (columns −1 and 1 are equal).
    let (h, w) = (5, 8);
    let sensor = Sensor::default();
    let r: Vec<f64> = (0..h * w)
        .map(|p| if p % w < 4 { 10.0 } else { 20.0 })
        .collect();
    let mask = vec![true; h * w];
    let n = normals(
        &r,
        &mask,
        h,
        w,
        sensor.fov_rad(),
        sensor.fov_down_rad().abs(),
    );
    let (i, j) = (2, 3);
    let (t, p) = angles(h, w, i, j, &sensor);
    let r_theta = 30.0 / 6.0 / (2.0 * std::f64::consts::PI / w as f64);
    let b = r_theta / (10.0 * p.cos());
    let u = [p.cos(), b, p.sin()];
    let v = [
        t.cos() * u[0] - t.sin() * u[1],
        t.sin() * u[0] + t.cos() * u[1],
        u[2],
    ];
    let m = v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let e = [(v[1] / m) as f32, (-v[2] / m) as f32, (v[0] / m) as f32];
    for k in 0..3 {
        assert!(
            (n[k][i * w + j] - e[k]).abs() < 1e-6,
            "ch {k}: {} vs {}",
            n[k][i * w + j],
            e[k]
        );
    }
    let (t0, p0) = angles(h, w, i, 0, &sensor);
    let e0 = radial(t0, p0);
    for k in 0..3 {
        assert!((n[k][i * w] - e0[k]).abs() < 1e-6);
    }
}

#[test]
fn nearest_fill_ties_follow_opencv_scan_order() {
    // Seeds A (5 m) at (0,2) and B (7 m) at (2,0); the rest empty. Worked through OpenCV's two passes
    // by hand: the centre and the bottom-right corner (equidistant) keep A from the forward pass, the
    // top-left corner (equidistant) takes B in the backward pass.
    let e = -1.0f32;
    let range = [e, e, 5.0, e, e, e, 7.0, e, e];
    let f = fill_nearest(&range, 3, 3);
    assert_eq!(f.labels, vec![2, 1, 1, 2, 1, 1, 2, 2, 1]);
    assert_eq!(f.dist, vec![2, 1, 0, 1, 2, 1, 0, 1, 2]);
    assert_eq!(f.nearest, vec![7.0, 5.0, 5.0, 7.0, 5.0, 5.0, 7.0, 7.0, 5.0]);
    // One row, equidistant hole in the middle: forward gives the left seed, backward only revisits
    // pixels farther than 1 and needs strictly smaller, so the middle keeps the left seed.
    let f = fill_nearest(&[3.0, e, e, e, 9.0], 1, 5);
    assert_eq!(f.nearest, vec![3.0, 3.0, 3.0, 9.0, 9.0]);
}

#[test]
fn nearest_fill_reproduces_the_depth_list_misalignment() {
    // r = 0.5 is not a seed ((1 − r) > 0.1) but is in the depth list (r > 0.1), so label 1 (the seed at
    // column 2) looks up D[0] = 0.5: the reference's latent bug, kept.
    let f = fill_nearest(&[0.5, -1.0, 4.0], 1, 3);
    assert_eq!(f.labels, vec![1, 1, 1]);
    assert_eq!(f.nearest, vec![0.5, 0.5, 0.5]);
}

#[test]
fn bad_points_are_left_out_without_nan() {
    let mut s = sample();
    s.points.truncate(1000);
    s.points.push([f32::NAN, 1.0, 1.0, 0.5]);
    s.points.push([f32::INFINITY, 1.0, 1.0, 0.5]);
    s.points.push([0.0, 0.0, 0.0, 0.5]);
    let sensor = Sensor::default();
    let p = project(&s, &sensor).unwrap();
    assert_eq!(p.stats.not_projected, 3);
    assert_eq!(p.px[1000], NOT_PROJECTED);
    assert_eq!(p.px[1002], NOT_PROJECTED);
    let input = build_input(&p, &sensor, true);
    assert!(input.data.iter().all(|v| v.is_finite()));
}

#[test]
fn a_scan_without_usable_points_is_an_error() {
    let s = Scan {
        points: vec![[0.0, 0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0, 0.0]],
        ring: None,
        source: "nothing.bin".into(),
    };
    let e = project(&s, &Sensor::default()).unwrap_err().to_string();
    assert!(e.contains("nothing.bin"), "{e}");
}

#[test]
fn ring_and_beam_table_rows_fill_real_32_beam_scans() {
    let data = common::test_data();
    // nuScenes HDL-32E: ring rows (ring 0 = bottom) vs the spherical formula over the same FOV.
    let nus = read_scan(
        &data.join("nuscenes_hdl32e_LIDAR_TOP_1532402927647951.pcd.bin"),
        None,
    )
    .unwrap();
    let hdl32 = Sensor::preset("hdl32e").unwrap();
    let ring = project(&nus, &hdl32).unwrap();
    let sph = project(
        &nus,
        &Sensor {
            projection: fidnet::sensor::ProjectionChoice::Spherical,
            ..hdl32.clone()
        },
    )
    .unwrap();
    let frac = |p: &fidnet::stages::projection::Projection| {
        p.stats.filled_pixels as f64 / (p.height * p.width) as f64
    };
    eprintln!(
        "nuScenes 32×1024: ring {:.3}, spherical {:.3}",
        frac(&ring),
        frac(&sph)
    );
    assert!(frac(&ring) > frac(&sph));
    // A far point of ring 31 (the top beam) lands in row 0.
    let top = (0..nus.points.len())
        .find(|&i| nus.ring.as_ref().unwrap()[i] == 31)
        .unwrap();
    assert_eq!(ring.py[top], 0);
    // VLP-32C: the beam table puts each beam on its own row.
    let vlp = read_scan(&data.join("rellis3d_velodyne_vlp32c_000104.bin"), None).unwrap();
    let vs = Sensor::preset("vlp32c").unwrap();
    let table = project(&vlp, &vs).unwrap();
    let uniform = project(
        &vlp,
        &Sensor {
            rows: fidnet::sensor::RowMode::Spherical,
            ..vs.clone()
        },
    )
    .unwrap();
    eprintln!(
        "VLP-32C 32×2048: beam table {:.3}, uniform {:.3}",
        frac(&table),
        frac(&uniform)
    );
    // tests/data/README.md: a uniform projection fills 31.8%; the beam table must do much better.
    assert!(frac(&table) > 0.5 && frac(&uniform) < 0.33);
    // Ouster OS1-64: organized column-major, point i is beam i % 64; all-zero points are left out.
    let os = read_scan(&data.join("rellis3d_ouster_os1_64_000104.bin"), None).unwrap();
    let p = project(&os, &Sensor::preset("os1-64").unwrap()).unwrap();
    assert_eq!(p.stats.not_projected, 53_364);
    let i = (0..os.points.len())
        .find(|&i| p.px[i] != NOT_PROJECTED && i % 64 == 5)
        .unwrap();
    assert_eq!(p.py[i], 5);
    eprintln!("OS1-64 64×2048: filled {:.3}", frac(&p));
}

#[test]
fn normals_of_a_row_ramp_follow_the_prewitt_formula() {
    // Range growing by 0.5 m per row (a plane in image space): Px = 3·(r(i+1) − r(i−1)) = 3 m,
    // r_φ = 3/6/(FOV/H), Py = 0, so u = (cφ − sφ·c, 0, sφ + cφ·c) with c = r_φ / R.
    let (h, w) = (6, 8);
    let sensor = Sensor::default();
    let r: Vec<f64> = (0..h * w).map(|p| 10.0 + 0.5 * (p / w) as f64).collect();
    let n = normals(
        &r,
        &vec![true; h * w],
        h,
        w,
        sensor.fov_rad(),
        sensor.fov_down_rad().abs(),
    );
    let (i, j) = (3, 5);
    let (t, p) = angles(h, w, i, j, &sensor);
    let c = 3.0 / 6.0 / (sensor.fov_rad() / h as f64) / r[i * w + j];
    let u = [p.cos() - p.sin() * c, 0.0, p.sin() + p.cos() * c];
    let v = [
        t.cos() * u[0] - t.sin() * u[1],
        t.sin() * u[0] + t.cos() * u[1],
        u[2],
    ];
    let m = v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let e = [(v[1] / m) as f32, (-v[2] / m) as f32, (v[0] / m) as f32];
    for k in 0..3 {
        assert!(
            (n[k][i * w + j] - e[k]).abs() < 1e-6,
            "ch {k}: {} vs {}",
            n[k][i * w + j],
            e[k]
        );
    }
}

#[test]
fn hole_filling_tie_order_reaches_the_normals() {
    // One row [5, _, _, _, 7, 8] (holes empty). OpenCV's passes fill [5, 5, 5, 7, 7, 8]: the middle
    // hole is 2 from both seeds and keeps the left one. The 7-tap blur at the last hole (column 3,
    // reflect-101) is (1·5 + 3.5·5 + 7·5 + 9·7 + 7·7 + 3.5·8 + 1·7)/32 = 204.5/32 = 6.390625 — with the
    // tie broken the other way it would be 218.5/32. The normal at column 4 then sees
    // Py = 3·(8 − 6.390625) (one row: reflect-101 makes Px = 0).
    let e = -1.0f32;
    let range = [5.0, e, e, e, 7.0, 8.0];
    let (h, w) = (1, 6);
    let fill = fill_nearest(&range, h, w);
    assert_eq!(fill.nearest, vec![5.0, 5.0, 5.0, 7.0, 7.0, 8.0]);
    let blurred = fidnet::stages::projection::gaussian_blur_7(&fill.nearest, h, w);
    assert_eq!(blurred[3], 6.390625);
    let merged = fidnet::stages::projection::merge_filled(&range, &blurred);
    let sensor = Sensor::default();
    let n = normals(
        &merged,
        &[true; 6],
        h,
        w,
        sensor.fov_rad(),
        sensor.fov_down_rad().abs(),
    );
    let (t, p) = angles(h, w, 0, 4, &sensor);
    let r_theta = 3.0 * (8.0 - 6.390625) / 6.0 / (2.0 * std::f64::consts::PI / w as f64);
    let b = r_theta / (7.0 * p.cos());
    let u = [p.cos(), b, p.sin()];
    let v = [
        t.cos() * u[0] - t.sin() * u[1],
        t.sin() * u[0] + t.cos() * u[1],
        u[2],
    ];
    let m = v.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let expect = [(v[1] / m) as f32, (-v[2] / m) as f32, (v[0] / m) as f32];
    for k in 0..3 {
        assert!(
            (n[k][4] - expect[k]).abs() < 1e-6,
            "ch {k}: {} vs {}",
            n[k][4],
            expect[k]
        );
    }
    // Empty pixels get zero normals through the mask (here: every hole).
    let mask: Vec<bool> = range.iter().map(|&r| r > 0.0).collect();
    let n = normals(
        &merged,
        &mask,
        h,
        w,
        sensor.fov_rad(),
        sensor.fov_down_rad().abs(),
    );
    assert!((1..4).all(|j| n.iter().all(|c| c[j] == 0.0)));
}
