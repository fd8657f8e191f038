//! A bounded, seeded mutation test of every reader of user files: the scan formats (KITTI `.bin`,
//! nuScenes `.pcd.bin`, PCD, PLY), `.label` files and weight files (safetensors, then the network build
//! and BatchNorm folding). It is the stable-Rust twin of the cargo-fuzz targets in `fuzz/`.
//!
//! The inputs are the repository's real files (truncated to a few hundred points), mutated by bit flips,
//! byte sets, truncation, header edits (PCD `POINTS`/`WIDTH`/`SIZE`/`TYPE`…, PLY `element`/`property`
//! lines, the safetensors header length and JSON), splices of two files, duplicated and deleted
//! ranges, and for weight files also tensor-level edits re-encoded as valid safetensors. Every input must
//! give either a value or a `fidnet::Error` whose message names the file; none may panic, take more
//! than a second, or allocate more than a fixed multiple of its size (a counting global allocator
//! measures each call; one allocation above 1 GiB fails outright).
//!
//! `FIDNET_MUTATION_INPUTS` overrides the number of inputs per reader (default 20,000) and
//! `FIDNET_MUTATION_SEED` the seed. Inputs that fail are written under the target's temp dir so they can
//! become regression tests. `cargo test --release --test mutation -- --nocapture` prints the counts and
//! times per reader.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fidnet::io::scan::{read_labels_bytes, read_scan_bytes, ScanFormat};
use fidnet::model::random::{random_state_dict, Topology};
use fidnet::model::weights::{encode_safetensors, WeightFile};
use fidnet::model::Model;

// ---------------------------------------------------------------------------------------------------
// Allocation accounting
// ---------------------------------------------------------------------------------------------------

#[path = "support/counting.rs"]
mod counting;

use counting::{measured, Rng};

#[global_allocator]
static ALLOC: counting::Counting = counting::Counting;

// ---------------------------------------------------------------------------------------------------
// Randomness
// ---------------------------------------------------------------------------------------------------

// ---------------------------------------------------------------------------------------------------
// Seeds: the repository's real files, truncated
// ---------------------------------------------------------------------------------------------------

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn read_head(rel: &str, bytes: usize) -> Vec<u8> {
    let b = std::fs::read(repo(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
    b[..bytes.min(b.len())].to_vec()
}

const SAMPLE_BIN: &str = "data/sample/000000.bin";
const SAMPLE_LABEL: &str = "data/sample/000000.label";
const OUSTER_BIN: &str = "tests/data/rellis3d_ouster_os1_64_000104.bin";
const OUSTER_LABEL: &str = "tests/data/rellis3d_ouster_os1_64_000104.label";
const VLP32C_BIN: &str = "tests/data/rellis3d_velodyne_vlp32c_000104.bin";
const NUSCENES_BIN: &str = "tests/data/nuscenes_hdl32e_LIDAR_TOP_1532402927647951.pcd.bin";
const DEMO_WEIGHTS: &str = "data/demo_w4.safetensors";

/// Points of a seed (a few hundred keep each input small and the test fast).
const SEED_POINTS: usize = 256;

/// The first `n` points of a KITTI `.bin`.
fn kitti_points(rel: &str, n: usize) -> Vec<[f32; 4]> {
    let b = read_head(rel, n * 16);
    b.chunks_exact(16)
        .map(|c| {
            std::array::from_fn(|i| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().unwrap()))
        })
        .collect()
}

/// The first `n` points of a nuScenes `.pcd.bin` (x, y, z, intensity, ring).
fn nuscenes_points(n: usize) -> Vec<[f32; 5]> {
    let b = read_head(NUSCENES_BIN, n * 20);
    b.chunks_exact(20)
        .map(|c| {
            std::array::from_fn(|i| f32::from_le_bytes(c[4 * i..4 * i + 4].try_into().unwrap()))
        })
        .collect()
}

/// A named seed input.
type Seed = (String, Vec<u8>);

fn seeds_kitti() -> Vec<Seed> {
    vec![
        (
            "sample_000000_head.bin".into(),
            read_head(SAMPLE_BIN, SEED_POINTS * 16),
        ),
        (
            "ouster_os1_64_head.bin".into(),
            read_head(OUSTER_BIN, SEED_POINTS * 16),
        ),
        (
            "vlp32c_head.bin".into(),
            read_head(VLP32C_BIN, SEED_POINTS * 16),
        ),
    ]
}

fn seeds_nuscenes() -> Vec<Seed> {
    vec![(
        "nuscenes_hdl32e_head.pcd.bin".into(),
        read_head(NUSCENES_BIN, SEED_POINTS * 20),
    )]
}

fn seeds_pcd() -> Vec<Seed> {
    let n = SEED_POINTS / 2;
    let kitti = kitti_points(SAMPLE_BIN, n);
    let ouster = kitti_points(OUSTER_BIN, n);
    let nus = nuscenes_points(n);
    let header = |fields: &str, sizes: &str, types: &str, counts: &str, n: usize, data: &str| {
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {sizes}\n\
             TYPE {types}\nCOUNT {counts}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n\
             DATA {data}\n"
        )
        .into_bytes()
    };
    // ascii, x y z intensity (SemanticKITTI)
    let mut ascii = header(
        "x y z intensity",
        "4 4 4 4",
        "F F F F",
        "1 1 1 1",
        n,
        "ascii",
    );
    for p in &kitti {
        ascii.extend(format!("{:?} {:?} {:?} {:?}\n", p[0], p[1], p[2], p[3]).bytes());
    }
    // binary with a uint16 ring (nuScenes)
    let mut binary = header(
        "x y z intensity ring",
        "4 4 4 4 2",
        "F F F F U",
        "1 1 1 1 1",
        n,
        "binary",
    );
    for p in &nus {
        for v in &p[..4] {
            binary.extend(v.to_le_bytes());
        }
        binary.extend((p[4] as u16).to_le_bytes());
    }
    // binary, f64 coordinates, an rgb field and a 3-value normal (Ouster)
    let mut f64s = header(
        "x y z rgb normal intensity",
        "8 8 8 4 4 4",
        "F F F U F F",
        "1 1 1 1 3 1",
        n,
        "binary",
    );
    for p in &ouster {
        for v in &p[..3] {
            f64s.extend((*v as f64).to_le_bytes());
        }
        f64s.extend(0x00ff_8040u32.to_le_bytes());
        for v in [0.0f32, 0.0, 1.0, p[3]] {
            f64s.extend(v.to_le_bytes());
        }
    }
    // ascii organized (WIDTH × HEIGHT, no POINTS, no COUNT), ring as a float (nuScenes)
    let mut organized = format!(
        "VERSION .7\nFIELDS x y z i ring\nSIZE 4 4 4 4 4\nTYPE F F F F F\nWIDTH {}\nHEIGHT 8\nDATA ascii\n",
        n / 8
    )
    .into_bytes();
    for p in &nus[..n / 8 * 8] {
        organized
            .extend(format!("{:?} {:?} {:?} {:?} {:?}\r\n", p[0], p[1], p[2], p[3], p[4]).bytes());
    }
    vec![
        ("kitti_ascii.pcd".into(), ascii),
        ("nuscenes_binary_ring.pcd".into(), binary),
        ("ouster_binary_f64.pcd".into(), f64s),
        ("nuscenes_ascii_organized.pcd".into(), organized),
    ]
}

fn seeds_ply() -> Vec<Seed> {
    let n = SEED_POINTS / 2;
    let kitti = kitti_points(SAMPLE_BIN, n);
    let vlp = kitti_points(VLP32C_BIN, n);
    let nus = nuscenes_points(n);
    // ascii with an element before the vertices and faces after them (SemanticKITTI)
    let mut ascii = format!(
        "ply\nformat ascii 1.0\ncomment written by fidnet's mutation test\nelement camera 1\n\
         property float view_px\nproperty float view_py\nelement vertex {n}\nproperty float x\n\
         property float y\nproperty float z\nproperty float intensity\nelement face 1\n\
         property list uchar int vertex_indices\nend_header\n0.5 1.5\n"
    )
    .into_bytes();
    for p in &kitti {
        ascii.extend(format!("{:?} {:?} {:?} {:?}\n", p[0], p[1], p[2], p[3]).bytes());
    }
    ascii.extend(b"3 0 1 2\n");
    // binary little endian, double coordinates, ushort ring (nuScenes)
    let mut binary = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty double x\nproperty double y\n\
         property double z\nproperty float intensity\nproperty ushort ring\nend_header\n"
    )
    .into_bytes();
    for p in &nus {
        for v in &p[..3] {
            binary.extend((*v as f64).to_le_bytes());
        }
        binary.extend(p[3].to_le_bytes());
        binary.extend((p[4] as u16).to_le_bytes());
    }
    // binary, float32 coordinates, uchar intensity as CloudCompare names it, CRLF header (VLP-32C)
    let mut crlf = format!(
        "ply\r\nformat binary_little_endian 1.0\r\nobj_info fidnet\r\nelement vertex {n}\r\n\
         property float32 x\r\nproperty float32 y\r\nproperty float32 z\r\n\
         property uchar scalar_Intensity\r\nelement edge 0\r\nproperty int vertex1\r\nend_header\r\n"
    )
    .into_bytes();
    for p in &vlp {
        for v in &p[..3] {
            crlf.extend(v.to_le_bytes());
        }
        crlf.push(p[3].clamp(0.0, 255.0) as u8);
    }
    vec![
        ("kitti_ascii.ply".into(), ascii),
        ("nuscenes_binary_f64_ring.ply".into(), binary),
        ("vlp32c_binary_crlf.ply".into(), crlf),
    ]
}

fn seeds_labels() -> Vec<Seed> {
    vec![
        (
            "sample_000000_head.label".into(),
            read_head(SAMPLE_LABEL, SEED_POINTS * 4),
        ),
        (
            "ouster_os1_64_head.label".into(),
            read_head(OUSTER_LABEL, SEED_POINTS * 4),
        ),
    ]
}

/// A topology with one to three channels per layer, varied input channels, block counts and classes:
/// every code path of the build, with tiny tensors.
fn tiny_topology(rng: &mut Rng) -> Topology {
    let mut w = [0usize; 12];
    for v in &mut w {
        *v = 1 + rng.below(3);
    }
    let mut blocks = [0usize; 4];
    for b in &mut blocks {
        *b = *rng.pick(&[1, 1, 2, 0]);
    }
    Topology {
        in_channels: *rng.pick(&[5, 8, 8, 6, 0]),
        stem: [w[0], w[1], w[2], w[3]],
        widths: [w[4], w[5], w[6], w[7]],
        blocks,
        head: [w[8], w[9]],
        classes: *rng.pick(&[1, 2, 20, 20, 3]),
    }
}

type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

fn tiny_tensors(seed: u64) -> Tensors {
    let topo = Topology {
        in_channels: 5,
        stem: [1, 2, 1, 2],
        widths: [1, 2, 1, 1],
        blocks: [1, 2, 1, 1],
        head: [2, 1],
        // fidnet labels with SemanticKITTI's 20 classes; other counts are refused at load.
        classes: 20,
    };
    random_state_dict(&topo, seed)
}

fn seeds_weights() -> Vec<Seed> {
    let t = tiny_tensors(1);
    let mut module = t.clone();
    for x in &mut module {
        x.0 = format!("module.{}", x.0);
    }
    vec![
        (
            "tiny_f32.safetensors".into(),
            encode_safetensors(&t, "F32").unwrap(),
        ),
        (
            "tiny_f16.safetensors".into(),
            encode_safetensors(&t, "F16").unwrap(),
        ),
        (
            "tiny_bf16_module.safetensors".into(),
            encode_safetensors(&module, "BF16").unwrap(),
        ),
    ]
}

/// Argument vectors for the `cli` fuzz target (NUL-separated).
fn seeds_cli() -> Vec<Seed> {
    let v: &[&[&str]] = &[
        &[
            "segment",
            "data/sample/000000.bin",
            "--weights",
            "demo",
            "--post",
            "knn",
            "--knn-search",
            "7",
        ],
        &[
            "segment",
            "a.ply",
            "--out",
            "out",
            "--ply",
            "--png",
            "--save-logits",
            "--sensor",
            "os1-64",
        ],
        &[
            "project",
            "s.pcd",
            "--height",
            "32",
            "--width",
            "1024",
            "--fov-up",
            "10.67",
            "--fov-down",
            "-30.67",
        ],
        &[
            "project",
            "s.bin",
            "--format",
            "nuscenes",
            "--projection",
            "ring",
            "--save-input",
            "x.npy",
        ],
        &[
            "verify",
            "--weights",
            "random",
            "--seed",
            "7",
            "--precision",
            "f16",
            "--remission-scale",
            "0.5",
        ],
        &[
            "bench", "--cpu", "--iters", "2", "--warmup", "0", "--json", "b.json", "--sensor",
            "vlp32c",
        ],
        &[
            "eval", "--gt", "gt", "--pred", "pred", "--scans", "scans", "--json", "e.json",
        ],
        &["info", "demo"],
    ];
    v.iter()
        .enumerate()
        .map(|(i, args)| {
            (
                format!("{i}_{}.argv", args[0]),
                args.join("\0").into_bytes(),
            )
        })
        .collect()
}

/// Every seed is a valid file of its format: mutations start from inputs the readers accept.
#[test]
fn seeds_are_accepted() {
    let path = |n: &str| PathBuf::from(n);
    for (name, b) in seeds_kitti() {
        check_scan(&b, ScanFormat::KittiBin, &path(&name)).unwrap();
    }
    for (name, b) in seeds_nuscenes() {
        check_scan(&b, ScanFormat::NuScenesBin, &path(&name)).unwrap();
    }
    for (name, b) in seeds_pcd() {
        check_scan(&b, ScanFormat::Pcd, &path(&name)).unwrap();
    }
    for (name, b) in seeds_ply() {
        check_scan(&b, ScanFormat::Ply, &path(&name)).unwrap();
    }
    for (name, b) in seeds_labels() {
        check_labels(&b, &path(&name)).unwrap();
    }
    for (name, b) in seeds_weights() {
        check_weights(&b, &path(&name)).unwrap();
    }
}

/// Writes the seeds of every fuzz target to `$FIDNET_FUZZ_SEEDS/TARGET/` (see fuzz/README.md).
#[test]
#[ignore = "writes the fuzz seeds; run with FIDNET_FUZZ_SEEDS=fuzz/seeds"]
fn write_fuzz_seeds() {
    let root = PathBuf::from(std::env::var_os("FIDNET_FUZZ_SEEDS").expect("set FIDNET_FUZZ_SEEDS"));
    for (target, seeds) in [
        ("scan_bin", seeds_kitti()),
        ("scan_nuscenes", seeds_nuscenes()),
        ("scan_pcd", seeds_pcd()),
        ("scan_ply", seeds_ply()),
        ("labels", seeds_labels()),
        ("weights", seeds_weights()),
        ("cli", seeds_cli()),
    ] {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in seeds {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
    }
}

// ---------------------------------------------------------------------------------------------------
// Mutations
// ---------------------------------------------------------------------------------------------------

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kind {
    /// Fixed-size little-endian records (`.bin`, `.pcd.bin`, `.label`).
    Records,
    Pcd,
    Ply,
    Safetensors,
}

/// Inputs never grow beyond this (the seeds are ≤ 16 kB; the demo weights are 790 kB).
const MAX_INPUT: usize = 1 << 20;

const NUMBERS: &[&str] = &[
    "0",
    "1",
    "2",
    "3",
    "4",
    "5",
    "7",
    "8",
    "16",
    "20",
    "64",
    "127",
    "128",
    "255",
    "256",
    "65535",
    "65536",
    "2147483647",
    "2147483648",
    "4294967295",
    "4294967296",
    "9007199254740993",
    "9223372036854775807",
    "9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "340282366920938463463374607431768211456",
    "-1",
    "-0",
    "+1",
    "1.5",
    "1e3",
    "0x10",
    "nan",
    "inf",
    "",
    "00000000000000000000001",
];

const PCD_WORDS: &[&str] = &[
    "F",
    "U",
    "I",
    "X",
    "f",
    "1",
    "2",
    "3",
    "4",
    "8",
    "16",
    "0",
    "ascii",
    "binary",
    "binary_compressed",
    "BINARY",
    "x",
    "y",
    "z",
    "X",
    "intensity",
    "i",
    "ring",
    "rgb",
    "remission",
    "FIELDS",
    "SIZE",
    "TYPE",
    "COUNT",
    "WIDTH",
    "HEIGHT",
    "POINTS",
    "DATA",
    "VIEWPOINT",
    "VERSION",
    "#",
];

const PCD_LINES: &[&str] = &[
    "POINTS 18446744073709551615",
    "POINTS 4294967296",
    "WIDTH 4294967296",
    "HEIGHT 4294967296",
    "WIDTH 0",
    "COUNT 1 1 1 1000000000000",
    "FIELDS x y z x",
    "SIZE 4 4 4 1",
    "TYPE F F F U",
    "DATA binary_compressed",
    "DATA ascii",
    "DATA binary",
    "DATA",
    "FIELDS",
];

const PLY_WORDS: &[&str] = &[
    "float",
    "double",
    "uchar",
    "char",
    "int",
    "uint",
    "short",
    "ushort",
    "int8",
    "uint8",
    "float32",
    "float64",
    "int64",
    "list",
    "vertex",
    "face",
    "camera",
    "element",
    "property",
    "format",
    "ascii",
    "binary_little_endian",
    "binary_big_endian",
    "end_header",
    "comment",
    "x",
    "y",
    "z",
    "intensity",
    "ring",
    "1.0",
    "ply",
];

const PLY_LINES: &[&str] = &[
    "element vertex 18446744073709551615",
    "element vertex 4294967296",
    "element camera 18446744073709551615",
    "element vertex 0",
    "property list uchar int vertex_indices",
    "property list uint float x",
    "property float x",
    "property double ring",
    "property uint64 x",
    "format binary_big_endian 1.0",
    "format ascii 1.0",
    "format binary_little_endian 1.0",
    "end_header",
    "element",
];

const DTYPES: &[&str] = &[
    "F32", "F16", "BF16", "F64", "I64", "I32", "U8", "I8", "BOOL", "U64", "F8_E4M3", "F8_E5M2",
    "F4", "X", "",
];

const SHAPES: &[&str] = &[
    "[]",
    "[0]",
    "[1]",
    "[1,1,1,1]",
    "[0,5,1,1]",
    "[18446744073709551615,2]",
    "[4294967296,4294967296]",
    "[1000000,5,1,1]",
    "[1,1,1,1,1,1,1,1]",
    "[-1]",
    "[1.5]",
    "[\"a\"]",
];

const FLOATS: &[f32] = &[
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    f32::MIN,
    f32::MIN_POSITIVE,
    1e-45,
    -0.0,
    0.0,
    1.0,
    -1.0,
    65535.0,
    65536.0,
    0.5,
    1e38,
    4294967296.0,
];

const BYTES: &[u8] = &[
    0, 1, 0x7f, 0x80, 0xff, b'\n', b'\r', b' ', b'-', b'0', b'9', b'e', b'"', b'{',
];

/// One to three random mutations of `seed` (see the module doc). `donors` are other files to splice.
fn mutate(rng: &mut Rng, seed: &[u8], kind: Kind, donors: &[&[u8]]) -> Vec<u8> {
    let mut b = seed.to_vec();
    let rounds = 1 + rng.below(3);
    for _ in 0..rounds {
        // Half of the mutations are the format-aware ones.
        if rng.chance(1, 2) {
            match kind {
                Kind::Records => overwrite_value(rng, &mut b),
                Kind::Pcd => edit_text_header(rng, &mut b, b"DATA", PCD_WORDS, PCD_LINES),
                Kind::Ply => edit_text_header(rng, &mut b, b"end_header", PLY_WORDS, PLY_LINES),
                Kind::Safetensors => edit_safetensors(rng, &mut b),
            }
        } else {
            generic(rng, &mut b, donors);
        }
    }
    b.truncate(MAX_INPUT);
    b
}

/// Byte-level mutations, blind to the format.
fn generic(rng: &mut Rng, b: &mut Vec<u8>, donors: &[&[u8]]) {
    let len = b.len();
    match rng.below(8) {
        0 => {
            for _ in 0..1 + rng.below(8) {
                if len > 0 {
                    let i = rng.below(len);
                    b[i] ^= 1 << rng.below(8);
                }
            }
        }
        1 => {
            for _ in 0..1 + rng.below(4) {
                if len > 0 {
                    let i = rng.below(len);
                    b[i] = if rng.chance(1, 4) {
                        rng.next() as u8
                    } else {
                        *rng.pick(BYTES)
                    };
                }
            }
        }
        2 => {
            // Truncation: anywhere, or one byte off a record boundary.
            let n = if rng.chance(1, 2) {
                rng.below(len + 1)
            } else {
                let row = *rng.pick(&[4usize, 16, 20]);
                (len / row * row).saturating_sub(rng.below(2))
            };
            b.truncate(n);
        }
        3 => {
            // Splice: the head of this file, the tail of another.
            let d = *rng.pick(donors);
            let at = rng.below(len + 1);
            let from = rng.below(d.len() + 1);
            b.truncate(at);
            b.extend_from_slice(&d[from..]);
        }
        4 => {
            // Duplicate a range somewhere else.
            if len > 0 {
                let a = rng.below(len);
                let l = 1 + rng.below((len - a).min(512));
                let copy = b[a..a + l].to_vec();
                let at = rng.below(len + 1);
                b.splice(at..at, copy);
            }
        }
        5 => {
            if len > 0 {
                let a = rng.below(len);
                let l = 1 + rng.below((len - a).min(256));
                b.drain(a..a + l);
            }
        }
        6 => {
            let at = rng.below(len + 1);
            let ins: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
            b.splice(at..at, ins);
        }
        _ => {
            // Append garbage or a copy of the whole file.
            if rng.chance(1, 2) {
                let copy = b.clone();
                b.extend_from_slice(&copy);
            } else {
                b.extend((0..1 + rng.below(64)).map(|_| rng.next() as u8));
            }
        }
    }
}

/// Overwrites an aligned 4-byte value with a special float or integer.
fn overwrite_value(rng: &mut Rng, b: &mut [u8]) {
    if b.len() < 4 {
        return;
    }
    let i = rng.below(b.len() / 4) * 4;
    let v: [u8; 4] = if rng.chance(2, 3) {
        rng.pick(FLOATS).to_le_bytes()
    } else {
        rng.pick(&[0u32, 1, 0xFFFF, 0x1_0000, 0xFFFF_FFFF, 0x8000_0000, 260])
            .to_le_bytes()
    };
    b[i..i + 4].copy_from_slice(&v);
}

/// Edits the text header of a PCD or PLY file (the lines up to and including the one starting with
/// `last`): a number, a word or a whole line replaced, lines deleted, duplicated, swapped or inserted.
fn edit_text_header(
    rng: &mut Rng,
    b: &mut Vec<u8>,
    last: &[u8],
    words: &[&str],
    lines_pool: &[&str],
) {
    // Find the header's end.
    let mut end = None;
    let mut pos = 0;
    while pos < b.len().min(1 << 16) {
        let nl = b[pos..]
            .iter()
            .position(|&c| c == b'\n')
            .map(|i| pos + i + 1)
            .unwrap_or(b.len());
        if b[pos..nl].trim_ascii_start().starts_with(last) {
            end = Some(nl);
            break;
        }
        pos = nl;
    }
    let end = end.unwrap_or_else(|| b.len().min(512));
    let header = String::from_utf8_lossy(&b[..end]).into_owned();
    let body = b[end..].to_vec();
    let crlf = header.contains("\r\n");
    let mut lines: Vec<String> = header.lines().map(str::to_string).collect();
    if lines.is_empty() {
        lines.push(String::new());
    }
    // Prefer the lines that carry counts, sizes and types.
    let keys: &[&str] = if last == b"DATA" {
        &[
            "POINTS", "WIDTH", "HEIGHT", "SIZE", "TYPE", "COUNT", "FIELDS", "DATA",
        ]
    } else {
        &["element", "property", "format"]
    };
    let keyed: Vec<usize> = (0..lines.len())
        .filter(|&i| keys.iter().any(|k| lines[i].starts_with(k)))
        .collect();
    let li = if !keyed.is_empty() && rng.chance(3, 4) {
        *rng.pick(&keyed)
    } else {
        rng.below(lines.len())
    };
    let mut toks: Vec<String> = lines[li].split(' ').map(str::to_string).collect();
    match rng.below(8) {
        0 | 1 => {
            // A number token (or any token after the keyword) becomes an interesting number.
            let nums: Vec<usize> = (1..toks.len())
                .filter(|&i| {
                    toks[i]
                        .bytes()
                        .all(|c| c.is_ascii_digit() || c == b'.' || c == b'-')
                })
                .collect();
            let ti = if nums.is_empty() {
                1 + rng.below(toks.len())
            } else {
                *rng.pick(&nums)
            };
            let v = rng.pick(NUMBERS).to_string();
            if ti < toks.len() {
                toks[ti] = v;
            } else {
                toks.push(v);
            }
            lines[li] = toks.join(" ");
        }
        2 => {
            let ti = rng.below(toks.len());
            toks[ti] = rng.pick(words).to_string();
            lines[li] = toks.join(" ");
        }
        3 => {
            if rng.chance(1, 2) {
                toks.push(rng.pick(words).to_string());
            } else if toks.len() > 1 {
                toks.remove(rng.below(toks.len()));
            }
            lines[li] = toks.join(" ");
        }
        4 => {
            lines.remove(li);
        }
        5 => {
            let l = lines[li].clone();
            lines.insert(rng.below(lines.len() + 1), l);
        }
        6 => {
            let j = rng.below(lines.len());
            lines.swap(li, j);
        }
        _ => {
            let l = rng.pick(lines_pool).to_string();
            if rng.chance(1, 2) {
                lines[li] = l;
            } else {
                lines.insert(rng.below(lines.len() + 1), l);
            }
        }
    }
    let sep = if crlf { "\r\n" } else { "\n" };
    let mut out = lines.join(sep).into_bytes();
    out.extend_from_slice(sep.as_bytes());
    out.extend_from_slice(&body);
    *b = out;
}

/// Edits a safetensors file: its 8-byte header length, or its JSON header (numbers, dtypes, shapes,
/// names, structure) with the length then fixed up, or not.
fn edit_safetensors(rng: &mut Rng, b: &mut Vec<u8>) {
    if b.len() < 8 {
        b.resize(8, 0);
    }
    let n = u64::from_le_bytes(b[..8].try_into().unwrap());
    if rng.chance(1, 4) || n as usize > b.len() - 8 {
        let len = b.len() as u64;
        let r = rng.next();
        let v = *rng.pick(&[
            0,
            1,
            2,
            7,
            n.wrapping_sub(1),
            n.wrapping_add(1),
            n.wrapping_add(8),
            n.wrapping_sub(8),
            len,
            len - 8,
            len - 7,
            1 << 32,
            100_000_001,
            u64::MAX,
            u64::MAX - 7,
            r,
        ]);
        b[..8].copy_from_slice(&v.to_le_bytes());
        return;
    }
    let n = n as usize;
    let mut json = String::from_utf8_lossy(&b[8..8 + n]).into_owned();
    let data = b[8 + n..].to_vec();
    match rng.below(6) {
        0 | 1 => {
            // A number (a shape entry or a data offset).
            let runs = digit_runs(&json);
            if !runs.is_empty() {
                let (s, e) = *rng.pick(&runs);
                let v = rng.pick(NUMBERS);
                json.replace_range(s..e, v);
            }
        }
        2 => {
            // A dtype.
            let hits: Vec<usize> = json
                .match_indices("\"dtype\":\"")
                .map(|(i, _)| i + 9)
                .collect();
            if !hits.is_empty() {
                let s = *rng.pick(&hits);
                let d = *rng.pick(DTYPES);
                if let Some(l) = json[s..].find('"') {
                    json.replace_range(s..s + l, d);
                }
            }
        }
        3 => {
            // A shape.
            let hits: Vec<usize> = json
                .match_indices("\"shape\":")
                .map(|(i, _)| i + 8)
                .collect();
            if !hits.is_empty() {
                let s = *rng.pick(&hits);
                let shape = *rng.pick(SHAPES);
                if let Some(l) = json[s..].find(']') {
                    json.replace_range(s..s + l + 1, shape);
                }
            }
        }
        4 => {
            // A tensor name: a character changed, or a prefix added or dropped.
            let names: Vec<(usize, usize)> = json
                .match_indices("{\"")
                .chain(json.match_indices(",\""))
                .filter_map(|(i, _)| json[i + 2..].find('"').map(|l| (i + 2, i + 2 + l)))
                .collect();
            if !names.is_empty() {
                let (s, e) = *rng.pick(&names);
                match rng.below(4) {
                    0 => json.insert_str(s, "module."),
                    1 => json.insert_str(s, "backend.layer1.9."),
                    2 if e > s => {
                        let i = s + rng.below(e - s);
                        if json.is_char_boundary(i) && json.is_char_boundary(i + 1) {
                            json.replace_range(i..i + 1, "Z");
                        }
                    }
                    _ => json.insert_str(e, "_x"),
                }
            }
        }
        _ => {
            // Structure: a range deleted or duplicated, or metadata added.
            let l = json.len();
            if rng.chance(1, 3) && l > 1 {
                json.insert_str(1, "\"__metadata__\":{\"format\":\"pt\"},");
            } else if l > 0 {
                let a = rng.below(l);
                let e = (a + 1 + rng.below(64)).min(l);
                if json.is_char_boundary(a) && json.is_char_boundary(e) {
                    if rng.chance(1, 2) {
                        json.replace_range(a..e, "");
                    } else {
                        let copy = json[a..e].to_string();
                        json.insert_str(e, &copy);
                    }
                }
            }
        }
    }
    let len = if rng.chance(1, 5) {
        n as u64
    } else {
        json.len() as u64
    };
    let mut out = len.to_le_bytes().to_vec();
    out.extend_from_slice(json.as_bytes());
    out.extend_from_slice(&data);
    *b = out;
}

fn digit_runs(s: &str) -> Vec<(usize, usize)> {
    let b = s.as_bytes();
    let mut v = vec![];
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit() {
            let s0 = i;
            while i < b.len() && b[i].is_ascii_digit() {
                i += 1;
            }
            v.push((s0, i));
        } else {
            i += 1;
        }
    }
    v
}

/// Tensor-level edits of a weight file that stays valid safetensors, so the network build and the
/// BatchNorm folding see consistent files with the wrong contents.
fn mutated_state_dict(rng: &mut Rng) -> Vec<u8> {
    let mut t = if rng.chance(1, 2) {
        tiny_tensors(rng.next())
    } else {
        random_state_dict(&tiny_topology(rng), rng.next())
    };
    for _ in 0..rng.below(3) {
        if t.is_empty() {
            break;
        }
        let i = rng.below(t.len());
        match rng.below(9) {
            0 => {
                t.remove(i);
            }
            1 => {
                let mut x = t[i].clone();
                x.0 = if rng.chance(1, 2) {
                    format!("module.{}", x.0)
                } else {
                    format!("{}.extra", x.0)
                };
                t.push(x);
            }
            2 => {
                // Same values, another shape.
                let n = t[i].2.len();
                t[i].1 = match rng.below(4) {
                    0 => vec![n],
                    1 => vec![1, n, 1, 1],
                    2 => vec![n, 1, 1, 1],
                    _ => vec![1; 1 + rng.below(6)].into_iter().chain([n]).collect(),
                };
            }
            3 => {
                // A value that overflows or misbehaves once folded.
                let j = rng.below(t[i].2.len().max(1));
                if let Some(v) = t[i].2.get_mut(j) {
                    *v = *rng.pick(&[f32::MAX, -f32::MAX, 1e-45, -1.0, 0.0, -1e-5, 1e30]);
                }
            }
            4 => {
                // Rename to a neighbouring layer or block.
                let name = t[i].0.replace(".0.", ".1.").replace("conv1", "conv3");
                t[i].0 = name;
            }
            5 => {
                // Zero-sized tensor.
                t[i].1 = vec![0, 5, 1, 1];
                t[i].2.clear();
            }
            6 => {
                let n = rng.below(t.len());
                t.swap(i, n);
                let (a, b) = (t[i].0.clone(), t[n].0.clone());
                t[i].0 = b;
                t[n].0 = a;
            }
            7 => {
                // A running variance of exactly −eps, or negative.
                if let Some(x) = t.iter_mut().find(|x| x.0.ends_with("running_var")) {
                    x.2[0] = *rng.pick(&[-1e-5, -1.0, 0.0]);
                }
            }
            _ => {
                t[i].0 = format!("{}_", t[i].0);
            }
        }
    }
    let dtype = *rng.pick(&["F32", "F16", "BF16"]);
    encode_safetensors(&t, dtype).unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------------
// The runner
// ---------------------------------------------------------------------------------------------------

fn inputs_per_reader() -> usize {
    std::env::var("FIDNET_MUTATION_INPUTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}

fn base_seed() -> u64 {
    std::env::var("FIDNET_MUTATION_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x5EED_F1D0)
}

/// What a reader does with one input; invariants of an accepted value are checked inside (a failed
/// check panics, which the runner reports like any panic).
type Call = fn(&[u8], &Path) -> fidnet::Result<()>;

struct Reader {
    name: &'static str,
    /// The file name the input is given (messages must contain it).
    file: &'static str,
    kind: Kind,
    seeds: Vec<Seed>,
    call: Call,
    /// Share of inputs (in 1/100) built by [`mutated_state_dict`] instead of a file mutation.
    structural_pct: u64,
}

fn scan_call(format: ScanFormat) -> Call {
    match format {
        ScanFormat::KittiBin => |b, p| check_scan(b, ScanFormat::KittiBin, p),
        ScanFormat::NuScenesBin => |b, p| check_scan(b, ScanFormat::NuScenesBin, p),
        ScanFormat::Pcd => |b, p| check_scan(b, ScanFormat::Pcd, p),
        ScanFormat::Ply => |b, p| check_scan(b, ScanFormat::Ply, p),
    }
}

fn check_scan(bytes: &[u8], format: ScanFormat, path: &Path) -> fidnet::Result<()> {
    let scan = read_scan_bytes(bytes, Some(format), path)?;
    assert!(!scan.points.is_empty(), "accepted a scan without points");
    assert_eq!(scan.source, path);
    if let Some(r) = &scan.ring {
        assert_eq!(
            r.len(),
            scan.points.len(),
            "ring count differs from point count"
        );
    }
    Ok(())
}

fn check_labels(bytes: &[u8], path: &Path) -> fidnet::Result<()> {
    let labels = read_labels_bytes(bytes, path)?;
    assert_eq!(labels.len() * 4, bytes.len());
    Ok(())
}

fn check_weights(bytes: &[u8], path: &Path) -> fidnet::Result<()> {
    let wf = WeightFile::from_bytes(bytes, path)?;
    let m = Model::from_weight_file(&wf)?;
    assert_eq!(m.params.len(), m.net.convs.len());
    for (c, p) in m.net.convs.iter().zip(&m.params) {
        assert_eq!(
            p.weight.len(),
            c.cout * c.cin * c.kernel * c.kernel,
            "{}",
            c.name
        );
        assert_eq!(p.bias.len(), c.cout, "{}", c.name);
    }
    Ok(())
}

thread_local! {
    /// Whether this thread is inside a reader call (its panics are collected, not printed).
    static IN_CALL: Cell<bool> = const { Cell::new(false) };
}

/// Installs, once, a panic hook that stays quiet for panics inside reader calls (they are reported
/// with the input that caused them) and prints every other panic as usual.
fn quiet_panics_in_calls() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CALL.with(Cell::get) {
                default(info);
            }
        }));
    });
}

/// Per-call bounds: time, and bytes held at once as a multiple of the input's size.
const MAX_CALL: Duration = Duration::from_secs(1);
const ALLOC_PER_INPUT_BYTE: usize = 64;
const ALLOC_SLACK: usize = 1 << 20;

fn run(reader: &Reader, salt: u64) {
    let n = inputs_per_reader();
    let mut rng = Rng::new(base_seed() ^ salt);
    // Splice donors: this reader's seeds and every other format's.
    let mut all: Vec<Seed> = [
        seeds_kitti(),
        seeds_nuscenes(),
        seeds_pcd(),
        seeds_ply(),
        seeds_labels(),
        seeds_weights(),
    ]
    .concat();
    all.extend(reader.seeds.iter().cloned());
    let donors: Vec<&[u8]> = all.iter().map(|s| s.1.as_slice()).collect();
    let path = Path::new(reader.file);
    quiet_panics_in_calls();
    let fail_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mutation-failures");
    let mut failures: Vec<String> = vec![];
    let (mut accepted, mut bytes_total) = (0usize, 0usize);
    let (mut slowest, mut most_alloc, mut in_calls) = (Duration::ZERO, 0usize, Duration::ZERO);
    let start = Instant::now();
    for i in 0..n {
        let input = if rng.next() % 100 < reader.structural_pct {
            let mut b = mutated_state_dict(&mut rng);
            if rng.chance(1, 3) {
                b = mutate(&mut rng, &b, reader.kind, &donors);
            }
            b
        } else {
            // Large seeds (the demo weights) are taken for one input in twenty.
            let mut seed = &rng.pick(&reader.seeds).1;
            while seed.len() > 1 << 16 && !rng.chance(1, 20) {
                seed = &rng.pick(&reader.seeds).1;
            }
            mutate(&mut rng, seed, reader.kind, &donors)
        };
        assert!(input.len() <= MAX_INPUT);
        bytes_total += input.len();
        let t = Instant::now();
        let (outcome, held) =
            measured(|| catch_unwind(AssertUnwindSafe(|| (reader.call)(&input, path))));
        let dt = t.elapsed();
        in_calls += dt;
        slowest = slowest.max(dt);
        most_alloc = most_alloc.max(held);
        let mut problem = match outcome {
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                Some(format!("panicked: {msg}"))
            }
            Ok(Err(e)) => {
                let msg = e.to_string();
                (!msg.contains(reader.file))
                    .then(|| format!("error does not name the file: {msg} ({e:?})"))
            }
            Ok(Ok(())) => {
                accepted += 1;
                None
            }
        };
        if problem.is_none() && dt > MAX_CALL {
            problem = Some(format!("took {dt:?}"));
        }
        let alloc_bound = ALLOC_PER_INPUT_BYTE * input.len() + ALLOC_SLACK;
        if problem.is_none() && held > alloc_bound {
            problem = Some(format!(
                "held {held} bytes for a {}-byte input",
                input.len()
            ));
        }
        if let Some(p) = problem {
            if failures.len() < 20 {
                let _ = std::fs::create_dir_all(&fail_dir);
                let dump = fail_dir.join(format!("{}-{i}", reader.file));
                let _ = std::fs::write(&dump, &input);
                failures.push(format!("input {i} ({}): {p}", dump.display()));
            }
        }
    }
    let elapsed = start.elapsed();
    println!(
        "mutation {:<12} {n} inputs ({:.1} MB) in {:.2} s ({:.2} s in the reader): {accepted} accepted, {} refused with an error \
         naming the file; slowest call {:.1} ms, most held {:.1} kB; {} failures",
        reader.name,
        bytes_total as f64 / 1e6,
        elapsed.as_secs_f64(),
        in_calls.as_secs_f64(),
        n - accepted - failures.len(),
        slowest.as_secs_f64() * 1e3,
        most_alloc as f64 / 1e3,
        failures.len()
    );
    assert!(
        failures.is_empty(),
        "{}: {} failures:\n{}",
        reader.name,
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn mutated_kitti_bin() {
    run(
        &Reader {
            name: "kitti .bin",
            file: "mut.bin",
            kind: Kind::Records,
            seeds: seeds_kitti(),
            call: scan_call(ScanFormat::KittiBin),
            structural_pct: 0,
        },
        1,
    );
}

#[test]
fn mutated_nuscenes_bin() {
    run(
        &Reader {
            name: "nuscenes",
            file: "mut.pcd.bin",
            kind: Kind::Records,
            seeds: seeds_nuscenes(),
            call: scan_call(ScanFormat::NuScenesBin),
            structural_pct: 0,
        },
        2,
    );
}

#[test]
fn mutated_pcd() {
    run(
        &Reader {
            name: "pcd",
            file: "mut.pcd",
            kind: Kind::Pcd,
            seeds: seeds_pcd(),
            call: scan_call(ScanFormat::Pcd),
            structural_pct: 0,
        },
        3,
    );
}

#[test]
fn mutated_ply() {
    run(
        &Reader {
            name: "ply",
            file: "mut.ply",
            kind: Kind::Ply,
            seeds: seeds_ply(),
            call: scan_call(ScanFormat::Ply),
            structural_pct: 0,
        },
        4,
    );
}

#[test]
fn mutated_labels() {
    run(
        &Reader {
            name: "label",
            file: "mut.label",
            kind: Kind::Records,
            seeds: seeds_labels(),
            call: check_labels,
            structural_pct: 0,
        },
        5,
    );
}

#[test]
fn mutated_weights() {
    // The demo weights are mutated too, in a small share of the inputs (they are 790 kB).
    let mut seeds = seeds_weights();
    let demo = std::fs::read(repo(DEMO_WEIGHTS)).unwrap();
    seeds.push(("demo_w4.safetensors".into(), demo));
    run(
        &Reader {
            name: "weights",
            file: "mut.safetensors",
            kind: Kind::Safetensors,
            seeds,
            call: check_weights,
            structural_pct: 30,
        },
        6,
    );
}

/// A file declaring (and holding) one point more than the limit is refused from its declared count,
/// before the points are built: the reader allocates a small fraction of the file's size (it used to
/// build every point first, 16 bytes each, then refuse). Ascii and binary PCD, PLY and KITTI `.bin`.
#[test]
fn an_over_limit_scan_is_refused_before_its_points_are_built() {
    let n = fidnet::limits::MAX_SCAN_POINTS + 1;
    let pcd = |data: &str, body: Vec<u8>| {
        let header = format!(
            "VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
             WIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA {data}\n"
        );
        [header.into_bytes(), body].concat()
    };
    let ply = [
        format!("ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n").into_bytes(),
        b"1 2 3\n".repeat(n),
    ]
    .concat();
    let files = [
        ("over.pcd", pcd("ascii", b"1 2 3 4\n".repeat(n))),
        ("over_binary.pcd", pcd("binary", vec![0; 16 * n])),
        ("over.ply", ply),
        ("over.bin", vec![0; 16 * n]),
    ];
    for (name, bytes) in files {
        let (result, allocated) = measured(|| read_scan_bytes(&bytes, None, Path::new(name)));
        match result {
            Err(fidnet::Error::Limit { found, .. }) => assert_eq!(found, n.to_string(), "{name}"),
            other => panic!("{name}: {other:?}"),
        }
        assert!(
            allocated < bytes.len() / 8,
            "{name}: {allocated} bytes allocated refusing a {}-byte file",
            bytes.len()
        );
    }
}
