//! `read_scan_bytes` as Pcd.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    common::check_scan(data, fidnet::io::scan::ScanFormat::Pcd, "fuzz.pcd");
});
