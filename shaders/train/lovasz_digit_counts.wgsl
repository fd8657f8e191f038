//! import train/lovasz_common.wgsl
//! import train/lovasz_digits.wgsl
// One radix pass's counts: how many keys of each block of a row have each digit, stored digit-major
// (`[class][digit][block]`) so that one scan of the row gives every entry's first destination.
// CPU twin: `train::lovasz` (its sort).

@group(0) @binding(1) var<storage, read> keys: array<u32>;
@group(0) @binding(2) var<storage, read_write> counts: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let block = wid.x;
    let c = wid.y;
    let i = block * 256u + lid;
    var digit = DIGITS;
    if i < P.n {
        digit = (keys[c * P.n + i] >> P.shift) & (DIGITS - 1u);
    }
    scan_digits(lid, digit);
    if lid < DIGITS {
        counts[(c * DIGITS + lid) * P.blocks + block] = counter_of(digit_scan[255], lid);
    }
}
