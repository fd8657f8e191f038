//! The shared scan test vectors (`tests/scan_vectors/`, written by its `generate.py`, which computes
//! every expected value from the numbers it wrote) read by the Rust reader: each file gives the
//! manifest's points (bit for bit; NaN as NaN) and rings, the same points as its twin, or an error of
//! the manifest's kind (`format` = `Error::Format`, `unusable` = `Error::UnusableScan`, `limit` =
//! `Error::Limit`) naming the file and containing the manifest's fragment. `web/test/scan_vectors.test.js`
//! holds the browser's reader to the same manifest.
//!
//! Also here: the limits the vectors assume and the block of `web/src/scan.js` generated from
//! `src/limits.rs` (`FIDNET_WRITE_LIMITS=1` rewrites it), and PCD `binary_compressed` made by this
//! file's own LZF compressor from the sample scan and the repository's real scans.

use std::path::{Path, PathBuf};

use fidnet::io::scan::{read_scan, Scan};
use fidnet::Error;
use serde_json::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn manifest() -> Value {
    let text = std::fs::read_to_string(root().join("tests/scan_vectors/manifest.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// An expected value: a JSON number (the shortest decimal that rounds to the f32, so serde_json's
/// best-effort f64 still rounds to it) or "NaN", "Infinity", "-Infinity".
fn value(v: &Value) -> f32 {
    match v {
        Value::String(s) if s == "NaN" => f32::NAN,
        Value::String(s) if s == "Infinity" => f32::INFINITY,
        Value::String(s) if s == "-Infinity" => f32::NEG_INFINITY,
        Value::Number(n) => n.as_f64().unwrap() as f32,
        other => panic!("bad expected value {other}"),
    }
}

fn same_value(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn check_points(file: &str, scan: &Scan, points: &[[f32; 4]], ring: Option<Vec<u16>>) {
    assert_eq!(scan.points.len(), points.len(), "{file}: point count");
    for (i, (got, want)) in scan.points.iter().zip(points).enumerate() {
        for k in 0..4 {
            assert!(
                same_value(got[k], want[k]),
                "{file}: point {i} value {k}: {} (bits {:#x}), expected {} (bits {:#x})",
                got[k],
                got[k].to_bits(),
                want[k],
                want[k].to_bits()
            );
        }
    }
    assert_eq!(scan.ring, ring, "{file}: rings");
}

/// One expected point: x, y, z, intensity.
fn expected(v: &Value) -> [f32; 4] {
    let p = v.as_array().unwrap();
    assert_eq!(p.len(), 4);
    [value(&p[0]), value(&p[1]), value(&p[2]), value(&p[3])]
}

fn kind(e: &Error) -> &'static str {
    match e {
        Error::Format { .. } => "format",
        Error::UnusableScan { .. } => "unusable",
        Error::Limit { .. } => "limit",
        Error::Io { .. } => "io",
        _ => "other",
    }
}

#[test]
fn limits_are_the_manifests() {
    let m = manifest();
    let l = &m["limits"];
    assert_eq!(
        l["MAX_SCAN_BYTES"].as_u64(),
        Some(fidnet::limits::MAX_SCAN_BYTES)
    );
    assert_eq!(
        l["MAX_SCAN_POINTS"].as_u64(),
        Some(fidnet::limits::MAX_SCAN_POINTS as u64)
    );
    assert_eq!(
        l["MAX_ABS_INTENSITY"].as_f64(),
        Some(fidnet::limits::MAX_ABS_INTENSITY as f64)
    );
}

/// The block of web/src/scan.js between the markers, as written from src/limits.rs.
fn limits_block() -> String {
    use fidnet::limits::*;
    format!(
        "// BEGIN generated from src/limits.rs by tests/scan_vectors.rs (FIDNET_WRITE_LIMITS=1 cargo test --test scan_vectors)\n\
         /** Largest scan file read (bytes), as the CLI (fidnet::limits::MAX_SCAN_BYTES). */\n\
         export const MAX_SCAN_BYTES = {MAX_SCAN_BYTES};\n\
         /** Most points in one scan, as the CLI (fidnet::limits::MAX_SCAN_POINTS). */\n\
         export const MAX_SCAN_POINTS = {MAX_SCAN_POINTS};\n\
         /** Largest |intensity| taken as a measurement (fidnet::limits::MAX_ABS_INTENSITY). */\n\
         export const MAX_ABS_INTENSITY = {:?};\n\
         /** Most output bytes one LZF input byte can give (fidnet::io::scan::lzf::MAX_RATIO). */\n\
         export const LZF_MAX_RATIO = {};\n\
         // END generated from src/limits.rs\n",
        MAX_ABS_INTENSITY as f64,
        fidnet::io::scan::lzf::MAX_RATIO,
    )
}

#[test]
fn scan_js_limits_are_generated_from_limits_rs() {
    let path = root().join("web/src/scan.js");
    let text = std::fs::read_to_string(&path).unwrap();
    let begin = text
        .find("// BEGIN generated from src/limits.rs")
        .expect("scan.js has the generated limits block");
    let end_marker = "// END generated from src/limits.rs\n";
    let end = text.find(end_marker).expect("the block's end") + end_marker.len();
    let want = limits_block();
    if text[begin..end] != want {
        if std::env::var_os("FIDNET_WRITE_LIMITS").is_some() {
            let new = format!("{}{}{}", &text[..begin], want, &text[end..]);
            std::fs::write(&path, new).unwrap();
            return;
        }
        panic!(
            "web/src/scan.js's limits differ from src/limits.rs; rewrite them with \
             FIDNET_WRITE_LIMITS=1 cargo test --test scan_vectors\nfound:\n{}\nwant:\n{want}",
            &text[begin..end]
        );
    }
}

#[test]
fn every_vector() {
    let m = manifest();
    let dir = root().join("tests/scan_vectors");
    let vectors = m["vectors"].as_array().unwrap();
    let by_file: std::collections::HashMap<&str, &Value> = vectors
        .iter()
        .map(|v| (v["file"].as_str().unwrap(), v))
        .collect();
    let (mut oks, mut twins, mut errors) = (0, 0, 0);
    for v in vectors {
        let file = v["file"].as_str().unwrap();
        let path = dir.join(file);
        let got = read_scan(&path, None);
        if let Some(e) = v.get("error") {
            let want_kind = e["kind"].as_str().unwrap();
            let fragment = e["message"].as_str().unwrap();
            let err = match got {
                Ok(s) => panic!(
                    "{file}: read {} points, expected a {want_kind} error",
                    s.points.len()
                ),
                Err(err) => err,
            };
            let msg = err.to_string();
            assert_eq!(kind(&err), want_kind, "{file}: {msg}");
            assert!(
                msg.contains(&path.display().to_string()),
                "{file}: the message does not name the file: {msg}"
            );
            assert!(msg.contains(fragment), "{file}: '{msg}' lacks '{fragment}'");
            errors += 1;
            continue;
        }
        let scan = got.unwrap_or_else(|e| panic!("{file}: {e}"));
        let (entry, twin) = match v.get("same_as") {
            Some(t) => {
                let t = t.as_str().unwrap();
                // The twin's own reading, bit for bit.
                let other = read_scan(&dir.join(t), None).unwrap();
                check_points(file, &scan, &other.points, other.ring.clone());
                twins += 1;
                (by_file[t], true)
            }
            None => (v, false),
        };
        let points: Vec<[f32; 4]> = entry["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(expected)
            .collect();
        let ring = entry.get("ring").map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_u64().unwrap() as u16)
                .collect()
        });
        check_points(file, &scan, &points, ring);
        if !twin {
            oks += 1;
        }
    }
    println!(
        "{} vectors: {oks} with expected points, {twins} twins, {errors} errors",
        vectors.len()
    );
    assert_eq!(oks + twins + errors, vectors.len());
}

// --- binary_compressed from real scans, with the tests' own LZF compressor -------------------------

#[path = "support/lzf.rs"]
mod lzf;
use lzf::lzf_compress;

/// The points as a PCD with fields x y z intensity (F4): `binary` or `binary_compressed`.
fn pcd_of(points: &[[f32; 4]], ring: Option<&[u16]>, compressed: Option<bool>) -> Vec<u8> {
    let n = points.len();
    let (fields, sizes, types, counts) = if ring.is_some() {
        (
            "x y z intensity ring",
            "4 4 4 4 2",
            "F F F F U",
            "1 1 1 1 1",
        )
    } else {
        ("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1")
    };
    let data = if compressed.is_some() {
        "binary_compressed"
    } else {
        "binary"
    };
    let mut out = format!(
        "VERSION 0.7\nFIELDS {fields}\nSIZE {sizes}\nTYPE {types}\nCOUNT {counts}\nWIDTH {n}\nHEIGHT 1\n\
         VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
    .into_bytes();
    let mut raw = Vec::new();
    match compressed {
        None => {
            for (i, p) in points.iter().enumerate() {
                p.iter()
                    .for_each(|v| raw.extend_from_slice(&v.to_le_bytes()));
                if let Some(r) = ring {
                    raw.extend_from_slice(&r[i].to_le_bytes());
                }
            }
            out.extend_from_slice(&raw);
        }
        Some(literal_only) => {
            for k in 0..4 {
                points
                    .iter()
                    .for_each(|p| raw.extend_from_slice(&p[k].to_le_bytes()));
            }
            if let Some(r) = ring {
                r.iter()
                    .for_each(|v| raw.extend_from_slice(&v.to_le_bytes()));
            }
            let z = lzf_compress(&raw, literal_only);
            out.extend_from_slice(&(z.len() as u32).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            out.extend_from_slice(&z);
        }
    }
    out
}

#[test]
fn real_scans_compressed_read_as_their_binary_twin() {
    let tmp = std::env::temp_dir().join(format!("fidnet-scan-vectors-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let scans = [
        "data/sample/000000.bin",
        "tests/data/rellis3d_ouster_os1_64_000104.bin",
        "tests/data/nuscenes_hdl32e_LIDAR_TOP_1532402927647951.pcd.bin",
    ];
    for name in scans {
        let scan = read_scan(&root().join(name), None).unwrap();
        let ring = scan.ring.as_deref();
        let bin = tmp.join("twin.binary.pcd");
        std::fs::write(&bin, pcd_of(&scan.points, ring, None)).unwrap();
        let want = read_scan(&bin, None).unwrap();
        check_points(name, &want, &scan.points, scan.ring.clone());
        for literal_only in [false, true] {
            let bytes = pcd_of(&scan.points, ring, Some(literal_only));
            let path = tmp.join("twin.compressed.pcd");
            std::fs::write(&path, &bytes).unwrap();
            let got = read_scan(&path, None).unwrap();
            check_points(name, &got, &want.points, want.ring.clone());
            println!(
                "{name}: {} points, binary_compressed ({}) {} bytes, binary {} bytes: the same points",
                got.points.len(),
                if literal_only { "literal runs" } else { "greedy" },
                bytes.len(),
                std::fs::metadata(&bin).unwrap().len()
            );
        }
    }
    std::fs::remove_dir_all(&tmp).ok();
}
