//! Point Cloud Library `.pcd` files, `DATA ascii`, `DATA binary` (little-endian) and `DATA
//! binary_compressed` (LZF, fields stored one after another without the padding fields `_`, as PCL
//! writes and reads them; see [`decompress`]).
//!
//! Header keywords: VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS, DATA. VIEWPOINT
//! is ignored (PCL also leaves the points in the sensor frame and keeps the viewpoint aside).

use std::path::Path;

use super::{lzf, next_line, FieldDecl, Layout, Scalar, Scan};
use crate::error::{Error, Result};
use crate::limits;

/// Names accepted for the intensity field, in order of preference.
const INTENSITY_NAMES: [&str; 4] = ["intensity", "i", "remission", "reflectance"];

/// Parses a whole `.pcd` file.
pub(crate) fn parse(bytes: &[u8], path: &Path) -> Result<Scan> {
    let err = |msg: String| Error::format(path, msg);
    let mut fields: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut types: Option<Vec<String>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let mut data = None;
    let mut pos = 0;
    while let Some((line, next)) = next_line(bytes, pos) {
        pos = next;
        // Lossy: a stray byte in a comment should not matter, and a binary file simply finds no DATA.
        let text = String::from_utf8_lossy(line);
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut words = text.split_ascii_whitespace();
        let key = words.next().unwrap_or("").to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        let numbers = |what: &str| -> Result<Vec<usize>> {
            rest.iter()
                .map(|w| {
                    w.parse::<usize>()
                        .map_err(|_| err(format!("{what} value '{w}' is not a whole number")))
                })
                .collect()
        };
        let one = |what: &str| -> Result<usize> {
            match numbers(what)?.as_slice() {
                [n] => Ok(*n),
                _ => Err(err(format!("{what} must have one value, found '{text}'"))),
            }
        };
        match key.as_str() {
            "FIELDS" => fields = Some(rest.iter().map(|s| s.to_string()).collect()),
            "SIZE" => sizes = Some(numbers("SIZE")?),
            "TYPE" => types = Some(rest.iter().map(|s| s.to_string()).collect()),
            "COUNT" => counts = Some(numbers("COUNT")?),
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "POINTS" => points = Some(one("POINTS")?),
            "DATA" => {
                data = Some(
                    rest.first()
                        .map(|s| s.to_ascii_lowercase())
                        .unwrap_or_default(),
                );
                break;
            }
            // VERSION, VIEWPOINT and anything else carry nothing fidnet needs.
            _ => {}
        }
    }
    let Some(data) = data else {
        return Err(err(
            "no DATA line found; this is not a PCD file (or its header is damaged)".into(),
        ));
    };
    let fields = fields.ok_or_else(|| err("the header has no FIELDS line".into()))?;
    if fields.is_empty() {
        return Err(err("FIELDS names no fields".into()));
    }
    let sizes = sizes.ok_or_else(|| err("the header has no SIZE line".into()))?;
    let types = types.ok_or_else(|| err("the header has no TYPE line".into()))?;
    // COUNT is optional (PCD 0.6 and older) and defaults to 1 per field.
    let counts = counts.unwrap_or_else(|| vec![1; fields.len()]);
    let list = fields.join(" ");
    for (what, n) in [
        ("SIZE", sizes.len()),
        ("TYPE", types.len()),
        ("COUNT", counts.len()),
    ] {
        if n != fields.len() {
            return Err(err(format!(
                "{what} has {n} values but FIELDS names {} fields ({list})",
                fields.len()
            )));
        }
    }
    let mut decls = Vec::with_capacity(fields.len());
    for (((name, &size), ty), &count) in fields.iter().zip(&sizes).zip(&types).zip(&counts) {
        let scalar = match (ty.as_str(), size) {
            ("F", 4) => Scalar::F32,
            ("F", 8) => Scalar::F64,
            ("U", 1) => Scalar::U8,
            ("U", 2) => Scalar::U16,
            ("U", 4) => Scalar::U32,
            ("U", 8) => Scalar::U64,
            ("I", 1) => Scalar::I8,
            ("I", 2) => Scalar::I16,
            ("I", 4) => Scalar::I32,
            ("I", 8) => Scalar::I64,
            ("F" | "U" | "I", _) => {
                return Err(err(format!(
                    "field '{name}' has TYPE {ty} with SIZE {size}; F needs SIZE 4 or 8, U and I \
                     need 1, 2, 4 or 8"
                )))
            }
            _ => {
                return Err(err(format!(
                    "field '{name}' has TYPE '{ty}'; TYPE must be F, U or I"
                )))
            }
        };
        if count == 0 {
            return Err(err(format!("field '{name}' has COUNT 0")));
        }
        decls.push(FieldDecl {
            name: name.clone(),
            ty: scalar,
            count,
        });
    }
    let layout = Layout::new(&decls, &INTENSITY_NAMES, "field", "PCD header", path)?;

    let from_size = match (width, height) {
        (Some(w), h) => Some(
            w.checked_mul(h.unwrap_or(1))
                .ok_or_else(|| err("WIDTH × HEIGHT overflows".into()))?,
        ),
        (None, _) => None,
    };
    let count = match (points, from_size) {
        (Some(p), Some(wh)) if p != wh => {
            return Err(err(format!(
                "POINTS {p} differs from WIDTH × HEIGHT = {wh}"
            )))
        }
        (Some(p), _) => p,
        (None, Some(wh)) => wh,
        (None, None) => return Err(err("the header has neither POINTS nor WIDTH".into())),
    };

    let body = bytes.get(pos..).unwrap_or(&[]);
    match data.as_str() {
        "ascii" => layout.decode_ascii(body, count, false, path),
        "binary" => layout.decode_binary(body, count, path),
        "binary_compressed" => {
            // Padding fields ('_') are not stored in the compressed data: PCL's writer and reader
            // (pcd_io.cpp) both skip them, so the blocks are those of the other fields, in order.
            let stored: Vec<FieldDecl> = decls.iter().filter(|f| f.name != "_").cloned().collect();
            let stored = Layout::new(&stored, &INTENSITY_NAMES, "field", "PCD header", path)?;
            let data = decompress(body, count, stored.row_bytes(), path)?;
            stored.decode_planar(&data, count, path)
        }
        other => Err(err(format!(
            "DATA '{other}' is not a known PCD encoding (ascii, binary, binary_compressed)"
        ))),
    }
}

/// The data of a `DATA binary_compressed` file, decompressed: after the DATA line, the compressed and
/// the uncompressed size (u32 little-endian each), then that many LZF bytes. Everything the header
/// declares is checked before anything is allocated: the point count against
/// [`limits::MAX_SCAN_POINTS`], the uncompressed size against `count × row_bytes` and
/// [`limits::MAX_SCAN_BYTES`] (`row_bytes` is a record without its padding fields), the compressed size
/// against the bytes that follow and against LZF's largest ratio.
fn decompress(body: &[u8], count: usize, row_bytes: usize, path: &Path) -> Result<Vec<u8>> {
    let err = |msg: String| Error::format(path, format!("DATA binary_compressed: {msg}"));
    let size = |at: usize| u32::from_le_bytes([body[at], body[at + 1], body[at + 2], body[at + 3]]);
    if body.len() < 8 {
        return Err(err(format!(
            "the data is truncated: it must start with the compressed and uncompressed sizes (8 \
             bytes), but only {} bytes follow the header",
            body.len()
        )));
    }
    let (compressed, uncompressed) = (size(0) as usize, size(4) as usize);
    super::check_point_count(count, path)?;
    let expected = count.checked_mul(row_bytes).filter(|&e| e == uncompressed);
    let Some(expected) = expected else {
        return Err(err(format!(
            "the header declares {uncompressed} uncompressed bytes, but {count} points × \
             {row_bytes} bytes per point are {}",
            count
                .checked_mul(row_bytes)
                .map_or_else(|| "more".to_string(), |e| e.to_string())
        )));
    };
    if expected as u64 > limits::MAX_SCAN_BYTES {
        return Err(Error::Limit {
            what: format!("{}: uncompressed PCD data", path.display()),
            limit: format!("{} bytes", limits::MAX_SCAN_BYTES),
            found: format!("{expected} bytes"),
        });
    }
    let available = body.len() - 8;
    if compressed > available {
        return Err(err(format!(
            "the data is truncated: the header declares {compressed} compressed bytes, but only \
             {available} bytes follow the sizes"
        )));
    }
    if expected as u64 > compressed as u64 * lzf::MAX_RATIO {
        return Err(err(format!(
            "{compressed} compressed bytes cannot hold the {expected} uncompressed bytes declared \
             (LZF expands at most {}-fold)",
            lzf::MAX_RATIO
        )));
    }
    lzf::decompress(&body[8..8 + compressed], expected).map_err(|e| err(e.to_string()))
}
