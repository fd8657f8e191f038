//! Both scan readers — the CLI's (`fidnet::io::scan`) and the page's (`web/src/scan.js` under Node,
//! through `web/scripts/read_scans.js --time`) — on files built to make a reader's work grow with
//! something other than its points: floods of blank lines or comments, one enormous line, many empty
//! PLY elements, an over-limit point count; and a plain 4-million-point ascii PCD for scale. Prints
//! MiB/s per file and reader, and the slowest file of each.
//!
//!     cargo bench --bench scan_readers

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const MIB: usize = 1 << 20;

fn pcd_header(n: usize, data: &str) -> String {
    format!(
        "VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
         WIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA {data}\n"
    )
}

fn ten_points() -> String {
    (0..10).map(|i| format!("{i} 2 3 4\n")).collect()
}

/// The files: name and bytes.
fn files() -> Vec<(&'static str, Vec<u8>)> {
    let ply_head = "ply\nformat ascii 1.0\n";
    let ply_vertex =
        "element vertex 10\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    vec![
        (
            "blank_lines.pcd",
            [pcd_header(10, "ascii"), ten_points(), "\n".repeat(64 * MIB)]
                .concat()
                .into_bytes(),
        ),
        (
            "comment_lines.pcd",
            [
                "# c\n".repeat(16 * MIB),
                pcd_header(10, "ascii"),
                ten_points(),
            ]
            .concat()
            .into_bytes(),
        ),
        (
            "long_line.pcd",
            [pcd_header(10, "ascii"), " ".repeat(64 * MIB), ten_points()]
                .concat()
                .into_bytes(),
        ),
        (
            "crlf_blank.pcd",
            [
                pcd_header(10, "ascii"),
                ten_points(),
                "\r\n \t\r\n".repeat(8 * MIB),
            ]
            .concat()
            .into_bytes(),
        ),
        (
            "empty_elements.ply",
            [
                ply_head.to_string(),
                "element e 0\n".repeat(4 * MIB),
                ply_vertex.to_string(),
                "1 2 3\n".repeat(10),
            ]
            .concat()
            .into_bytes(),
        ),
        (
            "over_limit.pcd",
            [
                pcd_header(25_000_000, "ascii"),
                "1 2 3 4\n".repeat(25_000_000),
            ]
            .concat()
            .into_bytes(),
        ),
        (
            "points_4m.pcd",
            [
                pcd_header(4_000_000, "ascii"),
                (0..4_000_000)
                    .map(|i| format!("{}.25 -{}.5 0.125 {}\n", i % 97, i % 89, i % 255))
                    .collect(),
            ]
            .concat()
            .into_bytes(),
        ),
    ]
}

fn main() {
    let dir = std::env::temp_dir().join(format!("fidnet-scan-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rows = vec![];
    for (name, bytes) in files() {
        let path = dir.join(name);
        std::fs::write(&path, &bytes).unwrap();
        let t0 = Instant::now();
        let outcome = match fidnet::io::scan::read_scan(&path, None) {
            Ok(s) => format!("{} points", s.points.len()),
            Err(e) => format!("refused: {e}"),
        };
        rows.push((name, bytes.len(), t0.elapsed().as_secs_f64() * 1e3, outcome));
    }
    let page = page_times(&dir);
    println!(
        "{:<20} {:>9} {:>11} {:>10} {:>11} {:>10}  outcome (CLI)",
        "file", "MiB", "CLI ms", "CLI MiB/s", "page ms", "page MiB/s"
    );
    let (mut slow_cli, mut slow_page) = ((f64::MAX, ""), (f64::MAX, ""));
    for (name, len, ms, outcome) in &rows {
        let mib = *len as f64 / MIB as f64;
        let pms = page
            .iter()
            .find(|(f, _)| f == name)
            .map_or(f64::NAN, |(_, ms)| *ms);
        let (cli_rate, page_rate) = (mib / (ms / 1e3), mib / (pms / 1e3));
        slow_cli = if cli_rate < slow_cli.0 {
            (cli_rate, name)
        } else {
            slow_cli
        };
        slow_page = if page_rate < slow_page.0 {
            (page_rate, name)
        } else {
            slow_page
        };
        let outcome: String = outcome.chars().take(70).collect();
        println!("{name:<20} {mib:>9.1} {ms:>11.1} {cli_rate:>10.1} {pms:>11.1} {page_rate:>10.1}  {outcome}");
    }
    println!(
        "slowest: CLI {} at {:.1} MiB/s, page {} at {:.1} MiB/s",
        slow_cli.1, slow_cli.0, slow_page.1, slow_page.0
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The page reader's milliseconds per file (`read_scans.js --time`).
fn page_times(dir: &Path) -> Vec<(String, f64)> {
    let script: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "web",
        "scripts",
        "read_scans.js",
    ]
    .iter()
    .collect();
    let out = Command::new("node")
        .args(["--max-old-space-size=4096"])
        .arg(script)
        .arg("--time")
        .arg(dir)
        .output()
        .expect("node runs the page's reader");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| {
            (
                v["file"].as_str().unwrap_or("").to_string(),
                v["ms"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect()
}
