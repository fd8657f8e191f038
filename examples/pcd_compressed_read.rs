//! Time to read a 64×2048 scan as PCD `DATA binary_compressed` beside its `DATA binary` twin (a
//! measurement, not a test): the Ouster OS1-64 scan of `tests/data/` (131,072 points) written as an
//! organized PCD, x y z intensity (F4), both ways, then each read with `fidnet::io::scan::read_scan` (file
//! read + parse) `ITERS` times; the median and the minimum are printed.
//!
//!     cargo run --release --example pcd_compressed_read [ITERS]
//!
//! The compressor is the tests' plain greedy LZF (liblzf's format, `tests/support/lzf.rs`).

use std::path::Path;
use std::time::Instant;

#[path = "../tests/support/lzf.rs"]
mod lzf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let iters: usize = std::env::args().nth(1).map_or(Ok(50), |s| s.parse())?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scan = fidnet::io::scan::read_scan(
        &root.join("tests/data/rellis3d_ouster_os1_64_000104.bin"),
        None,
    )?;
    let (w, h) = (2048, 64);
    assert_eq!(scan.points.len(), w * h);
    let header = |data: &str| {
        format!(
            "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {w}\n\
             HEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA {data}\n",
            w * h
        )
        .into_bytes()
    };
    let mut binary = header("binary");
    scan.points
        .iter()
        .flatten()
        .for_each(|v| binary.extend_from_slice(&v.to_le_bytes()));
    let mut planar = Vec::with_capacity(16 * w * h);
    for k in 0..4 {
        scan.points
            .iter()
            .for_each(|p| planar.extend_from_slice(&p[k].to_le_bytes()));
    }
    let z = lzf::lzf_compress(&planar, false);
    let mut compressed = header("binary_compressed");
    compressed.extend_from_slice(&(z.len() as u32).to_le_bytes());
    compressed.extend_from_slice(&(planar.len() as u32).to_le_bytes());
    compressed.extend_from_slice(&z);

    let dir = std::env::temp_dir().join(format!("fidnet-pcd-read-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut first: Option<Vec<[f32; 4]>> = None;
    for (what, bytes) in [("binary", &binary), ("binary_compressed", &compressed)] {
        let path = dir.join(format!("{what}.pcd"));
        std::fs::write(&path, bytes)?;
        let mut ms = Vec::with_capacity(iters);
        for _ in 0..iters {
            let t = Instant::now();
            let s = fidnet::io::scan::read_scan(&path, None)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            // Both encodings give the same points, bit for bit.
            let bits =
                |p: &[[f32; 4]]| -> Vec<u32> { p.iter().flatten().map(|v| v.to_bits()).collect() };
            match &first {
                None => first = Some(s.points),
                Some(f) => assert!(bits(f) == bits(&s.points), "{what}: different points"),
            }
        }
        ms.sort_by(f64::total_cmp);
        println!(
            "{what:<18} {:>9} bytes  read_scan median {:.2} ms, min {:.2} ms ({iters} reads, {} points)",
            bytes.len(),
            ms[iters / 2],
            ms[0],
            w * h
        );
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
