//! OMG CDR (XCDR1, "plain CDR") as ROS 2 serializes messages: a 4-byte encapsulation header
//! (`00 01 00 00` little-endian, `00 00 00 00` big-endian), then the fields in `.msg` order, each
//! primitive aligned to its size relative to the first byte after the header; strings as a u32
//! length counting a terminating NUL, then the bytes and the NUL; sequences as a u32 count, then
//! the elements.
//!
//! Hand-written rather than serde-based: the four wire structs (Time, Header, PointField,
//! PointCloud2) are small, and reading by hand lets the point data be borrowed from the message
//! (no copy of a multi-megabyte `uint8[]`), every length be checked against the bytes that are
//! there before anything is allocated, and every error say which field was being read.

/// Little-endian CDR encapsulation header (what rmw implementations write on x86 and ARM).
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Big-endian CDR encapsulation header.
pub const ENCAPSULATION_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// A CDR decoding error: what was being read, and at which byte of the body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CdrError {
    /// The field being read.
    pub field: String,
    /// Byte offset in the message (encapsulation header included).
    pub offset: usize,
    /// What is wrong.
    pub msg: String,
}

impl std::fmt::Display for CdrError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "CDR field `{}` at byte {}: {}",
            self.field, self.offset, self.msg
        )
    }
}

/// Reads a CDR message borrowed from a byte slice.
pub struct Reader<'a> {
    buf: &'a [u8],
    /// Position in `buf` (the header is bytes 0..4; alignment is relative to byte 4).
    pos: usize,
    little: bool,
}

impl<'a> Reader<'a> {
    /// Checks the encapsulation header and positions the reader at the body.
    pub fn new(buf: &'a [u8]) -> Result<Reader<'a>, CdrError> {
        let err = |msg: String| CdrError {
            field: "encapsulation header".into(),
            offset: 0,
            msg,
        };
        if buf.len() < 4 {
            return Err(err(format!(
                "message has {} bytes, fewer than the 4-byte header",
                buf.len()
            )));
        }
        let little = match [buf[0], buf[1]] {
            [0, 1] => true,
            [0, 0] => false,
            other => {
                return Err(err(format!(
                    "representation {:02x} {:02x} is not plain CDR (00 00 or 00 01)",
                    other[0], other[1]
                )))
            }
        };
        Ok(Reader {
            buf,
            pos: 4,
            little,
        })
    }

    /// Whether the body is little-endian.
    pub fn little_endian(&self) -> bool {
        self.little
    }

    /// Current byte offset (header included).
    pub fn offset(&self) -> usize {
        self.pos
    }

    fn err(&self, field: &str, msg: impl Into<String>) -> CdrError {
        CdrError {
            field: field.into(),
            offset: self.pos,
            msg: msg.into(),
        }
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - 4;
        self.pos += (n - rel % n) % n;
    }

    fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(e) => {
                let s = &self.buf[self.pos..e];
                self.pos = e;
                Ok(s)
            }
            None => Err(self.err(
                field,
                format!(
                    "needs {n} bytes but the message ends {} bytes later",
                    self.buf.len().saturating_sub(self.pos)
                ),
            )),
        }
    }

    /// A u8.
    pub fn u8(&mut self, field: &str) -> Result<u8, CdrError> {
        Ok(self.take(1, field)?[0])
    }

    /// A bool (0 or 1).
    pub fn bool(&mut self, field: &str) -> Result<bool, CdrError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(self.err(field, format!("bool byte is {v}, not 0 or 1"))),
        }
    }

    /// A u32.
    pub fn u32(&mut self, field: &str) -> Result<u32, CdrError> {
        self.align(4);
        let b: [u8; 4] = self.take(4, field)?.try_into().expect("4 bytes");
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    /// An i32.
    pub fn i32(&mut self, field: &str) -> Result<i32, CdrError> {
        Ok(self.u32(field)? as i32)
    }

    /// A string (NUL-terminated on the wire, UTF-8 required).
    pub fn string(&mut self, field: &str) -> Result<&'a str, CdrError> {
        let n = self.u32(field)? as usize;
        if n == 0 {
            // Some writers send an empty string as length 0.
            return Ok("");
        }
        let at = self.pos;
        let b = self.take(n, field)?;
        if b[n - 1] != 0 {
            self.pos = at;
            return Err(self.err(field, "string lacks its terminating NUL"));
        }
        std::str::from_utf8(&b[..n - 1]).map_err(|_| CdrError {
            field: field.into(),
            offset: at,
            msg: "string is not UTF-8".into(),
        })
    }

    /// A sequence length, checked against the bytes left (each element takes at least
    /// `min_elem_bytes`), so a hostile count cannot ask for a huge allocation.
    pub fn seq_len(&mut self, field: &str, min_elem_bytes: usize) -> Result<usize, CdrError> {
        let n = self.u32(field)? as usize;
        let left = self.buf.len() - self.pos;
        if n.saturating_mul(min_elem_bytes.max(1)) > left {
            return Err(self.err(
                field,
                format!("sequence of {n} elements cannot fit the {left} bytes left in the message"),
            ));
        }
        Ok(n)
    }

    /// A `uint8[]`, borrowed.
    pub fn bytes(&mut self, field: &str) -> Result<&'a [u8], CdrError> {
        let n = self.seq_len(field, 1)?;
        self.take(n, field)
    }
}

/// Writes a little-endian CDR message (header included).
#[derive(Default)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    /// A writer holding the little-endian encapsulation header, with room for `capacity` bytes.
    pub fn new(capacity: usize) -> Writer {
        let mut buf = Vec::with_capacity(capacity + 4);
        buf.extend_from_slice(&ENCAPSULATION_LE);
        Writer { buf }
    }

    fn align(&mut self, n: usize) {
        let rel = self.buf.len() - 4;
        let pad = (n - rel % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// A u8.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A bool.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    /// A u32.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// An i32.
    pub fn i32(&mut self, v: i32) {
        self.u32(v as u32);
    }

    /// A u64.
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// An f64.
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }

    /// A string (length with the NUL, bytes, NUL).
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }

    /// The message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}
