//! Point Cloud Library `.pcd` files, `DATA ascii` and `DATA binary` (little-endian).
//!
//! Header keywords: VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS, DATA. VIEWPOINT
//! is ignored (PCL also leaves the points in the sensor frame and keeps the viewpoint aside).

use std::path::Path;

use super::{next_line, FieldDecl, Layout, Scalar, Scan};
use crate::error::{Error, Result};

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
        "binary_compressed" => Err(err(
            "DATA binary_compressed is not supported; convert the file to binary or ascii \
             (e.g. pcl_convert_pcd_ascii_binary in.pcd out.pcd 1)"
                .into(),
        )),
        other => Err(err(format!(
            "DATA '{other}' is not a known PCD encoding (ascii, binary)"
        ))),
    }
}
