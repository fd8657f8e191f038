//! `read_labels_bytes`: one little-endian u32 per point.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.label");
    match fidnet::io::scan::read_labels_bytes(data, path) {
        Ok(labels) => assert_eq!(labels.len() * 4, data.len()),
        Err(e) => common::check_err(&e, "fuzz.label"),
    }
});
