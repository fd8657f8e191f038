//! Checks shared by the fuzz targets: an input may be refused, but only with a `fidnet::Error` whose
//! message names the file; an accepted scan is self-consistent.

use std::path::Path;

use fidnet::io::scan::{read_scan_bytes, Scan, ScanFormat};

/// Parses `data` as `format` under the name `name` and checks the outcome.
#[allow(dead_code)]
pub fn check_scan(data: &[u8], format: ScanFormat, name: &str) {
    let path = Path::new(name);
    match read_scan_bytes(data, Some(format), path) {
        Ok(scan) => check_ok(&scan, path),
        Err(e) => check_err(&e, name),
    }
}

#[allow(dead_code)]
fn check_ok(scan: &Scan, path: &Path) {
    assert!(!scan.points.is_empty(), "an accepted scan has points");
    assert_eq!(scan.source, path);
    if let Some(ring) = &scan.ring {
        assert_eq!(ring.len(), scan.points.len(), "one ring per point");
    }
}

/// An error must name the file it is about.
pub fn check_err(e: &fidnet::Error, name: &str) {
    let msg = e.to_string();
    assert!(msg.contains(name), "error does not name the file: {msg}");
}
