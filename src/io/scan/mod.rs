//! Reading LiDAR scans and `.label` files.
//!
//! Formats: KITTI/SemanticKITTI `.bin` (N×4 f32), nuScenes `.pcd.bin` (N×5 f32 with ring), PCD (ascii,
//! binary and binary_compressed), PLY (ascii and binary_little_endian). The format is chosen from the file name unless given.

mod bin;
pub mod label;
pub mod lzf;
mod pcd;
mod ply;

use std::path::{Path, PathBuf};

pub use bin::write_kitti_bin;
pub use label::{instance, read_labels, read_labels_bytes, semantic, write_labels};

use crate::error::{Error, Result};

/// A scan as read from a file: points in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// x, y, z (metres) and intensity exactly as stored in the file (no scaling).
    pub points: Vec<[f32; 4]>,
    /// Per-point laser ring (beam) index, when the file carries one.
    pub ring: Option<Vec<u16>>,
    /// Where the scan came from (used in messages).
    pub source: PathBuf,
}

/// Whether an intensity is taken as a measurement (finite, |v| ≤ [`crate::limits::MAX_ABS_INTENSITY`]);
/// the projection uses 0 for any other value, on the CPU and the GPU alike.
pub fn usable_intensity(v: f32) -> bool {
    v.is_finite() && v.abs() <= crate::limits::MAX_ABS_INTENSITY
}

impl Scan {
    /// Points whose intensity is not [`usable_intensity`] (they are projected with intensity 0).
    pub fn bad_intensities(&self) -> usize {
        self.points
            .iter()
            .filter(|p| !usable_intensity(p[3]))
            .count()
    }

    /// The scan with every unusable intensity replaced by 0 (borrowed when there is none).
    pub fn with_usable_intensities(&self) -> std::borrow::Cow<'_, Scan> {
        if self.bad_intensities() == 0 {
            return std::borrow::Cow::Borrowed(self);
        }
        let mut s = self.clone();
        for p in &mut s.points {
            if !usable_intensity(p[3]) {
                p[3] = 0.0;
            }
        }
        std::borrow::Cow::Owned(s)
    }
}

/// Refuses a scan whose ring values reach past the image when its rows come from the rings (the
/// sensor's projection is not `spherical`): such points would fall out of the image and get label 0,
/// a sign that the sensor setting does not match the ring field. The error counts them.
pub fn check_rings(scan: &Scan, sensor: &crate::sensor::Sensor) -> Result<()> {
    let Some(rings) = &scan.ring else {
        return Ok(());
    };
    if sensor.projection == crate::sensor::ProjectionChoice::Spherical {
        return Ok(());
    }
    let h = sensor.height as usize;
    let (bad, max) = rings
        .iter()
        .filter(|&&r| r as usize >= h)
        .fold((0usize, 0u16), |(n, m), &r| (n + 1, m.max(r)));
    if bad == 0 {
        return Ok(());
    }
    Err(Error::format(
        &scan.source,
        format!(
            "{bad} of {} points have a ring value of {h} or more (largest {max}), outside the \
             image's {h} rows: the sensor setting does not match the ring field (use a height of at \
             least {} or the spherical projection)",
            rings.len(),
            max as usize + 1
        ),
    ))
}

/// The file formats fidnet reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ScanFormat {
    /// KITTI / SemanticKITTI `.bin`: little-endian f32 x, y, z, intensity per point.
    KittiBin,
    /// nuScenes `.pcd.bin`: little-endian f32 x, y, z, intensity, ring per point.
    NuScenesBin,
    /// Point Cloud Library `.pcd`, ascii, binary or binary_compressed (LZF).
    Pcd,
    /// Stanford `.ply`, ascii or binary_little_endian.
    Ply,
}

impl ScanFormat {
    /// Names accepted by [`ScanFormat::from_name`].
    pub const NAMES: [&'static str; 4] = ["bin", "nuscenes", "pcd", "ply"];

    /// The format a file name implies (`.pcd.bin` before `.bin`), if any.
    pub fn from_path(path: &Path) -> Option<ScanFormat> {
        let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
        if name.ends_with(".pcd.bin") {
            Some(ScanFormat::NuScenesBin)
        } else if name.ends_with(".bin") {
            Some(ScanFormat::KittiBin)
        } else if name.ends_with(".pcd") {
            Some(ScanFormat::Pcd)
        } else if name.ends_with(".ply") {
            Some(ScanFormat::Ply)
        } else {
            None
        }
    }

    /// The format named on the command line (`--format`).
    pub fn from_name(name: &str) -> Result<ScanFormat> {
        match name.to_ascii_lowercase().as_str() {
            "bin" | "kitti" => Ok(ScanFormat::KittiBin),
            "nuscenes" | "pcd.bin" => Ok(ScanFormat::NuScenesBin),
            "pcd" => Ok(ScanFormat::Pcd),
            "ply" => Ok(ScanFormat::Ply),
            other => Err(Error::InvalidSetting(format!(
                "unknown scan format '{other}' (known: {})",
                ScanFormat::NAMES.join(", ")
            ))),
        }
    }
}

/// Reads the scan at `path`.
///
/// The format is `format` when given, else the one [`ScanFormat::from_path`] infers from the file name; a
/// name with no known extension is an [`Error::Format`]. A missing or unreadable file is an [`Error::Io`],
/// a file that is not what its format requires an [`Error::Format`], and a file with no points an
/// [`Error::UnusableScan`]. Every error names the file. Coordinates are returned as stored: NaN or
/// infinite values are kept (the projection stage counts and excludes them).
pub fn read_scan(path: &Path, format: Option<ScanFormat>) -> Result<Scan> {
    // Decide the format before touching the file, so a bad name fails fast and clearly.
    let format = resolve_format(path, format)?;
    let bytes = crate::io::fsutil::read_input(path, crate::limits::MAX_SCAN_BYTES, "scan")?;
    read_scan_bytes(&bytes, Some(format), path)
}

/// Parses a scan held in memory; `source` names it in messages and in [`Scan::source`], and gives the
/// format (as in [`read_scan`]) when `format` is `None`.
pub fn read_scan_bytes(bytes: &[u8], format: Option<ScanFormat>, source: &Path) -> Result<Scan> {
    let format = resolve_format(source, format)?;
    if bytes.is_empty() {
        return Err(no_points(source, "the file is empty (0 bytes): it"));
    }
    let scan = match format {
        ScanFormat::KittiBin => bin::parse_kitti(bytes, source)?,
        ScanFormat::NuScenesBin => bin::parse_nuscenes(bytes, source)?,
        ScanFormat::Pcd => pcd::parse(bytes, source)?,
        ScanFormat::Ply => ply::parse(bytes, source)?,
    };
    if scan.points.is_empty() {
        return Err(no_points(source, "the scan"));
    }
    check_point_count(scan.points.len(), source)?;
    Ok(scan)
}

/// Fails when a scan has more points than [`crate::limits::MAX_SCAN_POINTS`]: each reader calls it
/// with the count a file declares, before it allocates the points (as the page's reader does).
pub(crate) fn check_point_count(count: usize, source: &Path) -> Result<()> {
    match count > crate::limits::MAX_SCAN_POINTS {
        true => Err(Error::Limit {
            what: format!("{}: points in the scan", source.display()),
            limit: crate::limits::MAX_SCAN_POINTS.to_string(),
            found: count.to_string(),
        }),
        false => Ok(()),
    }
}

fn resolve_format(path: &Path, format: Option<ScanFormat>) -> Result<ScanFormat> {
    match format.or_else(|| ScanFormat::from_path(path)) {
        Some(f) => Ok(f),
        None => Err(Error::format(
            path,
            "unknown extension; use --format bin|nuscenes|pcd|ply",
        )),
    }
}

fn no_points(path: &Path, what: &str) -> Error {
    Error::UnusableScan {
        path: path.to_path_buf(),
        msg: format!("{what} contains no points"),
    }
}

/// A scalar type as PCD (`TYPE`/`SIZE`) and PLY (`property TYPE`) declare it; values are little-endian.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    /// Bytes per value.
    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }

    /// The type's name in messages.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "int8",
            Scalar::U8 => "uint8",
            Scalar::I16 => "int16",
            Scalar::U16 => "uint16",
            Scalar::I32 => "int32",
            Scalar::U32 => "uint32",
            Scalar::I64 => "int64",
            Scalar::U64 => "uint64",
            Scalar::F32 => "float32",
            Scalar::F64 => "float64",
        }
    }

    pub(crate) fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// Reads one value from the start of `b` (at least [`Scalar::size`] bytes, else `None`) as f64.
    pub(crate) fn read_f64(self, b: &[u8]) -> Option<f64> {
        Some(match self {
            Scalar::I8 => i8::from_le_bytes(take(b)?) as f64,
            Scalar::U8 => u8::from_le_bytes(take(b)?) as f64,
            Scalar::I16 => i16::from_le_bytes(take(b)?) as f64,
            Scalar::U16 => u16::from_le_bytes(take(b)?) as f64,
            Scalar::I32 => i32::from_le_bytes(take(b)?) as f64,
            Scalar::U32 => u32::from_le_bytes(take(b)?) as f64,
            Scalar::I64 => i64::from_le_bytes(take(b)?) as f64,
            Scalar::U64 => u64::from_le_bytes(take(b)?) as f64,
            Scalar::F32 => f32::from_le_bytes(take(b)?) as f64,
            Scalar::F64 => f64::from_le_bytes(take(b)?),
        })
    }

    /// Reads one value as f32; an f32 is returned bit for bit.
    pub(crate) fn read_f32(self, b: &[u8]) -> Option<f32> {
        match self {
            Scalar::F32 => Some(f32::from_le_bytes(take(b)?)),
            _ => self.read_f64(b).map(|v| v as f32),
        }
    }

    /// Parses one ascii token as f64 (integer types must be written as integers).
    pub(crate) fn parse_f64(self, token: &str) -> Option<f64> {
        match self {
            Scalar::F32 | Scalar::F64 => token.parse::<f64>().ok(),
            Scalar::U8 | Scalar::U16 | Scalar::U32 | Scalar::U64 => {
                token.parse::<u64>().ok().map(|v| v as f64)
            }
            _ => token.parse::<i64>().ok().map(|v| v as f64),
        }
    }

    /// Parses one ascii token as f32; an f32 field is parsed directly (no double rounding through f64),
    /// so a value written with `{:?}` reads back exactly.
    pub(crate) fn parse_f32(self, token: &str) -> Option<f32> {
        match self {
            Scalar::F32 => token.parse::<f32>().ok(),
            _ => self.parse_f64(token).map(|v| v as f32),
        }
    }
}

fn take<const N: usize>(b: &[u8]) -> Option<[u8; N]> {
    b.get(..N)?.try_into().ok()
}

/// Converts a ring value stored as a number into a ring index; point `index` names the point in errors.
pub(crate) fn ring_index(value: f64, index: usize, path: &Path) -> Result<u16> {
    // `fract` of an infinity is NaN, so infinities are rejected too.
    if value.is_nan() || value < 0.0 || value.fract() != 0.0 || value > u16::MAX as f64 {
        return Err(Error::format(
            path,
            format!("point {index}: ring value {value} is not an integer in 0..=65535"),
        ));
    }
    Ok(value as u16)
}

/// Splits `bytes` at the first `\n` at or after `pos`: returns the line (without `\n` or a trailing
/// `\r`) and the position after the `\n`, or `None` when no line starts at `pos`.
pub(crate) fn next_line(bytes: &[u8], pos: usize) -> Option<(&[u8], usize)> {
    let rest = bytes.get(pos..).filter(|r| !r.is_empty())?;
    let (line, next) = match rest.iter().position(|&b| b == b'\n') {
        Some(i) => (&rest[..i], pos + i + 1),
        None => (rest, bytes.len()),
    };
    Some((line.strip_suffix(b"\r").unwrap_or(line), next))
}

/// One field (PCD) or property (PLY) of a point record: its name, type and number of values.
#[derive(Clone, Debug)]
pub(crate) struct FieldDecl {
    pub(crate) name: String,
    pub(crate) ty: Scalar,
    pub(crate) count: usize,
}

/// Where one value fidnet uses sits in a record.
#[derive(Clone, Debug)]
struct Column {
    name: String,
    ty: Scalar,
    /// Byte offset in a binary record.
    offset: usize,
    /// Token index in an ascii record.
    token: usize,
}

/// The record layout shared by PCD and PLY: which columns hold x, y, z, intensity and ring.
#[derive(Clone, Debug)]
pub(crate) struct Layout {
    xyz: [Column; 3],
    intensity: Option<Column>,
    ring: Option<Column>,
    row_bytes: usize,
    row_tokens: usize,
}

impl Layout {
    /// Builds the layout from the declared fields. `what` is "field" or "property" and `context` says
    /// where they were declared (both for messages); `intensity_names` are the accepted intensity names
    /// in order of preference. x, y, z must be floats, and every used field must have one value.
    pub(crate) fn new(
        fields: &[FieldDecl],
        intensity_names: &[&str],
        what: &str,
        context: &str,
        path: &Path,
    ) -> Result<Layout> {
        let mut columns = Vec::with_capacity(fields.len());
        let (mut row_bytes, mut row_tokens) = (0usize, 0usize);
        for f in fields {
            columns.push(Column {
                name: f.name.clone(),
                ty: f.ty,
                offset: row_bytes,
                token: row_tokens,
            });
            // Counts come from the file, so the sums are checked.
            row_bytes =
                f.ty.size()
                    .checked_mul(f.count)
                    .and_then(|b| row_bytes.checked_add(b))
                    .ok_or_else(|| {
                        Error::format(path, format!("{context}: the record size overflows"))
                    })?;
            row_tokens = row_tokens.checked_add(f.count).ok_or_else(|| {
                Error::format(path, format!("{context}: the record size overflows"))
            })?;
        }
        let names = fields
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>()
            .join(" ");
        // Finds the single field called `name` (any ASCII case) and checks it holds one value.
        let find = |name: &str| -> Result<Option<Column>> {
            let mut hits = fields
                .iter()
                .zip(&columns)
                .filter(|(f, _)| f.name.eq_ignore_ascii_case(name));
            let Some((f, c)) = hits.next() else {
                return Ok(None);
            };
            if hits.next().is_some() {
                return Err(Error::format(
                    path,
                    format!("{context}: {what} '{name}' appears more than once ({names})"),
                ));
            }
            if f.count != 1 {
                return Err(Error::format(
                    path,
                    format!(
                        "{context}: {what} '{}' has {} values per point; it must have 1",
                        f.name, f.count
                    ),
                ));
            }
            Ok(Some(c.clone()))
        };
        let mut xyz = Vec::with_capacity(3);
        for axis in ["x", "y", "z"] {
            let c = find(axis)?.ok_or_else(|| {
                Error::format(
                    path,
                    format!(
                        "{context}: no {what} '{axis}' (found: {}); x, y and z are required",
                        if names.is_empty() { "none" } else { &names }
                    ),
                )
            })?;
            if !c.ty.is_float() {
                return Err(Error::format(
                    path,
                    format!(
                        "{context}: {what} '{axis}' is {}; x, y and z must be 32- or 64-bit floats",
                        c.ty.name()
                    ),
                ));
            }
            xyz.push(c);
        }
        let mut intensity = None;
        for name in intensity_names {
            if let Some(c) = find(name)? {
                intensity = Some(c);
                break;
            }
        }
        let ring = find("ring")?;
        let xyz: [Column; 3] = xyz
            .try_into()
            .map_err(|_| Error::format(path, format!("{context}: x, y, z not found")))?;
        Ok(Layout {
            xyz,
            intensity,
            ring,
            row_bytes,
            row_tokens,
        })
    }

    /// Decodes `count` little-endian binary records from the start of `data`; bytes after them are
    /// ignored (PLY elements that follow the vertices, padding).
    pub(crate) fn decode_binary(&self, data: &[u8], count: usize, path: &Path) -> Result<Scan> {
        self.decode_records(data, count, false, path)
    }

    /// Decodes `count` points stored field after field (PCD `binary_compressed` once decompressed:
    /// all values of the first field, then all of the second, …, each field `SIZE × COUNT × count`
    /// bytes), from the start of `data`.
    pub(crate) fn decode_planar(&self, data: &[u8], count: usize, path: &Path) -> Result<Scan> {
        self.decode_records(data, count, true, path)
    }

    /// The size in bytes of one record (the sum of every field's `SIZE × COUNT`).
    pub(crate) fn row_bytes(&self) -> usize {
        self.row_bytes
    }

    fn decode_records(&self, data: &[u8], count: usize, planar: bool, path: &Path) -> Result<Scan> {
        let available = data.len();
        let needed = count
            .checked_mul(self.row_bytes)
            .filter(|&n| n <= available && self.row_bytes > 0)
            .ok_or_else(|| {
                Error::format(
                    path,
                    format!(
                        "the data is truncated: {count} points × {} bytes per point are declared, \
                         but only {available} bytes of data follow the header",
                        self.row_bytes
                    ),
                )
            })?;
        check_point_count(count, path)?;
        let data = &data[..needed];
        // Where point i's value of column c starts: in its record, or (planar) in its field's block,
        // which starts at count × the field's offset in a record (used columns hold one value).
        let at = |c: &Column, i: usize| -> usize {
            if planar {
                count * c.offset + i * c.ty.size()
            } else {
                i * self.row_bytes + c.offset
            }
        };
        let mut points = Vec::with_capacity(count);
        let mut ring = self.ring.as_ref().map(|_| Vec::with_capacity(count));
        for i in 0..count {
            let value = |c: &Column| data.get(at(c, i)..).and_then(|b| c.ty.read_f32(b));
            let mut p = [0f32; 4];
            for (v, c) in p.iter_mut().zip(&self.xyz) {
                *v = value(c).ok_or_else(|| short_record(path, i))?;
            }
            if let Some(c) = &self.intensity {
                p[3] = value(c).ok_or_else(|| short_record(path, i))?;
            }
            points.push(p);
            if let (Some(c), Some(ring)) = (&self.ring, ring.as_mut()) {
                let v = data
                    .get(at(c, i)..)
                    .and_then(|b| c.ty.read_f64(b))
                    .ok_or_else(|| short_record(path, i))?;
                ring.push(ring_index(v, i, path)?);
            }
        }
        Ok(Scan {
            points,
            ring,
            source: path.to_path_buf(),
        })
    }

    /// Decodes `count` ascii records, one per non-blank line, from the start of `data`. Non-blank lines
    /// after them are an error unless `allow_trailing` (PLY elements that follow the vertices).
    pub(crate) fn decode_ascii(
        &self,
        data: &[u8],
        count: usize,
        allow_trailing: bool,
        path: &Path,
    ) -> Result<Scan> {
        let truncated = |found: usize| {
            Error::format(
                path,
                format!(
                    "the data is truncated: {count} points are declared but the data holds {found}"
                ),
            )
        };
        // A record of k values takes at least 2k bytes (digit and separator), so a declared count the
        // data cannot hold is rejected before anything is allocated.
        let max_records = (data.len() + 1) / self.row_tokens.saturating_mul(2).max(1);
        if count > max_records {
            return Err(Error::format(
                path,
                format!(
                    "the data is truncated: {count} points of {} values are declared but only {} bytes \
                     of data follow the header",
                    self.row_tokens,
                    data.len()
                ),
            ));
        }
        check_point_count(count, path)?;
        let mut points = Vec::with_capacity(count);
        let mut ring = self.ring.as_ref().map(|_| Vec::with_capacity(count));
        let mut tokens: Vec<&str> = Vec::new();
        let mut pos = 0;
        for i in 0..count {
            let line = loop {
                let Some((line, next)) = next_line(data, pos) else {
                    return Err(truncated(i));
                };
                pos = next;
                if !line.iter().all(u8::is_ascii_whitespace) {
                    break line;
                }
            };
            let text = std::str::from_utf8(line).map_err(|_| {
                Error::format(path, format!("point {i}: the data line is not text"))
            })?;
            tokens.clear();
            tokens.extend(text.split_ascii_whitespace());
            if tokens.len() != self.row_tokens {
                return Err(Error::format(
                    path,
                    format!(
                        "point {i}: the data line has {} values, expected {}",
                        tokens.len(),
                        self.row_tokens
                    ),
                ));
            }
            let token = |c: &Column| tokens.get(c.token).copied().unwrap_or("");
            let bad = |c: &Column| {
                Error::format(
                    path,
                    format!(
                        "point {i}: '{}' is not a valid {} value for '{}'",
                        token(c),
                        c.ty.name(),
                        c.name
                    ),
                )
            };
            let mut p = [0f32; 4];
            for (v, c) in p.iter_mut().zip(&self.xyz) {
                *v = c.ty.parse_f32(token(c)).ok_or_else(|| bad(c))?;
            }
            if let Some(c) = &self.intensity {
                p[3] = c.ty.parse_f32(token(c)).ok_or_else(|| bad(c))?;
            }
            points.push(p);
            if let (Some(c), Some(ring)) = (&self.ring, ring.as_mut()) {
                let v = c.ty.parse_f64(token(c)).ok_or_else(|| bad(c))?;
                ring.push(ring_index(v, i, path)?);
            }
        }
        if !allow_trailing {
            while let Some((line, next)) = next_line(data, pos) {
                pos = next;
                if !line.iter().all(u8::is_ascii_whitespace) {
                    return Err(Error::format(
                        path,
                        format!("the data holds more than the {count} points declared"),
                    ));
                }
            }
        }
        Ok(Scan {
            points,
            ring,
            source: path.to_path_buf(),
        })
    }
}

fn short_record(path: &Path, i: usize) -> Error {
    Error::format(
        path,
        format!("point {i}: the record is shorter than its fields"),
    )
}
