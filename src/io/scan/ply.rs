//! Stanford `.ply` files, `format ascii 1.0` and `format binary_little_endian 1.0`.
//!
//! Points come from `element vertex`. Elements declared before it are skipped when they have no list
//! properties; elements after it (faces, edges, ...) are ignored, list properties included.

use std::path::Path;

use super::{next_line, FieldDecl, Layout, Scalar, Scan};
use crate::error::{Error, Result};

/// Names accepted for the intensity property, in order of preference (compared without case, so
/// CloudCompare's `scalar_Intensity` matches too).
const INTENSITY_NAMES: [&str; 4] = ["intensity", "scalar_intensity", "reflectance", "remission"];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLe,
}

struct Element {
    name: String,
    count: usize,
    props: Vec<FieldDecl>,
    /// The first list property, if any (lists make the record size variable).
    list: Option<String>,
}

/// Parses a whole `.ply` file.
pub(crate) fn parse(bytes: &[u8], path: &Path) -> Result<Scan> {
    let err = |msg: String| Error::format(path, msg);
    let Some((magic, mut pos)) = next_line(bytes, 0) else {
        return Err(err("not a PLY file (empty)".into()));
    };
    if magic.trim_ascii() != b"ply" {
        return Err(err("not a PLY file (the first line is not 'ply')".into()));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut ended = false;
    let mut line_no = 1;
    while let Some((line, next)) = next_line(bytes, pos) {
        pos = next;
        line_no += 1;
        let text = String::from_utf8_lossy(line);
        let words: Vec<&str> = text.split_ascii_whitespace().collect();
        let bad_line = || {
            err(format!(
                "header line {line_no} is malformed: '{}'",
                text.trim()
            ))
        };
        match words.as_slice() {
            [] => {}
            ["end_header"] => {
                ended = true;
                break;
            }
            ["comment" | "obj_info", ..] => {}
            ["format", f, _version] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLe,
                    "binary_big_endian" => {
                        return Err(err(
                            "format binary_big_endian is not supported; convert the file to \
                             binary_little_endian or ascii"
                                .into(),
                        ))
                    }
                    other => return Err(err(format!("unknown PLY format '{other}'"))),
                })
            }
            ["element", name, count] => {
                let count = count.parse::<usize>().map_err(|_| {
                    err(format!(
                        "element '{name}' count '{count}' is not a whole number"
                    ))
                })?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                    list: None,
                });
            }
            ["property", "list", count_ty, item_ty, name] => {
                scalar(count_ty, path)?;
                scalar(item_ty, path)?;
                let el = elements.last_mut().ok_or_else(bad_line)?;
                el.list.get_or_insert_with(|| name.to_string());
            }
            ["property", ty, name] => {
                let ty = scalar(ty, path)?;
                let el = elements.last_mut().ok_or_else(bad_line)?;
                el.props.push(FieldDecl {
                    name: name.to_string(),
                    ty,
                    count: 1,
                });
            }
            _ => return Err(bad_line()),
        }
    }
    if !ended {
        return Err(err("the header has no end_header line".into()));
    }
    let encoding = encoding.ok_or_else(|| err("the header has no format line".into()))?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| err("no 'element vertex'; x, y and z are required".into()))?;
    for e in &elements[..=vi] {
        if let Some(list) = &e.list {
            return Err(err(format!(
                "element '{}' has list property '{list}'; list properties in or before the vertex \
                 element are not supported",
                e.name
            )));
        }
    }
    let vertex = &elements[vi];
    let layout = Layout::new(
        &vertex.props,
        &INTENSITY_NAMES,
        "property",
        "element vertex",
        path,
    )?;

    let mut body = bytes.get(pos..).unwrap_or(&[]);
    for e in &elements[..vi] {
        body = skip_element(body, e, encoding, path)?;
    }
    match encoding {
        Encoding::Ascii => layout.decode_ascii(body, vertex.count, true, path),
        Encoding::BinaryLe => layout.decode_binary(body, vertex.count, path),
    }
}

/// The data after element `e` (fixed-size records only).
fn skip_element<'a>(
    body: &'a [u8],
    e: &Element,
    encoding: Encoding,
    path: &Path,
) -> Result<&'a [u8]> {
    let truncated = || {
        Error::format(
            path,
            format!(
                "the data is truncated: it ends inside element '{}' ({} records), before the vertices",
                e.name, e.count
            ),
        )
    };
    match encoding {
        Encoding::BinaryLe => {
            let row: usize = e.props.iter().map(|p| p.ty.size()).sum();
            let n = e.count.checked_mul(row).ok_or_else(truncated)?;
            body.get(n..).ok_or_else(truncated)
        }
        Encoding::Ascii => {
            // One record per non-blank line.
            let mut pos = 0;
            let mut left = e.count;
            while left > 0 {
                let (line, next) = next_line(body, pos).ok_or_else(truncated)?;
                pos = next;
                if !line.iter().all(u8::is_ascii_whitespace) {
                    left -= 1;
                }
            }
            Ok(body.get(pos..).unwrap_or(&[]))
        }
    }
}

fn scalar(name: &str, path: &Path) -> Result<Scalar> {
    Ok(match name {
        "char" | "int8" => Scalar::I8,
        "uchar" | "uint8" => Scalar::U8,
        "short" | "int16" => Scalar::I16,
        "ushort" | "uint16" => Scalar::U16,
        "int" | "int32" => Scalar::I32,
        "uint" | "uint32" => Scalar::U32,
        "float" | "float32" => Scalar::F32,
        "double" | "float64" => Scalar::F64,
        other => {
            return Err(Error::format(
                path,
                format!("unknown PLY property type '{other}'"),
            ))
        }
    })
}
