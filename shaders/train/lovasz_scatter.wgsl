//! import train/lovasz_common.wgsl
//! import train/lovasz_digits.wgsl
// One radix pass's moves: each entry to its digit's first destination for the block (the scanned
// counts) plus the entries of the block before it with the same digit, so the pass is stable.
// CPU twin: `train::lovasz` (its sort).

@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> pixels_in: array<u32>;
@group(0) @binding(3) var<storage, read> offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> pixels_out: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = wid.x;
    let c = wid.y;
    let i = block * 256u + lid;
    let inside = i < P.n;
    var key = 0u;
    var digit = DIGITS;
    if inside {
        key = keys_in[c * P.n + i];
        digit = (key >> P.shift) & (DIGITS - 1u);
    }
    scan_digits(lid, digit);
    if inside {
        let before = counter_of(digit_scan[lid], digit) - 1u;
        let to = c * P.n + offsets[(c * DIGITS + digit) * P.blocks + block] + before;
        keys_out[to] = key;
        pixels_out[to] = pixels_in[c * P.n + i];
    }
}
