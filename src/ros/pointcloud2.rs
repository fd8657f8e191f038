//! `sensor_msgs/msg/PointCloud2` and the wire structs it contains (`std_msgs/Header`,
//! `builtin_interfaces/Time`, `sensor_msgs/PointField`), decoded from and encoded to CDR exactly
//! in the `.msg` field order; a cloud's x, y, z, intensity (and ring) located through its `fields`
//! and read into a [`Scan`]; and the clouds fidnet publishes (segmentation, visualization,
//! filtered).

use std::path::PathBuf;

use super::cdr::{CdrError, Reader, Writer};
use crate::io::scan::Scan;

/// The ROS 2 type name.
pub const TYPE_NAME: &str = "sensor_msgs/msg/PointCloud2";

/// `PointField` datatypes.
pub mod datatype {
    /// int8
    pub const INT8: u8 = 1;
    /// uint8
    pub const UINT8: u8 = 2;
    /// int16
    pub const INT16: u8 = 3;
    /// uint16
    pub const UINT16: u8 = 4;
    /// int32
    pub const INT32: u8 = 5;
    /// uint32
    pub const UINT32: u8 = 6;
    /// float32
    pub const FLOAT32: u8 = 7;
    /// float64
    pub const FLOAT64: u8 = 8;

    /// Bytes of one element, or None for an unknown datatype.
    pub fn size(dt: u8) -> Option<usize> {
        match dt {
            INT8 | UINT8 => Some(1),
            INT16 | UINT16 => Some(2),
            INT32 | UINT32 | FLOAT32 => Some(4),
            FLOAT64 => Some(8),
            _ => None,
        }
    }

    /// The name of a datatype as the `.msg` spells it.
    pub fn name(dt: u8) -> &'static str {
        match dt {
            INT8 => "INT8",
            UINT8 => "UINT8",
            INT16 => "INT16",
            UINT16 => "UINT16",
            INT32 => "INT32",
            UINT32 => "UINT32",
            FLOAT32 => "FLOAT32",
            FLOAT64 => "FLOAT64",
            _ => "unknown",
        }
    }
}

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds (0..1e9).
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch (0 for negative times).
    pub fn as_nanos(self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame.
    pub frame_id: String,
}

/// `sensor_msgs/PointField`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PointField {
    /// Field name (x, y, z, intensity, ring, rgb, …).
    pub name: String,
    /// Byte offset in a point.
    pub offset: u32,
    /// One of [`datatype`].
    pub datatype: u8,
    /// Elements in the field.
    pub count: u32,
}

impl PointField {
    /// A field of one element.
    pub fn new(name: &str, offset: u32, datatype: u8) -> PointField {
        PointField {
            name: name.into(),
            offset,
            datatype,
            count: 1,
        }
    }
}

/// `sensor_msgs/msg/PointCloud2`, with its data borrowed from the message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PointCloud2<'a> {
    /// Header.
    pub header: Header,
    /// Rows (1 for an unorganized cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The layout of a point.
    pub fields: Vec<PointField>,
    /// Whether the data is big-endian.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: std::borrow::Cow<'a, [u8]>,
    /// True when there are no invalid points.
    pub is_dense: bool,
}

impl<'a> PointCloud2<'a> {
    /// Decodes a CDR message (encapsulation header included).
    pub fn from_cdr(msg: &'a [u8]) -> Result<PointCloud2<'a>, CdrError> {
        let mut r = Reader::new(msg)?;
        let sec = r.i32("header.stamp.sec")?;
        let nanosec = r.u32("header.stamp.nanosec")?;
        let frame_id = r.string("header.frame_id")?.to_owned();
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        // A PointField takes at least 4 (name length) + 4 + 1 + 4 bytes (with padding ≥ 13).
        let n = r.seq_len("fields", 13)?;
        let mut fields = Vec::with_capacity(n);
        for i in 0..n {
            let name = r.string(&format!("fields[{i}].name"))?.to_owned();
            let offset = r.u32(&format!("fields[{i}].offset"))?;
            let datatype = r.u8(&format!("fields[{i}].datatype"))?;
            let count = r.u32(&format!("fields[{i}].count"))?;
            fields.push(PointField {
                name,
                offset,
                datatype,
                count,
            });
        }
        let is_bigendian = r.bool("is_bigendian")?;
        let point_step = r.u32("point_step")?;
        let row_step = r.u32("row_step")?;
        let data = r.bytes("data")?;
        let is_dense = r.bool("is_dense")?;
        Ok(PointCloud2 {
            header: Header {
                stamp: Time { sec, nanosec },
                frame_id,
            },
            height,
            width,
            fields,
            is_bigendian,
            point_step,
            row_step,
            data: std::borrow::Cow::Borrowed(data),
            is_dense,
        })
    }

    /// Encodes as little-endian CDR (encapsulation header included).
    pub fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::new(self.data.len() + 64 + 32 * self.fields.len());
        w.i32(self.header.stamp.sec);
        w.u32(self.header.stamp.nanosec);
        w.string(&self.header.frame_id);
        w.u32(self.height);
        w.u32(self.width);
        w.u32(self.fields.len() as u32);
        for f in &self.fields {
            w.string(&f.name);
            w.u32(f.offset);
            w.u8(f.datatype);
            w.u32(f.count);
        }
        w.bool(self.is_bigendian);
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes(&self.data);
        w.bool(self.is_dense);
        w.finish()
    }

    /// Points in the cloud (height × width).
    pub fn num_points(&self) -> u64 {
        self.height as u64 * self.width as u64
    }

    /// The field called `name`.
    pub fn field(&self, name: &str) -> Option<&PointField> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// Checks the layout: little-endian, point_step and row_step consistent with width, field names
    /// unique, every field inside a point, and the data at least height × row_step bytes. The message says
    /// what is wrong.
    pub fn check_layout(&self) -> Result<(), String> {
        if self.is_bigendian {
            return Err(
                "is_bigendian is true: big-endian point data is not supported \
                        (convert the cloud to little-endian)"
                    .into(),
            );
        }
        if self.num_points() > crate::limits::MAX_SCAN_POINTS as u64 {
            return Err(format!(
                "{} × {} = {} points exceeds the limit of {}",
                self.height,
                self.width,
                self.num_points(),
                crate::limits::MAX_SCAN_POINTS
            ));
        }
        if self.point_step == 0 && self.num_points() > 0 {
            return Err("point_step is 0".into());
        }
        for (i, f) in self.fields.iter().enumerate() {
            if let Some(j) = self.fields[..i].iter().position(|g| g.name == f.name) {
                return Err(format!(
                    "fields {j} and {i} are both named `{}`: which one holds the values is ambiguous",
                    f.name
                ));
            }
        }
        let min_row = self.width as u64 * self.point_step as u64;
        if (self.row_step as u64) < min_row {
            return Err(format!(
                "row_step {} is smaller than width {} × point_step {} = {min_row}",
                self.row_step, self.width, self.point_step
            ));
        }
        for f in &self.fields {
            let size = datatype::size(f.datatype)
                .ok_or_else(|| format!("field `{}` has unknown datatype {}", f.name, f.datatype))?;
            let end = f.offset as u64 + size as u64 * f.count.max(1) as u64;
            if end > self.point_step as u64 {
                return Err(format!(
                    "field `{}` (offset {}, {} × {}) ends at byte {end}, past point_step {}",
                    f.name,
                    f.offset,
                    f.count,
                    datatype::name(f.datatype),
                    self.point_step
                ));
            }
        }
        let need = if self.height == 0 {
            0
        } else {
            (self.height as u64 - 1) * self.row_step as u64 + min_row
        };
        if (self.data.len() as u64) < need {
            return Err(format!(
                "data has {} bytes, fewer than the {need} that height {} × width {} with point_step {} \
                 and row_step {} need",
                self.data.len(),
                self.height,
                self.width,
                self.point_step,
                self.row_step
            ));
        }
        Ok(())
    }

    /// Byte offset of point `i` (row-major) in `data`.
    fn point_offset(&self, i: usize) -> usize {
        let w = self.width.max(1) as usize;
        (i / w) * self.row_step as usize + (i % w) * self.point_step as usize
    }

    /// The point records in order (point_step bytes each; valid after [`Self::check_layout`]).
    pub fn point_bytes(&self) -> impl Iterator<Item = &[u8]> + '_ {
        let step = self.point_step as usize;
        (0..self.num_points() as usize).map(move |i| {
            let o = self.point_offset(i);
            &self.data[o..o + step]
        })
    }

    /// Reads x, y, z, intensity (and `ring`, when the cloud has one) into a scan, in the cloud's
    /// point order (row-major for an organized cloud, NaN points kept: they get label 0).
    ///
    /// x, y, z must be FLOAT32 or FLOAT64; intensity FLOAT32, FLOAT64, UINT8 or UINT16 (as is,
    /// no scaling; the sensor's remission scale applies); ring UINT8 or UINT16. A missing x, y, z
    /// or intensity, or another type, is an error.
    pub fn to_scan(&self, source: PathBuf) -> Result<Scan, String> {
        self.check_layout()?;
        let get = |name: &str, allowed: &[u8]| -> Result<(usize, u8), String> {
            let f = self.field(name).ok_or_else(|| {
                format!(
                    "has no `{name}` field (fields: {})",
                    self.fields
                        .iter()
                        .map(|f| f.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
            if !allowed.contains(&f.datatype) {
                return Err(format!(
                    "field `{name}` is {} (datatype {}); fidnet reads it as {}",
                    datatype::name(f.datatype),
                    f.datatype,
                    allowed
                        .iter()
                        .map(|&d| datatype::name(d))
                        .collect::<Vec<_>>()
                        .join(" or ")
                ));
            }
            Ok((f.offset as usize, f.datatype))
        };
        use datatype::*;
        let x = get("x", &[FLOAT32, FLOAT64])?;
        let y = get("y", &[FLOAT32, FLOAT64])?;
        let z = get("z", &[FLOAT32, FLOAT64])?;
        let i = get("intensity", &[FLOAT32, FLOAT64, UINT8, UINT16])?;
        let ring = match self.field("ring") {
            Some(_) => Some(get("ring", &[UINT8, UINT16])?),
            None => None,
        };
        let n = self.num_points() as usize;
        let mut points = Vec::with_capacity(n);
        let mut rings = ring.map(|_| Vec::with_capacity(n));
        for p in self.point_bytes() {
            points.push([
                read_f32(p, x),
                read_f32(p, y),
                read_f32(p, z),
                read_f32(p, i),
            ]);
            if let (Some(r), Some(out)) = (ring, rings.as_mut()) {
                out.push(read_f32(p, r) as u16);
            }
        }
        Ok(Scan {
            points,
            ring: rings,
            source,
        })
    }
}

/// One value at `(offset, datatype)` of a little-endian point record, as f32.
fn read_f32(p: &[u8], (o, dt): (usize, u8)) -> f32 {
    let b = |n: usize| &p[o..o + n];
    match dt {
        datatype::FLOAT32 => f32::from_le_bytes(b(4).try_into().unwrap()),
        datatype::FLOAT64 => f64::from_le_bytes(b(8).try_into().unwrap()) as f32,
        datatype::UINT8 => p[o] as f32,
        datatype::UINT16 => u16::from_le_bytes(b(2).try_into().unwrap()) as f32,
        _ => f32::NAN,
    }
}

/// Bytes per point of the segmentation cloud: x, y, z FLOAT32, `label` UINT32 (the SemanticKITTI
/// id a `.label` file holds, PCL's convention), `class_id` UINT8 (the learning class 0–19, as
/// Autoware's segmentation nodes publish), padded to 20.
pub const SEGMENTATION_POINT_STEP: u32 = 20;
/// Bytes per point of the visualization cloud: x, y, z and a packed `rgb` FLOAT32 (0x00RRGGBB).
pub const VISUALIZATION_POINT_STEP: u32 = 16;

fn cloud_like<'a>(
    input: &PointCloud2<'_>,
    fields: Vec<PointField>,
    point_step: u32,
    data: Vec<u8>,
) -> PointCloud2<'a> {
    PointCloud2 {
        header: input.header.clone(),
        height: input.height,
        width: input.width,
        fields,
        is_bigendian: false,
        point_step,
        row_step: input.width * point_step,
        data: std::borrow::Cow::Owned(data),
        is_dense: input.is_dense,
    }
}

/// The segmentation cloud: the input's header and organization, one point per input point.
/// `labels` are learning classes (0–19), one per point.
pub fn segmentation_cloud<'a>(
    input: &PointCloud2<'_>,
    scan: &Scan,
    labels: &[u32],
) -> PointCloud2<'a> {
    use datatype::*;
    let mut data = Vec::with_capacity(scan.points.len() * SEGMENTATION_POINT_STEP as usize);
    for (p, &c) in scan.points.iter().zip(labels) {
        for v in &p[..3] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let id = crate::classes::LEARNING_MAP_INV
            .get(c as usize)
            .copied()
            .unwrap_or(0) as u32;
        data.extend_from_slice(&id.to_le_bytes());
        data.push(c as u8);
        data.extend_from_slice(&[0, 0, 0]);
    }
    let fields = vec![
        PointField::new("x", 0, FLOAT32),
        PointField::new("y", 4, FLOAT32),
        PointField::new("z", 8, FLOAT32),
        PointField::new("label", 12, UINT32),
        PointField::new("class_id", 16, UINT8),
    ];
    cloud_like(input, fields, SEGMENTATION_POINT_STEP, data)
}

/// The packed `rgb` float of a class colour (0x00RRGGBB as the float's bits).
pub fn packed_rgb(class: u32) -> f32 {
    let [r, g, b] = crate::classes::color_rgb(class);
    f32::from_bits(((r as u32) << 16) | ((g as u32) << 8) | b as u32)
}

/// The visualization cloud: x, y, z and the class colour as packed `rgb`.
pub fn visualization_cloud<'a>(
    input: &PointCloud2<'_>,
    scan: &Scan,
    labels: &[u32],
) -> PointCloud2<'a> {
    use datatype::*;
    let mut data = Vec::with_capacity(scan.points.len() * VISUALIZATION_POINT_STEP as usize);
    for (p, &c) in scan.points.iter().zip(labels) {
        for v in &p[..3] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&packed_rgb(c).to_le_bytes());
    }
    let fields = vec![
        PointField::new("x", 0, FLOAT32),
        PointField::new("y", 4, FLOAT32),
        PointField::new("z", 8, FLOAT32),
        PointField::new("rgb", 12, FLOAT32),
    ];
    cloud_like(input, fields, VISUALIZATION_POINT_STEP, data)
}

/// The filtered cloud: the input's points (all its fields, as they were) whose class is not in
/// `removed`, as an unorganized cloud (height 1).
pub fn filtered_cloud<'a>(
    input: &PointCloud2<'_>,
    labels: &[u32],
    removed: &[u32],
) -> PointCloud2<'a> {
    let step = input.point_step as usize;
    let mut data = Vec::new();
    let mut kept = 0u32;
    for (p, c) in input.point_bytes().zip(labels) {
        if !removed.contains(c) {
            data.extend_from_slice(&p[..step]);
            kept += 1;
        }
    }
    PointCloud2 {
        header: input.header.clone(),
        height: 1,
        width: kept,
        fields: input.fields.clone(),
        is_bigendian: false,
        point_step: input.point_step,
        row_step: kept * input.point_step,
        data: std::borrow::Cow::Owned(data),
        is_dense: input.is_dense,
    }
}

/// A cloud from points (x, y, z, intensity FLOAT32, and `ring` UINT16 when given) with the given
/// point_step (at least 16, or 18 with a ring; the rest is zero padding): what tests and tools use
/// to build bags from scan files.
pub fn cloud_from_points<'a>(
    header: Header,
    points: &[[f32; 4]],
    ring: Option<&[u16]>,
    point_step: u32,
) -> PointCloud2<'a> {
    use datatype::*;
    let min = if ring.is_some() { 18 } else { 16 };
    let step = point_step.max(min);
    let mut data = vec![0u8; points.len() * step as usize];
    for (i, p) in points.iter().enumerate() {
        let o = i * step as usize;
        for (k, v) in p.iter().enumerate() {
            data[o + 4 * k..o + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        if let Some(r) = ring {
            data[o + 16..o + 18].copy_from_slice(&r[i].to_le_bytes());
        }
    }
    let mut fields = vec![
        PointField::new("x", 0, FLOAT32),
        PointField::new("y", 4, FLOAT32),
        PointField::new("z", 8, FLOAT32),
        PointField::new("intensity", 12, FLOAT32),
    ];
    if ring.is_some() {
        fields.push(PointField::new("ring", 16, UINT16));
    }
    PointCloud2 {
        header,
        height: 1,
        width: points.len() as u32,
        fields,
        is_bigendian: false,
        point_step: step,
        row_step: points.len() as u32 * step,
        data: std::borrow::Cow::Owned(data),
        is_dense: true,
    }
}
