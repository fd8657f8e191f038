//! LZF decompression (Marc Lehmann's liblzf format, what PCL's `DATA binary_compressed` uses), written
//! here rather than taken from a crate. The candidates: `lzf` (a port of the C code; its
//! `decompress(data, out_len)` reports a bare error kind without the offset or what went wrong) and
//! `lzf-rust` (one 0.1 release). The format is 30 lines to decode; this decoder, without `unsafe` or a
//! dependency, checks every length and back-reference against the *declared* output size (which the
//! caller has already checked against the limits), says where and why a stream is bad
//! ([`LzfError`]), never allocates more than that size and runs in time linear in the output.
//!
//! The stream is a sequence of commands, each starting with a control byte `c`:
//! - `c < 32`: a literal run, the next `c + 1` bytes are copied to the output;
//! - else a back-reference: length `l = c >> 5` (when 7, the next byte is added to it), then one more
//!   byte `b`; `l + 2` bytes are copied from `((c & 31) << 8) + b + 1` bytes back in the output (the
//!   copy may overlap what it writes, as a run).

use std::fmt;

/// The most output bytes one input byte can give: a back-reference of 3 bytes copies at most
/// 7 + 255 + 2 = 264 bytes.
pub const MAX_RATIO: u64 = 88;

/// Why an LZF stream could not be decompressed to the size it was declared to have. Offsets are
/// in the compressed stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LzfError {
    /// The stream ends inside a command (a literal run or a back-reference needs more bytes).
    Truncated {
        /// Where the command starts.
        at: usize,
        /// What the command is ("a literal run of N bytes", "a back-reference").
        what: String,
    },
    /// A back-reference points before the start of the output.
    BeforeStart {
        /// Where the back-reference starts.
        at: usize,
        /// How far back it points.
        distance: usize,
        /// Output bytes written so far.
        written: usize,
    },
    /// A command would write past the declared output size.
    Overrun {
        /// Where the command starts.
        at: usize,
        /// The declared output size.
        expected: usize,
    },
    /// The stream ends before the declared output size is reached.
    Short {
        /// Output bytes written.
        written: usize,
        /// The declared output size.
        expected: usize,
    },
}

impl fmt::Display for LzfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LzfError::Truncated { at, what } => write!(
                f,
                "the LZF data is truncated: {what} at byte {at} runs past its end"
            ),
            LzfError::BeforeStart {
                at,
                distance,
                written,
            } => write!(
                f,
                "the LZF data has a back-reference before the start of the output at byte {at} \
                 ({distance} bytes back, {written} bytes written)"
            ),
            LzfError::Overrun { at, expected } => write!(
                f,
                "the LZF data overruns the declared uncompressed size of {expected} bytes at byte {at}"
            ),
            LzfError::Short { written, expected } => write!(
                f,
                "the LZF data ends after {written} of the {expected} declared uncompressed bytes"
            ),
        }
    }
}

impl std::error::Error for LzfError {}

/// Decompresses `input`, which must decode to exactly `expected` bytes. At most `expected` bytes are
/// allocated (the caller bounds it).
pub fn decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, LzfError> {
    let mut out: Vec<u8> = Vec::with_capacity(expected);
    let mut ip = 0usize;
    while ip < input.len() {
        let at = ip;
        let ctrl = input[ip] as usize;
        ip += 1;
        if ctrl < 32 {
            let n = ctrl + 1;
            let Some(lit) = input.get(ip..ip + n) else {
                return Err(LzfError::Truncated {
                    at,
                    what: format!("a literal run of {n} bytes"),
                });
            };
            if out.len() + n > expected {
                return Err(LzfError::Overrun { at, expected });
            }
            out.extend_from_slice(lit);
            ip += n;
        } else {
            let truncated = || LzfError::Truncated {
                at,
                what: "a back-reference".to_string(),
            };
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(ip).ok_or_else(truncated)? as usize;
                ip += 1;
            }
            let low = *input.get(ip).ok_or_else(truncated)? as usize;
            ip += 1;
            let distance = ((ctrl & 31) << 8) + low + 1;
            let len = len + 2;
            if out.len() + len > expected {
                return Err(LzfError::Overrun { at, expected });
            }
            let Some(start) = out.len().checked_sub(distance) else {
                return Err(LzfError::BeforeStart {
                    at,
                    distance,
                    written: out.len(),
                });
            };
            if distance >= len {
                out.extend_from_within(start..start + len);
            } else {
                // Overlapping: each byte copied may be one this command wrote.
                for k in 0..len {
                    let b = out[start + k];
                    out.push(b);
                }
            }
        }
    }
    if out.len() != expected {
        return Err(LzfError::Short {
            written: out.len(),
            expected,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_streams() {
        // "abc" literal, then 6 bytes from 3 back (an overlapping run: abcabc).
        let s = [2, b'a', b'b', b'c', (4 << 5), 2];
        assert_eq!(decompress(&s, 9).unwrap(), b"abcabcabc");
        // A long back-reference: 1 literal byte then 7+3+2 = 12 copies of it (distance 1).
        assert_eq!(
            decompress(&[0, b'z', 7 << 5, 3, 0], 13).unwrap(),
            [b'z'; 13]
        );
        assert_eq!(decompress(&[], 0).unwrap(), b"");
        assert!(matches!(
            decompress(&[0, b'z', 1 << 5, 1], 4),
            Err(LzfError::BeforeStart { distance: 2, .. })
        ));
        assert!(matches!(
            decompress(&[2, 1, 2], 3),
            Err(LzfError::Truncated { at: 0, .. })
        ));
        assert!(matches!(
            decompress(&[0, 1, 7 << 5], 10),
            Err(LzfError::Truncated { at: 2, .. })
        ));
        assert!(matches!(
            decompress(&[0, 1, 1 << 5, 0], 3),
            Err(LzfError::Overrun { at: 2, .. })
        ));
        assert!(matches!(
            decompress(&[0, 1], 2),
            Err(LzfError::Short {
                written: 1,
                expected: 2
            })
        ));
    }
}
