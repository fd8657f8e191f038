// A 256-wide workgroup's stable ranking of one 4-bit digit per invocation: 16 counters of 16 bits
// (a block holds at most 256 of a digit) packed in 8 words and scanned together (Hillis–Steele), so
// each invocation learns how many invocations at or before it hold each digit. Call it from uniform
// control flow; `digit` 16 or more counts nothing.

var<workgroup> digit_scan: array<array<u32, 8>, 256>;

// Word and bit offset of digit d's counter.
fn counter_of(scan: array<u32, 8>, d: u32) -> u32 {
    return (scan[d >> 1u] >> (16u * (d & 1u))) & 0xffffu;
}

// After the call, `digit_scan[i]` holds the counts of each digit over invocations 0 ..= i.
fn scan_digits(lid: u32, digit: u32) {
    var own: array<u32, 8>;
    for (var w = 0u; w < 8u; w++) {
        own[w] = 0u;
    }
    if digit < 16u {
        own[digit >> 1u] = 1u << (16u * (digit & 1u));
    }
    workgroupBarrier();
    digit_scan[lid] = own;
    for (var step = 1u; step < 256u; step <<= 1u) {
        workgroupBarrier();
        var add: array<u32, 8>;
        for (var w = 0u; w < 8u; w++) {
            add[w] = 0u;
        }
        if lid >= step {
            add = digit_scan[lid - step];
        }
        workgroupBarrier();
        for (var w = 0u; w < 8u; w++) {
            digit_scan[lid][w] += add[w];
        }
    }
    workgroupBarrier();
}
