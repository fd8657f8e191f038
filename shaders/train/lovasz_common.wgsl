// What the Lovász-Softmax kernels share (the authors' `Lovasz_softmax(ignore=0)`, classes present,
// the whole batch at once). Each class is a row of `n` entries, one per pixel of the batch: its
// errors |fg − p_c| are sorted in decreasing order by a stable LSD radix sort (4 bits a pass) on keys
// `~bits(error)` (errors in [0, 1] order as their u32 bits, so the complement orders them
// decreasingly; equal errors keep pixel order, as `train::lovasz`'s stable sort does), pixels labelled
// 0 given the largest key so they sort last and count for nothing. The per-block kernels run one
// 256-wide workgroup per block of a row: workgroup_id.x the block, workgroup_id.y the class.

struct Params {
    // Entries per row (pixels of the batch).
    n: u32,
    // 256-entry blocks per row.
    blocks: u32,
    classes: u32,
    // Pixels per image (H·W).
    plane: u32,
    // The digit this radix pass sorts on: bits shift .. shift + 4 of the key.
    shift: u32,
    // Values per row the scan kernel scans.
    scan_len: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;

// The label whose pixels the loss leaves out (`unlabeled`).
const IGNORED_LABEL: u32 = 0u;
// The key of an ignored pixel: above every error's.
const IGNORED_KEY: u32 = 0xffffffffu;
