//! The sizes an MCAP file declares, checked before any record is decompressed or allocated: every
//! top-level record's length against the bytes the file holds and [`MAX_RECORD_BYTES`], every
//! chunk's `uncompressed_size` and `compressed_size` likewise, and a compressed chunk's declared
//! ratio against [`MAX_CHUNK_RATIO`]. The check reads only record headers
//! (seeking over bodies), so the time to refuse a bag does not depend on what its headers claim:
//! a 33 KB chunk that declares 2 GiB of zeros is refused as fast as one that declares 600 MiB, and
//! one that declares 512 MiB (the record limit) as fast (its ratio is ~32,000:1). What a chunk may
//! still declare is at most 1000 times its size on disk, or 64 MiB.
//! Inside a chunk, the records whose length-prefixed fields the reader allocates from their declared
//! length (Schema, Channel, Metadata) are checked the same way, by streaming the chunk through its
//! decoder once before the reader does (bounded memory: nothing is kept; the extra decompression is
//! small beside segmenting the messages). Message records inside a chunk are checked by the reader
//! itself against the record limit.

use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use crate::error::{Error, Result};
use crate::limits::{CHUNK_RATIO_FREE_BYTES, MAX_CHUNK_RATIO, MAX_RECORD_BYTES};

/// The MCAP magic, at both ends of a file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;
/// A chunk's fixed header: start, end, uncompressed size (u64), CRC (u32), compression length (u32).
const CHUNK_FIXED: u64 = 8 + 8 + 8 + 4 + 4;
/// Longest compression name read (the spec's are "", "zstd" and "lz4").
const MAX_COMPRESSION_NAME: u32 = 64;

/// Checks the declared sizes of the MCAP file at `path` (see the module); `len` is its size.
pub fn check_declared_sizes(path: &Path, len: u64) -> Result<()> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    check_reader(BufReader::with_capacity(1 << 16, f), len, path)
}

/// [`check_declared_sizes`] on any seekable reader of `len` bytes; `path` names it in errors.
pub fn check_reader<R: Read + Seek>(mut r: R, len: u64, path: &Path) -> Result<()> {
    let io = |e: std::io::Error| Error::io(path, e);
    let mut magic = [0u8; 8];
    if len < 8 || r.read_exact(&mut magic).is_err() || &magic != MAGIC {
        // Let the reader give its own message for a file that is not MCAP.
        return Ok(());
    }
    let mut pos = 8u64;
    while pos < len {
        if len - pos < 9 {
            return Err(corrupt(path, pos, "a record header is cut short"));
        }
        let mut head = [0u8; 9];
        r.read_exact(&mut head).map_err(io)?;
        let opcode = head[0];
        let rec_len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        let body = pos + 9;
        if rec_len > len - body {
            return Err(corrupt(
                path,
                pos,
                &format!(
                    "record (opcode 0x{opcode:02x}) declares {rec_len} bytes but only {} remain",
                    len - body
                ),
            ));
        }
        if rec_len > MAX_RECORD_BYTES as u64 {
            return Err(too_large(path, pos, "record length", rec_len));
        }
        let mut read = 0;
        if opcode == OP_CHUNK {
            read = check_chunk(&mut r, rec_len, pos, path)?;
        }
        if let Some(layout) = string_fields(opcode) {
            read = check_fields(&mut r, rec_len, layout, pos, path)?;
        }
        if opcode == OP_FOOTER {
            return Ok(());
        }
        r.seek_relative((rec_len - read) as i64).map_err(io)?;
        pos = body + rec_len;
    }
    Ok(())
}

/// One leading field of a record: fixed bytes, a u32-prefixed string or byte array, a u64-prefixed
/// byte array, a u32-prefixed map of strings, or a u32-prefixed map or array of fixed-size entries.
#[derive(Clone, Copy)]
enum Field {
    Fixed(u8),
    Bytes,
    Bytes64,
    Map,
    FixedMap,
}

/// The leading fields of the records whose length-prefixed fields the reader allocates from their
/// declared length (the MCAP spec's layouts, up to their last such field). A chunk at the top level
/// is checked by [`check_chunk`]; one nested in a chunk by [`NESTED_CHUNK`].
fn string_fields(opcode: u8) -> Option<&'static [Field]> {
    use Field::*;
    match opcode {
        // Header: profile, library.
        0x01 => Some(&[Bytes, Bytes]),
        // Schema: id, name, encoding, data.
        0x03 => Some(&[Fixed(2), Bytes, Bytes, Bytes]),
        // Channel: id, schema id, topic, message encoding, metadata.
        0x04 => Some(&[Fixed(2), Fixed(2), Bytes, Bytes, Map]),
        // Message index: channel id, (time, offset) pairs.
        0x07 => Some(&[Fixed(2), FixedMap]),
        // Chunk index: times, chunk offset and length, index offsets, index length, compression.
        0x08 => Some(&[Fixed(32), FixedMap, Fixed(8), Bytes]),
        // Attachment: times, name, media type, data.
        0x09 => Some(&[Fixed(16), Bytes, Bytes, Bytes64]),
        // Attachment index: offset, length, times, data size, name, media type.
        0x0A => Some(&[Fixed(40), Bytes, Bytes]),
        // Statistics: counts and times, per-channel message counts.
        0x0B => Some(&[Fixed(42), FixedMap]),
        // Metadata: name, metadata.
        0x0C => Some(&[Bytes, Map]),
        // Metadata index: offset, length, name.
        0x0D => Some(&[Fixed(16), Bytes]),
        _ => None,
    }
}

/// A chunk record inside a chunk: times, uncompressed size and CRC, compression.
const NESTED_CHUNK: &[Field] = &[Field::Fixed(28), Field::Bytes];

/// Reads a u32 length that must fit in the `left` bytes after it; returns it.
fn fitting_len<R: Read>(r: &mut R, left: u64, pos: u64, path: &Path) -> Result<u64> {
    if left < 4 {
        return Err(corrupt(path, pos, "a length is cut short"));
    }
    let mut len = [0u8; 4];
    r.read_exact(&mut len).map_err(|e| Error::io(path, e))?;
    let len = u32::from_le_bytes(len) as u64;
    if len > left - 4 {
        return Err(corrupt(
            path,
            pos,
            &format!(
                "a field declares {len} bytes but its record has {} left",
                left - 4
            ),
        ));
    }
    Ok(len)
}

/// Skips `n` bytes by reading them (the chunk decoders cannot seek).
fn skip<R: Read>(r: &mut R, n: u64, path: &Path) -> Result<()> {
    let copied =
        std::io::copy(&mut r.take(n), &mut std::io::sink()).map_err(|e| Error::io(path, e))?;
    if copied < n {
        return Err(Error::io(path, std::io::ErrorKind::UnexpectedEof.into()));
    }
    Ok(())
}

/// Checks that every length-prefixed field of a record (see [`string_fields`]) fits in the record,
/// and every string of a map in the map: the reader would otherwise allocate what a field declares
/// (up to 4 GiB) before finding the record too short. Returns the bytes of its body read.
fn check_fields<R: Read>(
    r: &mut R,
    rec_len: u64,
    layout: &[Field],
    pos: u64,
    path: &Path,
) -> Result<u64> {
    let mut read = 0u64;
    for field in layout {
        match field {
            Field::Fixed(n) => {
                if *n as u64 > rec_len - read {
                    return Err(corrupt(path, pos, "a record is shorter than its fields"));
                }
                skip(r, *n as u64, path)?;
                read += *n as u64;
            }
            Field::Bytes => {
                let len = fitting_len(r, rec_len - read, pos, path)?;
                skip(r, len, path)?;
                read += 4 + len;
            }
            Field::Bytes64 => {
                if rec_len - read < 8 {
                    return Err(corrupt(path, pos, "a length is cut short"));
                }
                let mut len = [0u8; 8];
                r.read_exact(&mut len).map_err(|e| Error::io(path, e))?;
                let len = u64::from_le_bytes(len);
                if len > rec_len - read - 8 {
                    return Err(corrupt(
                        path,
                        pos,
                        &format!(
                            "a field declares {len} bytes but its record has {} left",
                            rec_len - read - 8
                        ),
                    ));
                }
                skip(r, len, path)?;
                read += 8 + len;
            }
            Field::FixedMap => {
                let len = fitting_len(r, rec_len - read, pos, path)?;
                skip(r, len, path)?;
                read += 4 + len;
            }
            Field::Map => {
                let map_len = fitting_len(r, rec_len - read, pos, path)?;
                read += 4;
                let mut in_map = 0u64;
                while in_map < map_len {
                    let len = fitting_len(r, map_len - in_map, pos, path)?;
                    skip(r, len, path)?;
                    in_map += 4 + len;
                }
                read += map_len;
            }
        }
    }
    Ok(read)
}

/// Streams a chunk's `uncompressed` bytes of records from `inner` and checks the fields of each
/// record that [`string_fields`] names (see the module).
fn check_chunk_records<R: Read>(
    inner: &mut R,
    uncompressed: u64,
    pos: u64,
    path: &Path,
) -> Result<()> {
    let mut left = uncompressed;
    while left > 0 {
        if left < 9 {
            return Err(corrupt(
                path,
                pos,
                &format!("a record header inside the chunk is cut short ({left} of {uncompressed} bytes left)"),
            ));
        }
        let mut head = [0u8; 9];
        inner
            .read_exact(&mut head)
            .map_err(|e| corrupt(path, pos, &format!("chunk data: {e}")))?;
        let rec_len = u64::from_le_bytes(head[1..].try_into().expect("8 bytes"));
        left -= 9;
        if rec_len > left {
            return Err(corrupt(
                path,
                pos,
                &format!("a record inside the chunk declares {rec_len} bytes but the chunk has {left} left"),
            ));
        }
        let layout = match head[0] {
            OP_CHUNK => Some(NESTED_CHUNK),
            op => string_fields(op),
        };
        let read = match layout {
            Some(layout) => check_fields(inner, rec_len, layout, pos, path)?,
            None => 0,
        };
        skip(inner, rec_len - read, path)?;
        left -= rec_len;
    }
    Ok(())
}

/// Checks one chunk's declared sizes; returns the bytes of its body read.
fn check_chunk<R: Read + Seek>(r: &mut R, rec_len: u64, pos: u64, path: &Path) -> Result<u64> {
    if rec_len < CHUNK_FIXED + 8 {
        return Err(corrupt(
            path,
            pos,
            "chunk record shorter than a chunk header",
        ));
    }
    let mut fixed = [0u8; CHUNK_FIXED as usize];
    r.read_exact(&mut fixed).map_err(|e| Error::io(path, e))?;
    let uncompressed = u64::from_le_bytes(fixed[16..24].try_into().expect("8 bytes"));
    let name_len = u32::from_le_bytes(fixed[28..32].try_into().expect("4 bytes"));
    if name_len > MAX_COMPRESSION_NAME || CHUNK_FIXED + name_len as u64 + 8 > rec_len {
        return Err(corrupt(
            path,
            pos,
            &format!("chunk declares a {name_len}-byte compression name"),
        ));
    }
    let mut rest = vec![0u8; name_len as usize + 8];
    r.read_exact(&mut rest).map_err(|e| Error::io(path, e))?;
    let compressed = u64::from_le_bytes(rest[name_len as usize..].try_into().expect("8 bytes"));
    let header = CHUNK_FIXED + name_len as u64 + 8;
    if compressed > rec_len - header {
        return Err(corrupt(
            path,
            pos,
            &format!(
                "chunk declares {compressed} compressed bytes but holds {}",
                rec_len - header
            ),
        ));
    }
    if uncompressed > MAX_RECORD_BYTES as u64 {
        return Err(too_large(
            path,
            pos,
            "chunk's uncompressed size",
            uncompressed,
        ));
    }
    let ratio = uncompressed / compressed.max(1);
    if uncompressed > CHUNK_RATIO_FREE_BYTES && ratio > MAX_CHUNK_RATIO && name_len > 0 {
        return Err(Error::Limit {
            what: format!(
                "{}: at byte {pos}: the chunk's compression ratio declared ({uncompressed} bytes \
                 from {compressed})",
                path.display()
            ),
            limit: format!("{MAX_CHUNK_RATIO}:1 for chunks over {CHUNK_RATIO_FREE_BYTES} bytes"),
            found: format!("{ratio}:1"),
        });
    }
    let io = |e: std::io::Error| Error::io(path, e);
    let data_start = r.stream_position().map_err(io)?;
    {
        let data = (&mut *r).take(compressed);
        let mut inner: Box<dyn Read + '_> = match &rest[..name_len as usize] {
            b"" => Box::new(data),
            b"zstd" => Box::new(zstd::stream::read::Decoder::new(data).map_err(io)?),
            b"lz4" => Box::new(lz4::Decoder::new(data).map_err(io)?),
            // The reader names a compression it does not know.
            _ => return Ok(header),
        };
        // Uncompressed records are parsed as stored, whatever the chunk declares.
        let records = if name_len == 0 {
            compressed
        } else {
            uncompressed
        };
        check_chunk_records(&mut inner, records, pos, path)?;
    }
    r.seek(SeekFrom::Start(data_start)).map_err(io)?;
    Ok(header)
}

/// An MCAP file with one zstd chunk that honestly declares and holds `uncompressed` bytes of zeros
/// (zstd RLE blocks: ~32 KB a GiB) and nothing else: the hostile case that a reader without a check
/// of the declared size spends seconds decompressing. For tests, fuzzing and measurements.
pub fn zeros_chunk_bag(uncompressed: u64) -> Vec<u8> {
    const BLOCK: u64 = 128 << 10;
    let mut frame = 0xFD2F_B528u32.to_le_bytes().to_vec();
    // Frame header: 8-byte content size, a window of 128 KiB (2^(10 + 7)), no checksum, no
    // dictionary (a single-segment frame would need a window of the whole size, which decoders
    // refuse above 128 MiB on their own).
    frame.extend([0xC0, 7 << 3]);
    frame.extend(uncompressed.to_le_bytes());
    let mut left = uncompressed;
    loop {
        let n = left.min(BLOCK);
        left -= n;
        let last = u32::from(left == 0);
        // Block header: last flag, type 1 (RLE), size; then the byte repeated.
        let h = last | (1 << 1) | ((n as u32) << 3);
        frame.extend(&h.to_le_bytes()[..3]);
        frame.push(0);
        if left == 0 {
            break;
        }
    }
    let mut chunk = vec![];
    chunk.extend(0u64.to_le_bytes()); // message start time
    chunk.extend(0u64.to_le_bytes()); // message end time
    chunk.extend(uncompressed.to_le_bytes());
    chunk.extend(0u32.to_le_bytes()); // CRC (0: none)
    chunk.extend(4u32.to_le_bytes());
    chunk.extend(b"zstd");
    chunk.extend((frame.len() as u64).to_le_bytes());
    chunk.extend(frame);
    let mut f = MAGIC.to_vec();
    let mut record = |op: u8, body: &[u8]| {
        f.push(op);
        f.extend((body.len() as u64).to_le_bytes());
        f.extend(body);
    };
    let mut header = vec![];
    for s in ["ros2", "fidnet"] {
        header.extend((s.len() as u32).to_le_bytes());
        header.extend(s.as_bytes());
    }
    record(0x01, &header);
    record(OP_CHUNK, &chunk);
    record(0x0F, &0u32.to_le_bytes()); // data end
    record(OP_FOOTER, &[0u8; 20]);
    f.extend(MAGIC);
    f
}

fn corrupt(path: &Path, pos: u64, what: &str) -> Error {
    Error::Bag {
        path: path.to_path_buf(),
        msg: format!("truncated or corrupt bag: at byte {pos}: {what}"),
    }
}

fn too_large(path: &Path, pos: u64, what: &str, found: u64) -> Error {
    Error::Limit {
        what: format!("{}: at byte {pos}: the {what} declared", path.display()),
        limit: format!("{MAX_RECORD_BYTES} bytes"),
        found: format!("{found} bytes"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    /// A file with one chunk declaring `uncompressed` bytes and holding `data` (uncompressed).
    fn one_chunk(uncompressed: u64, data: &[u8]) -> Vec<u8> {
        let mut chunk = vec![];
        chunk.extend(0u64.to_le_bytes());
        chunk.extend(0u64.to_le_bytes());
        chunk.extend(uncompressed.to_le_bytes());
        chunk.extend(0u32.to_le_bytes());
        chunk.extend(0u32.to_le_bytes()); // compression ""
        chunk.extend((data.len() as u64).to_le_bytes());
        chunk.extend(data);
        let mut f = MAGIC.to_vec();
        f.push(OP_CHUNK);
        f.extend((chunk.len() as u64).to_le_bytes());
        f.extend(chunk);
        f.push(OP_FOOTER);
        f.extend(20u64.to_le_bytes());
        f.extend([0u8; 20]);
        f.extend(MAGIC);
        f
    }

    fn check(bytes: &[u8]) -> Result<()> {
        check_reader(Cursor::new(bytes), bytes.len() as u64, Path::new("t.mcap"))
    }

    /// A record: opcode, u64 length, body.
    fn record(op: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![op];
        r.extend((body.len() as u64).to_le_bytes());
        r.extend(body);
        r
    }

    /// A Channel record (id 1, schema 0) with `topic`, encoding "cdr" and a metadata map holding
    /// one key/value whose value's length field says `value_len` (the bytes hold `value`).
    fn channel(topic: &str, value_len: u32, value: &[u8]) -> Vec<u8> {
        let string = |s: &[u8], len: u32| [len.to_le_bytes().as_slice(), s].concat();
        let entry = [string(b"k", 1), string(value, value_len)].concat();
        let body = [
            1u16.to_le_bytes().to_vec(),
            0u16.to_le_bytes().to_vec(),
            string(topic.as_bytes(), topic.len() as u32),
            string(b"cdr", 3),
            string(&entry, entry.len() as u32),
        ]
        .concat();
        record(0x04, &body)
    }

    /// A chunk (no compression) holding `records`, declaring their true size.
    fn chunk_of(records: &[u8]) -> Vec<u8> {
        one_chunk(records.len() as u64, records)
    }

    #[test]
    fn honest_sizes_pass() {
        check(&chunk_of(&channel("/points", 2, b"ab"))).unwrap();
        check(&chunk_of(&[])).unwrap();
    }

    #[test]
    fn strings_inside_a_chunk_are_checked() {
        // The map's value declares 1.6 GB inside a 40-byte record: refused before the reader
        // would allocate it.
        let e = check(&chunk_of(&channel("/points", 1_600_000_000, b"ab")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("declares 1600000000 bytes"), "{e}");
        // A record inside the chunk longer than the chunk.
        let mut r = channel("/p", 2, b"ab");
        r[1..9].copy_from_slice(&1000u64.to_le_bytes());
        let e = check(&chunk_of(&r)).unwrap_err().to_string();
        assert!(e.contains("declares 1000 bytes but the chunk has"), "{e}");
    }

    /// A file with one zstd chunk holding `records`.
    fn zstd_chunk(records: &[u8]) -> Vec<u8> {
        let frame = zstd::bulk::compress(records, 3).unwrap();
        let mut chunk = vec![];
        chunk.extend(0u64.to_le_bytes());
        chunk.extend(0u64.to_le_bytes());
        chunk.extend((records.len() as u64).to_le_bytes());
        chunk.extend(0u32.to_le_bytes());
        chunk.extend(4u32.to_le_bytes());
        chunk.extend(b"zstd");
        chunk.extend((frame.len() as u64).to_le_bytes());
        chunk.extend(&frame);
        [
            MAGIC.to_vec(),
            record(OP_CHUNK, &chunk),
            record(OP_FOOTER, &[0u8; 20]),
            MAGIC.to_vec(),
        ]
        .concat()
    }

    #[test]
    fn strings_inside_a_zstd_chunk_are_checked() {
        let e = check(&zstd_chunk(&channel("/points", 3_000_000_000, b"ab")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("declares 3000000000 bytes"), "{e}");
        check(&zstd_chunk(&channel("/points", 2, b"ab"))).unwrap();
    }

    #[test]
    fn a_huge_declared_chunk_is_refused() {
        let e = check(&one_chunk(1 << 31, &channel("/p", 2, b"ab")))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("uncompressed size declared: 2147483648 bytes exceeds"),
            "{e}"
        );
        let e = check(&one_chunk(u64::MAX, b"")).unwrap_err().to_string();
        assert!(e.contains("18446744073709551615 bytes"), "{e}");
        // One byte over the limit is refused, the limit itself is not.
        assert!(check(&one_chunk(MAX_RECORD_BYTES as u64 + 1, b"")).is_err());
        check(&one_chunk(MAX_RECORD_BYTES as u64, b"")).unwrap();
    }

    #[test]
    fn the_zeros_bag_is_valid_mcap_and_refused_when_too_large() {
        // 1.1 MiB of zeros (a whole number of 9-byte empty records): valid zstd, read to the end
        // without an error and without a message.
        let small = zeros_chunk_bag(9 << 17);
        check(&small).unwrap();
        let opts = mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(MAX_RECORD_BYTES)
            .with_validate_chunk_crcs(true);
        let reader = mcap::io::MessageReader::new_with_options(Cursor::new(&small), opts);
        let messages: Vec<_> = reader.collect::<std::result::Result<_, _>>().unwrap();
        assert!(messages.is_empty());
        // 1 GiB: ~32 KB on disk, refused from the header.
        let big = zeros_chunk_bag(1 << 30);
        assert!(big.len() < 40_000, "{}", big.len());
        let e = check(&big).unwrap_err().to_string();
        assert!(e.contains("1073741824 bytes exceeds the limit"), "{e}");
        // 512 MiB (the record limit) in ~16 KB: refused by its ratio (4 bytes a 128 KiB block).
        let e = check(&zeros_chunk_bag(512 << 20)).unwrap_err().to_string();
        assert!(
            e.contains("compression ratio") && e.contains("exceeds the limit of 1000:1"),
            "{e}"
        );
        // Just under 64 MiB (whole 9-byte records) is under the ratio's floor.
        check(&zeros_chunk_bag((64 << 20) / 9 * 9)).unwrap();
    }

    #[test]
    fn lengths_past_the_end_are_refused() {
        let mut f = one_chunk(3, b"abc");
        f.truncate(f.len() - 30);
        let e = check(&f).unwrap_err().to_string();
        assert!(e.contains("truncated or corrupt bag"), "{e}");
        // A compressed size larger than the chunk record.
        let mut f = one_chunk(3, b"abc");
        let at = 8 + 9 + 32;
        f[at..at + 8].copy_from_slice(&100u64.to_le_bytes());
        let e = check(&f).unwrap_err().to_string();
        assert!(
            e.contains("declares 100 compressed bytes but holds 3"),
            "{e}"
        );
    }
}
