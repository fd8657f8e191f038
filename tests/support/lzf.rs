//! A plain greedy LZF compressor (liblzf's format), independent of the reader's decoder: the tests'
//! and the read-time example's writer of `DATA binary_compressed` files.

/// LZF compression as liblzf's format: greedy matches of 3..=264 bytes up to 8192 back through a
/// hash of the next 3 bytes, else literal runs of up to 32 bytes (`literal_only`: runs only).
pub fn lzf_compress(data: &[u8], literal_only: bool) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 32 + 1);
    let mut lit: Vec<u8> = Vec::new();
    let flush = |out: &mut Vec<u8>, lit: &mut Vec<u8>| {
        for c in lit.chunks(32) {
            out.push(c.len() as u8 - 1);
            out.extend_from_slice(c);
        }
        lit.clear();
    };
    let mut table = vec![usize::MAX; 1 << 16];
    let mut i = 0;
    while i < data.len() {
        if !literal_only && i + 3 <= data.len() {
            let h = ((data[i] as usize) << 8 ^ (data[i + 1] as usize) << 4 ^ data[i + 2] as usize)
                .wrapping_mul(2654435761)
                >> 16
                & 0xffff;
            let j = table[h];
            table[h] = i;
            if j != usize::MAX && i - j <= 8192 && data[j..j + 3] == data[i..i + 3] {
                let most = 264.min(data.len() - i);
                let mut len = 3;
                while len < most && data[j + len] == data[i + len] {
                    len += 1;
                }
                flush(&mut out, &mut lit);
                let (d, l) = (i - j - 1, len - 2);
                if l < 7 {
                    out.push((l << 5 | d >> 8) as u8);
                } else {
                    out.push((7 << 5 | d >> 8) as u8);
                    out.push((l - 7) as u8);
                }
                out.push((d & 0xff) as u8);
                i += len;
                continue;
            }
        }
        lit.push(data[i]);
        i += 1;
    }
    flush(&mut out, &mut lit);
    out
}
