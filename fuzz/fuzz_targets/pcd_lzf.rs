//! PCD `DATA binary_compressed`: the whole reader (`read_scan_bytes` as Pcd), and the LZF decoder
//! (`fidnet::io::scan::lzf::decompress`) alone on the stream after the sizes, with the declared
//! uncompressed size (capped at LZF's largest ratio). Seeds: `seeds/pcd_lzf/`, the compressed PCD
//! files of `tests/scan_vectors/pcd/` (well-formed and malformed).
#![no_main]

use libfuzzer_sys::fuzz_target;

use fidnet::io::scan::lzf;

mod common;

const MARK: &[u8] = b"DATA binary_compressed\n";

fuzz_target!(|data: &[u8]| {
    common::check_scan(data, fidnet::io::scan::ScanFormat::Pcd, "fuzz.pcd");
    let Some(at) = data.windows(MARK.len()).position(|w| w == MARK) else {
        return;
    };
    let body = &data[at + MARK.len()..];
    if body.len() < 8 {
        return;
    }
    let declared = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
    let stream = &body[8..];
    let expected = declared.min(stream.len() * lzf::MAX_RATIO as usize);
    match lzf::decompress(stream, expected) {
        Ok(out) => {
            assert_eq!(out.len(), expected, "decoded to the declared size");
            assert!(out.capacity() <= expected.max(1) * 2, "bounded output");
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
});
