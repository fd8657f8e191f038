//! Minimal `.npy` (NumPy format 1.0) for little-endian f32 and u32 arrays in C order: the interchange
//! format for input tensors and logits that other implementations read with `numpy.load`.

use std::path::Path;

use crate::error::{Error, Result};
use crate::io::fsutil::write_atomic;

/// Encodes an f32 array of `shape` as `.npy` bytes.
pub fn encode_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    encode(shape, "<f4", bytemuck::cast_slice(data))
}

/// Encodes a u32 array of `shape` as `.npy` bytes.
pub fn encode_u32(shape: &[usize], data: &[u32]) -> Vec<u8> {
    encode(shape, "<u4", bytemuck::cast_slice(data))
}

fn encode(shape: &[usize], descr: &str, raw: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if shape.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Magic (6) + version (2) + length (2) + header + '\n' must be a multiple of 64.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + raw.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(raw);
    out
}

/// Writes an f32 `.npy` file atomically.
pub fn write_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    write_atomic(path, &encode_f32(shape, data))
}

/// Reads a little-endian f32 `.npy` file in C order; returns (shape, data).
pub fn read_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_f32(&bytes).map_err(|m| Error::format(path, m))
}

/// Decodes `.npy` bytes holding a little-endian f32 C-order array.
pub fn decode_f32(bytes: &[u8]) -> std::result::Result<(Vec<usize>, Vec<f32>), String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file".into());
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = bytes
        .get(start..start + hlen)
        .ok_or("truncated .npy header")?;
    let header = std::str::from_utf8(header).map_err(|_| "header is not text")?;
    if !header.contains("'descr': '<f4'") {
        return Err(format!(
            "expected little-endian float32, header is {header}"
        ));
    }
    if header.contains("'fortran_order': True") {
        return Err("Fortran-order arrays are not supported".into());
    }
    let open = header.find("'shape': (").ok_or("no shape in header")? + 10;
    let close = header[open..].find(')').ok_or("bad shape")? + open;
    let shape: Vec<usize> = header[open..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad dimension '{s}'"))
        })
        .collect::<std::result::Result<_, _>>()?;
    let count: usize = shape.iter().product();
    let raw = &bytes[start + hlen..];
    if raw.len() != count * 4 {
        return Err(format!(
            "shape {shape:?} needs {} data bytes, file has {}",
            count * 4,
            raw.len()
        ));
    }
    Ok((shape, bytemuck::pod_collect_to_vec(raw)))
}
