//! KITTI / SemanticKITTI `.bin` (N×4 f32) and nuScenes `.pcd.bin` (N×5 f32) scans.

use std::path::Path;

use super::{check_point_count, ring_index, Scan};
use crate::error::{Error, Result};

/// Parses a KITTI `.bin`: little-endian x, y, z, intensity as f32 per point.
pub(crate) fn parse_kitti(bytes: &[u8], path: &Path) -> Result<Scan> {
    check_multiple(bytes, 16, "x, y, z, intensity", path)?;
    check_point_count(bytes.len() / 16, path)?;
    let points = bytes.chunks_exact(16).map(floats::<4>).collect();
    Ok(Scan {
        points,
        ring: None,
        source: path.to_path_buf(),
    })
}

/// Parses a nuScenes `.pcd.bin`: little-endian x, y, z, intensity, ring as f32 per point.
pub(crate) fn parse_nuscenes(bytes: &[u8], path: &Path) -> Result<Scan> {
    check_multiple(bytes, 20, "x, y, z, intensity, ring", path)?;
    let n = bytes.len() / 20;
    check_point_count(n, path)?;
    let mut points = Vec::with_capacity(n);
    let mut ring = Vec::with_capacity(n);
    for (i, c) in bytes.chunks_exact(20).enumerate() {
        let v = floats::<5>(c);
        points.push([v[0], v[1], v[2], v[3]]);
        ring.push(ring_index(v[4] as f64, i, path)?);
    }
    Ok(Scan {
        points,
        ring: Some(ring),
        source: path.to_path_buf(),
    })
}

fn check_multiple(bytes: &[u8], row: usize, fields: &str, path: &Path) -> Result<()> {
    if !bytes.len().is_multiple_of(row) {
        return Err(Error::format(
            path,
            format!(
                "size {} bytes is not a multiple of {row} bytes (one point = {} little-endian f32: \
                 {fields}); the file is truncated or not in this format (see --format)",
                bytes.len(),
                row / 4
            ),
        ));
    }
    Ok(())
}

/// `N` little-endian f32 from the start of `c` (the caller passes chunks of exactly 4·N bytes).
fn floats<const N: usize>(c: &[u8]) -> [f32; N] {
    let mut out = [0f32; N];
    for (o, b) in out.iter_mut().zip(c.chunks_exact(4)) {
        *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    }
    out
}

/// Writes `points` as a KITTI `.bin` (little-endian f32 x, y, z, intensity per point), atomically
/// (see [`crate::io::fsutil::write_atomic`]).
pub fn write_kitti_bin(path: &Path, points: &[[f32; 4]]) -> Result<()> {
    let mut bytes = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    crate::io::fsutil::write_atomic(path, &bytes)
}
