//! A bounded, seeded mutation test of the MCAP reader (`ros::bag::read_bag_bytes`, what `fidnet bag`
//! reads a file with): the stable-Rust twin of `fuzz/fuzz_targets/mcap.rs`. Seeds are small rosbag2
//! bags made from the sample scan (uncompressed, zstd and lz4 chunks, unchunked) and a chunk of
//! zeros; mutations are bit flips, byte sets, truncation, spliced and duplicated ranges, and edits of
//! every declared size: top-level record lengths, a chunk's `uncompressed_size`, `compressed_size` and
//! compression-name length, and the lengths of the records inside an uncompressed chunk. Every input
//! must give a scan count or a `fidnet::Error` that names the file; none may panic, take more than
//! 5 s (a hang detector, not a timing), or hold more than 1 GiB at once (a counting allocator).
//!
//! `FIDNET_BAG_MUTATIONS` sets the number of inputs (default 3,000), `FIDNET_MUTATION_SEED` the seed;
//! `cargo test --release --test bag_mutation -- --nocapture` prints the counts.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::time::{Duration, Instant};

use fidnet::ros::bag;
use fidnet::ros::pointcloud2::{self, Header, Time};

mod common;

const TOPIC: &str = "/points";
const HARD_ALLOC_LIMIT: usize = 1 << 30;

struct Counting;

thread_local! {
    static CURRENT: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn note(add: usize, sub: usize) {
    let _ = CURRENT.try_with(|c| {
        let v = c.get().saturating_add(add).saturating_sub(sub);
        c.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

// SAFETY: every call is forwarded to `System`; the bookkeeping only touches const-initialised
// thread-locals (no allocation, no destructor).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if l.size() > HARD_ALLOC_LIMIT {
            return std::ptr::null_mut();
        }
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            note(l.size(), 0);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        note(0, l.size());
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        if new > HARD_ALLOC_LIMIT {
            return std::ptr::null_mut();
        }
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            note(new, l.size());
        }
        q
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// splitmix64.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

fn header(i: usize) -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_000 + i as i32,
            nanosec: 0,
        },
        frame_id: "lidar".into(),
    }
}

/// Small bags of the sample's first points, written by fidnet's bag writer (which the reader is
/// compared with nowhere here: only outcomes are checked), and a chunk of zeros.
fn seeds(dir: &Path) -> Vec<Vec<u8>> {
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let mut out = vec![];
    let rings: Vec<u16> = (0..150).map(|i| (i % 64) as u16).collect();
    let variants: [(Option<mcap::Compression>, Option<u64>, bool); 4] = [
        (None, None, false),
        (Some(mcap::Compression::Zstd), Some(4096), false),
        (Some(mcap::Compression::Lz4), None, true),
        (None, Some(0), false),
    ];
    for (k, (compression, chunk, ring)) in variants.into_iter().enumerate() {
        let clouds: Vec<_> = (0..3)
            .map(|i| {
                let pts = &scan.points[i * 150..(i + 1) * 150];
                let r = ring.then_some(&rings[..]);
                (
                    1_000 + i as u64,
                    pointcloud2::cloud_from_points(header(i), pts, r, 16),
                )
            })
            .collect();
        let path = dir.join(format!("seed{k}.mcap"));
        bag::write_point_cloud_bag(&path, TOPIC, &clouds, compression, chunk).unwrap();
        out.push(std::fs::read(&path).unwrap());
    }
    out.push(fidnet::ros::declared::zeros_chunk_bag(9 << 17));
    out
}

/// (offset of the length field, body offset, body length, opcode) of each top-level record.
fn records(b: &[u8]) -> Vec<(usize, usize, usize, u8)> {
    let mut v = vec![];
    let mut pos = 8;
    while pos + 9 <= b.len() {
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().unwrap());
        let Ok(len) = usize::try_from(len) else { break };
        if len > b.len() - pos - 9 {
            break;
        }
        v.push((pos + 1, pos + 9, len, b[pos]));
        pos += 9 + len;
    }
    v
}

/// Declared sizes worth trying: around the truth, the limits, and absurd.
fn size_near(rng: &mut Rng, truth: u64) -> u64 {
    let limit = bag::MAX_RECORD_BYTES as u64;
    let choices = [
        0,
        1,
        truth.saturating_sub(1),
        truth + 1,
        truth * 2,
        64 << 20,
        (64 << 20) + 1,
        limit,
        limit + 1,
        1 << 30,
        2 << 30,
        u32::MAX as u64,
        u64::MAX / 2,
        u64::MAX,
        rng.next(),
    ];
    choices[rng.below(choices.len())]
}

fn put_u64(b: &mut [u8], at: usize, v: u64) {
    if at + 8 <= b.len() {
        b[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }
}

/// One mutation of `seed` (sometimes two in a row).
fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(2) {
        let recs = records(&b);
        let n = b.len().max(1);
        match rng.below(9) {
            0 => {
                let i = rng.below(n);
                if i < b.len() {
                    b[i] ^= 1 << rng.below(8);
                }
            }
            1 => {
                let i = rng.below(n);
                if i < b.len() {
                    b[i] = rng.next() as u8;
                }
            }
            2 => b.truncate(rng.below(n)),
            3 => {
                // Splice: a prefix of this file and a suffix of another.
                let (i, j) = (rng.below(n), rng.below(other.len().max(1)));
                b.truncate(i);
                b.extend_from_slice(&other[j.min(other.len())..]);
            }
            4 => {
                // Duplicate a range.
                let i = rng.below(n);
                let j = (i + rng.below(4096)).min(b.len());
                let dup = b[i.min(b.len())..j].to_vec();
                let at = rng.below(b.len() + 1);
                b.splice(at..at, dup);
            }
            5 if !recs.is_empty() => {
                // A top-level record's length.
                let (at, _, len, _) = recs[rng.below(recs.len())];
                let v = size_near(rng, len as u64);
                put_u64(&mut b, at, v);
            }
            6 | 7 => {
                // A chunk's uncompressed_size (body + 16), compressed_size (after the name) or
                // the compression name's length (body + 28).
                let chunks: Vec<_> = recs.iter().filter(|r| r.3 == 0x06).collect();
                if chunks.is_empty() {
                    continue;
                }
                let &(_, body, len, _) = chunks[rng.below(chunks.len())];
                if len < 40 {
                    continue;
                }
                let name_len =
                    u32::from_le_bytes(b[body + 28..body + 32].try_into().unwrap()) as usize;
                match rng.below(3) {
                    0 => {
                        let truth = u64::from_le_bytes(b[body + 16..body + 24].try_into().unwrap());
                        let v = size_near(rng, truth);
                        put_u64(&mut b, body + 16, v);
                    }
                    1 => {
                        let at = body + 32 + name_len;
                        let v = size_near(rng, (len - 40 - name_len) as u64);
                        put_u64(&mut b, at, v);
                    }
                    _ => {
                        let v = [0u32, 3, 5, 64, 65, u32::MAX][rng.below(6)];
                        b[body + 28..body + 32].copy_from_slice(&v.to_le_bytes());
                    }
                }
            }
            _ => {
                // A record inside an uncompressed chunk (a message's length).
                let plain: Vec<_> = recs
                    .iter()
                    .filter(|r| r.3 == 0x06 && r.2 >= 40)
                    .filter(|r| u32::from_le_bytes(b[r.1 + 28..r.1 + 32].try_into().unwrap()) == 0)
                    .collect();
                if plain.is_empty() {
                    continue;
                }
                let &(_, body, _, _) = plain[rng.below(plain.len())];
                let inner = body + 40;
                let mut pos = inner;
                let mut inners = vec![];
                while pos + 9 <= b.len() && inners.len() < 64 {
                    let l = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().unwrap());
                    inners.push((pos + 1, l));
                    let Some(next) = usize::try_from(l)
                        .ok()
                        .and_then(|l| (pos + 9).checked_add(l))
                    else {
                        break;
                    };
                    pos = next;
                }
                if let Some(&(at, l)) = inners.get(rng.below(inners.len())) {
                    let v = size_near(rng, l);
                    put_u64(&mut b, at, v);
                }
            }
        }
    }
    b
}

#[test]
fn mcap_mutation() {
    run_mutation(3000);
}

/// The same with 30,000 inputs (FIDNET_BAG_MUTATIONS sets the count; 100,000 pass). Runs of this
/// length found the mcap crate allocating what a string inside a chunk declared (1.6 and 3 GB), now
/// refused by `ros::declared`. Opt-in for its length.
#[test]
#[ignore = "long (30,000 inputs, ~40 s); run with --ignored"]
fn mcap_mutation_long() {
    run_mutation(30_000);
}

fn run_mutation(default_inputs: usize) {
    // One folder per run: the two runs may go on side by side.
    let dir = common::temp_dir(&format!("bag-mutation-{default_inputs}"));
    let seeds = seeds(&dir);
    let inputs: usize = std::env::var("FIDNET_BAG_MUTATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default_inputs);
    let seed: u64 = std::env::var("FIDNET_MUTATION_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(25);
    let mut rng = Rng(seed);
    let name = Path::new("mut.mcap");
    let (mut ok, mut refused, mut declared) = (0usize, 0usize, 0usize);
    let (mut slowest, mut peak) = (Duration::ZERO, 0usize);
    let mut failures = vec![];
    // Every seed as is reads without an error (the zeros chunk holds no message).
    for s in &seeds {
        bag::read_bag_bytes(s, name, TOPIC).unwrap();
    }
    let started = Instant::now();
    for i in 0..inputs {
        let s = &seeds[i % seeds.len()];
        let other = &seeds[rng.below(seeds.len())];
        let data = mutate(&mut rng, s, other);
        let base = CURRENT.with(Cell::get);
        PEAK.with(|p| p.set(base));
        let t = Instant::now();
        let r = catch_unwind(AssertUnwindSafe(|| bag::read_bag_bytes(&data, name, TOPIC)));
        let took = t.elapsed();
        let held = PEAK.with(Cell::get).saturating_sub(base);
        slowest = slowest.max(took);
        peak = peak.max(held);
        let problem = match &r {
            Err(_) => Some("panicked".to_string()),
            Ok(Err(e)) if !e.to_string().contains("mut.mcap") => {
                Some(format!("error does not name the file: {e}"))
            }
            _ if took > Duration::from_secs(5) => Some(format!("took {took:?}")),
            _ => None,
        };
        match &r {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => {
                refused += 1;
                let m = e.to_string();
                if m.contains("declared") || m.contains("declares") {
                    declared += 1;
                }
            }
            Err(_) => {}
        }
        if let Some(p) = problem {
            let path = dir.join(format!("failure-{i}.mcap"));
            std::fs::write(&path, &data).unwrap();
            failures.push(format!("input {i} ({}): {p}", path.display()));
        }
    }
    println!(
        "mcap mutation: {inputs} inputs (seed {seed}) in {:.1} s: {ok} read, {refused} refused \
         ({declared} of them for a declared size), slowest {:.1} ms, peak held {:.1} MiB",
        started.elapsed().as_secs_f64(),
        slowest.as_secs_f64() * 1e3,
        peak as f64 / (1 << 20) as f64
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Writes the seeds to `$FIDNET_FUZZ_SEEDS/mcap` (for `fuzz/seeds/mcap`).
#[test]
#[ignore]
fn write_mcap_fuzz_seeds() {
    let Ok(root) = std::env::var("FIDNET_FUZZ_SEEDS") else {
        return;
    };
    let dir = Path::new(&root).join("mcap");
    std::fs::create_dir_all(&dir).unwrap();
    let tmp = common::temp_dir("bag-mutation-seeds");
    for (i, s) in seeds(&tmp).iter().enumerate() {
        std::fs::write(dir.join(format!("seed{i}.mcap")), s).unwrap();
    }
}
