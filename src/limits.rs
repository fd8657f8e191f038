//! Every resource limit fidnet enforces on what a user's file or flag can ask for, in one place, so
//! that the README and `--help` can state them and a hostile input meets a clear error instead of
//! an unbounded allocation, a hang or a silent wrong result.
//!
//! The bounds derive from what the executors can run: a scan's points must fit one GPU storage
//! binding (16 bytes a point within WebGPU's default 128 MiB), and a model's widest activation
//! must fit the CPU reference's memory at 64×2048 (2048 channels × 131,072 pixels × 4 bytes = 1 GiB).

/// Largest scan file read (bytes): PCD ascii at ~60 bytes a point for [`MAX_SCAN_POINTS`].
pub const MAX_SCAN_BYTES: u64 = 256 << 20;
/// Most points in one scan (a 128-beam sensor gives ~260,000 a sweep).
pub const MAX_SCAN_POINTS: usize = 4_000_000;
/// Largest `.label` file read: one u32 per point.
pub const MAX_LABEL_BYTES: u64 = 4 * MAX_SCAN_POINTS as u64;
/// Largest weight file read (the released model is 24 MB in f32).
pub const MAX_WEIGHT_BYTES: u64 = 1 << 30;
/// Largest tune cache read (a line is ~150 bytes; a model has ~50 layer shapes per size).
pub const MAX_TUNE_CACHE_BYTES: u64 = 16 << 20;
/// Largest safetensors JSON header (the format's own limit is 100 MB).
pub const MAX_WEIGHT_HEADER_BYTES: u64 = 100_000_000;
/// Widest feature map of a model, in channels (the released model's widest is 1024, its FID
/// concatenation).
pub const MAX_CHANNELS: usize = 2048;
/// Most convolutions in a model (the released model has 57).
pub const MAX_CONVS: usize = 512;
/// Classes a model must output: fidnet writes SemanticKITTI labels through the 20-class learning map.
pub const MODEL_CLASSES: usize = crate::classes::NUM_CLASSES;
/// Largest |intensity| taken as a measurement; larger or non-finite values are replaced by 0 and
/// counted in a warning (16-bit intensity sensors report at most 65,535).
pub const MAX_ABS_INTENSITY: f32 = 1e6;
/// Image rows and columns accepted for the range image.
pub const MAX_HEIGHT: u32 = 1024;
/// See [`MAX_HEIGHT`].
pub const MAX_WIDTH: u32 = 16384;
/// Most pixels of the range image (e.g. 128×16384, 16 times a 64×2048 frame).
pub const MAX_PIXELS: u64 = 1 << 21;
/// Vertical field-of-view edges must lie in ±[`MAX_FOV_DEG`] degrees.
pub const MAX_FOV_DEG: f32 = 90.0;
/// Largest KNN search window (odd; RangeNet++ uses 5 and its GPU cost grows with its square).
pub const MAX_KNN_SEARCH: usize = 15;
/// Largest remission scale (a file's intensities are multiplied by it).
pub const MAX_REMISSION_SCALE: f32 = 1e6;
/// Longest first-use tuning a GPU command may be given (`--tune-budget`, seconds): an hour.
pub const MAX_TUNE_BUDGET_S: u64 = 3600;
/// Most measured iterations of `fidnet bench`.
pub const MAX_BENCH_ITERS: usize = 100_000;
/// Largest ratio of an MCAP chunk's declared uncompressed size to its compressed size, for chunks
/// that declare more than [`CHUNK_RATIO_FREE_BYTES`]: zstd packs zeros ~30,000:1, so without it a
/// 33 KB chunk could make the reader decompress and walk 512 MiB; LiDAR clouds compress ~2–5:1.
pub const MAX_CHUNK_RATIO: u64 = 1000;
/// Declared uncompressed chunk size below which [`MAX_CHUNK_RATIO`] does not apply.
pub const CHUNK_RATIO_FREE_BYTES: u64 = 64 << 20;
/// Largest MCAP record (a chunk, compressed or not, or a message) read: a 4,000,000-point cloud
/// at 64 bytes a point, with room to spare.
pub const MAX_RECORD_BYTES: usize = 512 << 20;
/// Largest bag read.
pub const MAX_BAG_BYTES: u64 = 1 << 40;
