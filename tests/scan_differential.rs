//! The differential test of the two scan readers (issue: the page reads every file exactly as the CLI
//! does): a seeded generator mutates the shared scan vectors (`tests/scan_vectors/`: PCD ascii,
//! binary and binary_compressed, PLY, KITTI and nuScenes `.bin`) — bytes flipped, lines duplicated or
//! dropped, keywords re-cased (also by Unicode case mapping), whitespace swapped (also for Unicode
//! spaces and a byte-order mark), numbers lengthened past what a double holds, counts changed, files
//! truncated, JS object member names as PLY types — and reads every file with the CLI's reader here and
//! with the page's (`web/src/scan.js`, under Node through `web/scripts/read_scans.js`). They must agree
//! on every file: both refuse it with the same kind of error, or both give the same f32 bits and rings.
//!
//! `FIDNET_DIFF_FILES` (default 3000) and `FIDNET_DIFF_SEED` (default 1) size and seed a run;
//! `FIDNET_DIFF_KEEP=DIR` keeps the files (and `outcomes.tsv`) there.

#[path = "support/counting.rs"]
mod counting;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use counting::Rng;
use fidnet::io::scan::read_scan_bytes;
use fidnet::Error;
use serde_json::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A seed file: its name (format by extension) and bytes.
struct Seed {
    name: String,
    bytes: Vec<u8>,
}

fn seeds() -> Vec<Seed> {
    let dir = root().join("tests/scan_vectors");
    let mut out = vec![];
    for sub in ["kitti", "nuscenes", "pcd", "ply"] {
        let mut names: Vec<_> = std::fs::read_dir(dir.join(sub))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        names.sort();
        for p in names {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            let bytes = std::fs::read(&p).unwrap();
            if bytes.len() <= 1 << 20 {
                out.push(Seed { name, bytes });
            }
        }
    }
    out
}

/// The mutation classes, by name.
const CLASSES: [&str; 12] = [
    "flip",
    "dup-line",
    "drop-line",
    "recase",
    "unicode-case",
    "whitespace",
    "bom",
    "long-number",
    "count",
    "truncate",
    "js-name",
    "blank-lines",
];

/// Line starts of `b` (offsets just after each `\n`, and 0).
fn line_starts(b: &[u8]) -> Vec<usize> {
    let mut v = vec![0];
    v.extend(
        b.iter()
            .enumerate()
            .filter(|(_, &c)| c == b'\n')
            .map(|(i, _)| i + 1),
    );
    v.retain(|&i| i < b.len());
    v
}

/// A random line of `b` as a range (without its `\n`), preferring the header (the first 20 lines).
fn some_line(b: &[u8], rng: &mut Rng) -> Option<std::ops::Range<usize>> {
    let starts = line_starts(b);
    if starts.is_empty() {
        return None;
    }
    let i = rng.below(starts.len().min(20));
    let s = starts[i];
    let e = b[s..]
        .iter()
        .position(|&c| c == b'\n')
        .map_or(b.len(), |p| s + p);
    Some(s..e)
}

fn splice(b: &[u8], at: std::ops::Range<usize>, with: &[u8]) -> Vec<u8> {
    [&b[..at.start], with, &b[at.end..]].concat()
}

/// Positions of ASCII letters in the first `n` bytes.
fn letters(b: &[u8], n: usize) -> Vec<usize> {
    (0..b.len().min(n))
        .filter(|&i| b[i].is_ascii_alphabetic())
        .collect()
}

/// Applies mutation `class` to `b`.
fn mutate(class: &str, b: &[u8], rng: &mut Rng) -> Vec<u8> {
    let header = b.len().min(400);
    match class {
        "flip" => {
            let mut m = b.to_vec();
            if !m.is_empty() {
                let i = rng.below(m.len());
                m[i] = rng.next() as u8;
            }
            m
        }
        "dup-line" | "drop-line" => match some_line(b, rng) {
            Some(r) if class == "dup-line" => {
                let line = [&b[r.clone()], b"\n"].concat();
                splice(b, r.start..r.start, &line)
            }
            Some(r) => splice(b, r.start..(r.end + 1).min(b.len()), b""),
            None => b.to_vec(),
        },
        "recase" => {
            let mut m = b.to_vec();
            for i in letters(b, header) {
                if rng.chance(1, 3) {
                    m[i] ^= 0x20;
                }
            }
            m
        }
        "unicode-case" => {
            // Letters that match ASCII only after Unicode case mapping: ſ→S, ı→I, K (Kelvin)→k, ﬁ→FI.
            let subs: [(&[u8], &str); 4] = [(b"s", "ſ"), (b"i", "ı"), (b"k", "K"), (b"fi", "ﬁ")];
            let (from, to) = subs[rng.below(subs.len())];
            let lower = b.to_ascii_lowercase();
            match lower[..header].windows(from.len()).position(|w| w == from) {
                Some(i) => splice(b, i..i + from.len(), to.as_bytes()),
                None => b.to_vec(),
            }
        }
        "whitespace" => {
            let spaces: [&str; 10] = [
                "\t", "\x0b", "\x0c", "\r", "\u{a0}", "\u{2028}", "\u{3000}", "\u{feff}", "\u{85}",
                "  ",
            ];
            let at: Vec<usize> = (0..b.len())
                .filter(|&i| b[i] == b' ' || b[i] == b'\n')
                .collect();
            if at.is_empty() {
                return b.to_vec();
            }
            let i = at[rng.below(at.len())];
            let s = spaces[rng.below(spaces.len())];
            if rng.chance(1, 2) {
                splice(b, i..i + 1, s.as_bytes())
            } else {
                splice(b, i..i, s.as_bytes())
            }
        }
        "bom" => [b"\xef\xbb\xbf".as_slice(), b].concat(),
        "long-number" => {
            // A decimal token in an ascii body gets 17–60 more digits (double rounding would differ).
            let text = b;
            let ends: Vec<usize> = (1..text.len())
                .filter(|&i| text[i - 1].is_ascii_digit() && !text[i].is_ascii_digit())
                .filter(|&i| {
                    text[..i]
                        .iter()
                        .rev()
                        .take_while(|c| c.is_ascii_digit())
                        .count()
                        > 0
                })
                .collect();
            if ends.is_empty() {
                return b.to_vec();
            }
            let i = ends[rng.below(ends.len())];
            let n = 17 + rng.below(44);
            let mut digits: Vec<u8> = (0..n).map(|_| b'0' + rng.below(10) as u8).collect();
            if !text[..i].contains(&b'.') || rng.chance(1, 2) {
                digits.insert(0, b'.');
            }
            splice(b, i..i, &digits)
        }
        "count" => {
            // A number in the header becomes 0, one more or less, or huge.
            let nums: Vec<usize> = (0..header)
                .filter(|&i| b[i].is_ascii_digit() && (i == 0 || !b[i - 1].is_ascii_digit()))
                .collect();
            if nums.is_empty() {
                return b.to_vec();
            }
            let s = nums[rng.below(nums.len())];
            let e = s + b[s..].iter().take_while(|c| c.is_ascii_digit()).count();
            let v: u64 = std::str::from_utf8(&b[s..e]).unwrap().parse().unwrap_or(0);
            let new = match rng.below(5) {
                0 => 0,
                1 => v + 1,
                2 => v.saturating_sub(1),
                3 => 25_000_000,
                _ => u64::MAX,
            };
            splice(b, s..e, new.to_string().as_bytes())
        }
        "truncate" => b[..rng.below(b.len().max(1))].to_vec(),
        "js-name" => {
            let names = [
                "constructor",
                "toString",
                "__proto__",
                "hasOwnProperty",
                "valueOf",
                "prototype",
            ];
            let name = names[rng.below(names.len())];
            let words: Vec<usize> = (0..header)
                .filter(|&i| b[i].is_ascii_alphabetic() && (i == 0 || b[i - 1] == b' '))
                .collect();
            if words.is_empty() {
                return b.to_vec();
            }
            let s = words[rng.below(words.len())];
            let e = s + b[s..]
                .iter()
                .take_while(|c| c.is_ascii_alphanumeric() || **c == b'_')
                .count();
            splice(b, s..e, name.as_bytes())
        }
        "blank-lines" => match some_line(b, rng) {
            Some(r) => {
                let blank = b"\n".repeat(1 + rng.below(2000));
                splice(b, r.end..r.end, &blank)
            }
            None => b.to_vec(),
        },
        other => panic!("unknown mutation {other}"),
    }
}

/// FNV-1a 64 over the points' f32 bits (any NaN as 0x7fc00000) and the rings (as read_scans.js).
fn digest(points: &[[f32; 4]], ring: Option<&[u16]>) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut byte = |b: u8| h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    for v in points.iter().flatten() {
        let w = if v.is_nan() { 0x7fc0_0000 } else { v.to_bits() };
        w.to_le_bytes().into_iter().for_each(&mut byte);
    }
    for r in ring.unwrap_or_default() {
        r.to_le_bytes().into_iter().for_each(&mut byte);
    }
    format!("{h:016x}")
}

/// The CLI reader's outcome, in read_scans.js's terms: `ok n digest` or the error kind; and the
/// error's message.
fn cli_outcome(name: &str, bytes: &[u8]) -> (String, Option<String>) {
    let e = match read_scan_bytes(bytes, None, Path::new(name)) {
        Ok(s) => {
            let d = digest(&s.points, s.ring.as_deref());
            return (format!("ok {} {d}", s.points.len()), None);
        }
        Err(e) => e,
    };
    let kind = match &e {
        Error::Format { .. } => "format".into(),
        Error::UnusableScan { .. } => "unusable".into(),
        Error::Limit { .. } => "limit".into(),
        e => format!("other: {e}"),
    };
    (kind, Some(e.to_string()))
}

fn page_outcome(v: &Value) -> String {
    match v["ok"].as_bool() {
        Some(true) => format!("ok {} {}", v["n"], v["digest"].as_str().unwrap_or("")),
        _ => v["kind"].as_str().unwrap_or("?").to_string(),
    }
}

/// Reads every file of `dir` with the page's reader under Node.
fn page_outcomes(dir: &Path) -> BTreeMap<String, Value> {
    let script = root().join("web/scripts/read_scans.js");
    let out = Command::new("node")
        .arg(&script)
        .arg(dir)
        .output()
        .expect("node (Node.js) runs the page's reader: install it to run this test");
    assert!(
        out.status.success(),
        "read_scans.js failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap();
            (v["file"].as_str().unwrap().to_string(), v)
        })
        .collect()
}

#[test]
fn the_page_and_the_cli_read_every_mutated_file_alike() {
    let (files, seed) = (
        env_or("FIDNET_DIFF_FILES", 3000),
        env_or("FIDNET_DIFF_SEED", 1),
    );
    let dir = match std::env::var_os("FIDNET_DIFF_KEEP") {
        Some(d) => PathBuf::from(d),
        None => std::env::temp_dir().join(format!("fidnet-diff-{}", std::process::id())),
    };
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let seeds = seeds();
    let mut rng = Rng::new(seed);
    let mut made = BTreeMap::new();
    for i in 0..files {
        let s = &seeds[rng.below(seeds.len())];
        let class = CLASSES[rng.below(CLASSES.len())];
        let mut bytes = mutate(class, &s.bytes, &mut rng);
        if rng.chance(1, 4) {
            let again = CLASSES[rng.below(CLASSES.len())];
            bytes = mutate(again, &bytes, &mut rng);
        }
        let name = format!("{i:06}-{class}-{}", s.name);
        std::fs::write(dir.join(&name), &bytes).unwrap();
        made.insert(name, (class, bytes));
    }
    let page = page_outcomes(&dir);
    let (mut agree, mut by_class) = (0, BTreeMap::<&str, (u32, u32)>::new());
    let (mut refused, mut same_message, mut worded) = (0, 0, vec![]);
    let mut report = vec![];
    for (name, (class, bytes)) in &made {
        let (cli, message) = cli_outcome(name, bytes);
        let pv = page.get(name).unwrap_or(&Value::Null);
        let js = page_outcome(pv);
        if let Some(m) = message.filter(|_| cli == js) {
            refused += 1;
            match pv["message"].as_str() == Some(m.as_str()) {
                true => same_message += 1,
                false => worded.push(format!("{name}\n    cli  {m}\n    page {}", pv["message"])),
            }
        }
        let e = by_class.entry(class).or_default();
        e.0 += 1;
        if cli == js {
            agree += 1;
        } else {
            e.1 += 1;
            report.push(format!("{name}\tcli {cli}\tpage {js}\t{}", pv["message"]));
        }
    }
    std::fs::write(dir.join("outcomes.tsv"), report.join("\n")).unwrap();
    eprintln!("{files} files (seed {seed}), {agree} agree; of the {refused} both refuse, {same_message} with the same message:");
    for (class, (n, bad)) in &by_class {
        eprintln!("  {class:<13} {n:>6} files, {bad} disagree");
    }
    for line in worded.iter().take(8) {
        eprintln!("  worded apart: {line}");
    }
    for line in report.iter().take(30) {
        eprintln!("  {line}");
    }
    if std::env::var_os("FIDNET_DIFF_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert!(
        report.is_empty(),
        "{} of {files} files read differently",
        report.len()
    );
}
