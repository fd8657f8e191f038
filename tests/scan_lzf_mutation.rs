//! A seeded randomized test of PCD `DATA binary_compressed` and its LZF decoder, the stable-Rust twin of
//! the cargo-fuzz target `fuzz/fuzz_targets/pcd_lzf.rs`. The seeds are the compressed PCD files of the
//! shared scan vectors (`tests/scan_vectors/pcd/*compressed*.pcd` and `err_lzf_*.pcd`: every field type,
//! organized clouds with NaN, padding and multi-count fields, rings, long back-references, and the
//! malformed ones). Each is mutated (bit flips, byte sets, truncation, the two declared sizes, the LZF
//! control bytes, the header's WIDTH/POINTS/COUNT, inserted and deleted ranges) many thousand times, and
//! every input is given to
//! - the reader (`read_scan_bytes` as PCD): a scan, or an error naming the file; never a panic; bytes
//!   held at once at most 256 × the input's size + 1 MiB (LZF expands at most 88-fold, and the points
//!   take at most 18 bytes per 12-byte record on top);
//! - the decoder (`lzf::decompress`) on the stream after the sizes with the declared uncompressed size
//!   (capped at 88 × the stream): exactly that many bytes or an error, the same outcome as the plain
//!   reference decoder below, and at most the declared size + 1 MiB held.
//!
//! `FIDNET_LZF_MUTATION_INPUTS` (default 100,000) and `FIDNET_LZF_MUTATION_SEED` change the run;
//! `-- --nocapture` prints inputs run, crashes, the slowest input and the peak memory. Inputs that fail
//! are written under the target's temp dir.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fidnet::io::scan::{lzf, read_scan_bytes, ScanFormat};

#[path = "support/counting.rs"]
mod counting;

use counting::{measured, Rng};

#[global_allocator]
static ALLOC: counting::Counting = counting::Counting;

thread_local! {
    /// Whether this thread is inside a measured call (its panics are reported with the input).
    static IN_CALL: Cell<bool> = const { Cell::new(false) };
}

/// [`measured`] with the call marked, so that the panic hook stays quiet inside it.
fn measured_call<T>(f: impl FnOnce() -> T) -> (T, usize) {
    IN_CALL.with(|c| c.set(true));
    let r = measured(f);
    IN_CALL.with(|c| c.set(false));
    r
}

/// An LZF decoder written as plainly as possible (byte by byte, every read through `get`), the
/// oracle for `lzf::decompress`: `Some(output)` when the stream decodes to exactly `expected` bytes.
fn reference(input: &[u8], expected: usize) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < input.len() {
        let c = input[i] as usize;
        i += 1;
        if c < 32 {
            for _ in 0..=c {
                out.push(*input.get(i)?);
                i += 1;
            }
        } else {
            let mut len = c >> 5;
            if len == 7 {
                len += *input.get(i)? as usize;
                i += 1;
            }
            let back = ((c & 31) << 8) + *input.get(i)? as usize + 1;
            i += 1;
            for _ in 0..len + 2 {
                let b = *out.get(out.len().checked_sub(back)?)?;
                out.push(b);
            }
        }
        if out.len() > expected {
            return None;
        }
    }
    (out.len() == expected).then_some(out)
}

const MARK: &[u8] = b"DATA binary_compressed\n";

/// The stream after the sizes and the declared uncompressed size, when `b` has them.
fn stream_of(b: &[u8]) -> Option<(usize, &[u8])> {
    let at = b.windows(MARK.len()).position(|w| w == MARK)? + MARK.len();
    let body = b.get(at..)?;
    let declared = u32::from_le_bytes(body.get(4..8)?.try_into().unwrap()) as usize;
    Some((declared, body.get(8..)?))
}

fn seeds() -> Vec<(String, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/scan_vectors/pcd");
    let mut seeds: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.contains("compressed") || n.starts_with("err_lzf_")
        })
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    seeds.sort();
    assert!(seeds.len() >= 20, "the scan vectors' compressed files");
    seeds
}

const U32S: [u32; 10] = [0, 1, 2, 7, 48, 255, 65535, 1 << 24, u32::MAX - 1, u32::MAX];

/// One mutation of `seed` (one to four edits).
fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = b.len();
        let sizes_at = b
            .windows(MARK.len())
            .position(|w| w == MARK)
            .map(|p| p + MARK.len());
        match rng.below(10) {
            0 if n > 0 => {
                let i = rng.below(n);
                b[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                b[i] = [0u8, 31, 32, 0x1f, 0x20, 0xe0, 0xff, 7 << 5][rng.below(8)];
            }
            2 => b.truncate(rng.below(n + 1)),
            // A declared size: random, one of U32S, or nudged.
            3 | 4 => {
                if let Some(at) = sizes_at.filter(|&a| a + 8 <= n) {
                    let k = at + 4 * rng.below(2);
                    let old = u32::from_le_bytes(b[k..k + 4].try_into().unwrap());
                    let v = match rng.below(3) {
                        0 => rng.next() as u32,
                        1 => U32S[rng.below(U32S.len())],
                        _ => old.wrapping_add(rng.below(9) as u32).wrapping_sub(4),
                    };
                    b[k..k + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
            // An LZF control byte: a back-reference of a random length and distance.
            5 | 6 => {
                if let Some(at) = sizes_at.filter(|&a| a + 8 < n) {
                    let i = at + 8 + rng.below(n - at - 8);
                    b[i] = (1 + rng.below(7) as u8) << 5 | rng.below(32) as u8;
                    if i + 1 < n {
                        b[i + 1] = rng.next() as u8;
                    }
                }
            }
            // A header number.
            7 => {
                let head = &b[..sizes_at.unwrap_or(0).min(n)];
                let key: &[u8] = [&b"WIDTH "[..], b"POINTS ", b"COUNT "][rng.below(3)];
                if let Some(p) = head.windows(key.len()).position(|w| w == key) {
                    let start = p + key.len();
                    let end = b[start..]
                        .iter()
                        .position(|&c| c == b' ' || c == b'\n')
                        .map_or(n, |e| start + e);
                    let v = [
                        "0",
                        "1",
                        "2",
                        "3",
                        "12",
                        "4000001",
                        "1000000",
                        "18446744073709551615",
                    ][rng.below(8)];
                    b.splice(start..end, v.bytes());
                }
            }
            8 if n > 0 => {
                let i = rng.below(n);
                let len = 1 + rng.below(16);
                let ins: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
                b.splice(i..i, ins);
            }
            _ if n > 0 => {
                let i = rng.below(n);
                let end = (i + 1 + rng.below(16)).min(n);
                b.drain(i..end);
            }
            _ => {}
        }
    }
    b
}

fn inputs() -> usize {
    std::env::var("FIDNET_LZF_MUTATION_INPUTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000)
}

fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<String>()
        .cloned()
        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
}

#[test]
fn mutated_binary_compressed() {
    let seeds = seeds();
    let mut rng = Rng(std::env::var("FIDNET_LZF_MUTATION_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x1A2F_5EED));
    let n = inputs();
    let path = Path::new("mutated.pcd");
    let fail_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("lzf-mutation-failures");
    // Panics inside the calls are collected with their input; any other is printed as usual.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !IN_CALL.with(Cell::get) {
            default_hook(info);
        }
    }));
    let mut failures: Vec<String> = Vec::new();
    let (mut accepted, mut decoded, mut panics) = (0usize, 0usize, 0usize);
    let (mut slowest, mut slowest_what) = (Duration::ZERO, String::new());
    let (mut peak, mut peak_what) = (0usize, String::new());
    let start = Instant::now();
    for i in 0..n {
        let (seed_name, seed) = &seeds[rng.below(seeds.len())];
        let input = mutate(&mut rng, seed);
        let mut problem = None;
        // The reader.
        let t = Instant::now();
        let (got, held) = measured_call(|| {
            catch_unwind(AssertUnwindSafe(|| {
                read_scan_bytes(&input, Some(ScanFormat::Pcd), path)
            }))
        });
        let dt = t.elapsed();
        match got {
            Err(p) => {
                panics += 1;
                problem = Some(format!("the reader panicked: {}", panic_message(p)));
            }
            Ok(Err(e)) if !e.to_string().contains("mutated.pcd") => {
                problem = Some(format!("the error does not name the file: {e}"));
            }
            Ok(Err(_)) => {}
            Ok(Ok(scan)) => {
                accepted += 1;
                if scan.points.is_empty()
                    || scan
                        .ring
                        .as_ref()
                        .is_some_and(|r| r.len() != scan.points.len())
                {
                    problem = Some("an inconsistent scan".into());
                }
            }
        }
        let bound = 256 * input.len() + (1 << 20);
        if held > bound {
            problem = Some(format!(
                "the reader held {held} bytes for {} input bytes",
                input.len()
            ));
        }
        // The decoder alone, against the reference.
        let mut held_lzf = 0;
        let mut dt_lzf = Duration::ZERO;
        if let Some((declared, stream)) = stream_of(&input) {
            let expected = declared.min(stream.len() * lzf::MAX_RATIO as usize);
            let t = Instant::now();
            let (got, held) = measured_call(|| catch_unwind(|| lzf::decompress(stream, expected)));
            dt_lzf = t.elapsed();
            held_lzf = held;
            match got {
                Err(p) => {
                    panics += 1;
                    problem = Some(format!("the decoder panicked: {}", panic_message(p)));
                }
                Ok(got) => {
                    let want = reference(stream, expected);
                    if got.as_ref().ok() != want.as_ref() {
                        problem = Some(format!(
                            "the decoder gave {:?}, the reference {}",
                            got.as_ref().map(Vec::len),
                            want.map_or("an error".into(), |w| format!("{} bytes", w.len()))
                        ));
                    }
                    decoded += usize::from(got.is_ok());
                }
            }
            if held > expected + (1 << 20) {
                problem = Some(format!(
                    "the decoder held {held} bytes for {expected} declared"
                ));
            }
        }
        if dt + dt_lzf > slowest {
            slowest = dt + dt_lzf;
            slowest_what = format!("input {i} (from {seed_name}, {} bytes)", input.len());
        }
        if held.max(held_lzf) > peak {
            peak = held.max(held_lzf);
            peak_what = format!("input {i} (from {seed_name}, {} bytes)", input.len());
        }
        if let Some(p) = problem {
            if failures.len() < 20 {
                let _ = std::fs::create_dir_all(&fail_dir);
                let dump = fail_dir.join(format!("{i}.pcd"));
                let _ = std::fs::write(&dump, &input);
                failures.push(format!(
                    "input {i} from {seed_name} ({}): {p}",
                    dump.display()
                ));
            }
        }
    }
    let _ = std::panic::take_hook();
    println!(
        "binary_compressed mutation: {n} inputs from {} seeds in {:.2} s: {accepted} read as a scan, \
         {decoded} LZF streams decoded to their declared size, {panics} panics (crashes), {} failures; \
         slowest input {:.2} ms ({slowest_what}); peak memory {:.1} kB ({peak_what})",
        seeds.len(),
        start.elapsed().as_secs_f64(),
        failures.len(),
        slowest.as_secs_f64() * 1e3,
        peak as f64 / 1e3,
    );
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(
        accepted > 0 && accepted < n,
        "the mutations both keep and break files"
    );
}

#[test]
fn reference_decoder_on_hand_streams() {
    // The oracle itself, on streams decoded by hand.
    assert_eq!(
        reference(&[2, b'a', b'b', b'c', 4 << 5, 2], 9).unwrap(),
        b"abcabcabc"
    );
    assert_eq!(reference(&[0, b'z', 7 << 5, 3, 0], 13).unwrap(), [b'z'; 13]);
    assert_eq!(reference(&[0, b'z', 1 << 5, 1], 4), None);
    assert_eq!(reference(&[0, 1], 2), None);
}
