//! `read_scan_bytes` as Ply.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    common::check_scan(data, fidnet::io::scan::ScanFormat::Ply, "fuzz.ply");
});
