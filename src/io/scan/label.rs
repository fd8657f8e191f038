//! SemanticKITTI `.label` files: one little-endian u32 per point, semantic class in the low 16 bits and
//! instance id in the high 16 bits.

use std::path::Path;

use crate::error::{Error, Result};

/// Reads a `.label` file: one little-endian u32 per point, in point order. A size that is not a multiple
/// of 4 bytes is an [`Error::Format`]; every error names the file.
pub fn read_labels(path: &Path) -> Result<Vec<u32>> {
    let bytes = crate::io::fsutil::read_input(path, crate::limits::MAX_LABEL_BYTES, "label")?;
    read_labels_bytes(&bytes, path)
}

/// Parses `.label` contents held in memory; `source` names them in messages.
pub fn read_labels_bytes(bytes: &[u8], source: &Path) -> Result<Vec<u32>> {
    if !bytes.len().is_multiple_of(4) {
        return Err(Error::format(
            source,
            format!(
                "size {} bytes is not a multiple of 4 bytes (one little-endian u32 label per point)",
                bytes.len()
            ),
        ));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

/// Writes `labels` as a `.label` file (little-endian u32 each), atomically: on failure `path` is left as
/// it was and no temporary file remains (see [`crate::io::fsutil::write_atomic`]).
pub fn write_labels(path: &Path, labels: &[u32]) -> Result<()> {
    let mut bytes = Vec::with_capacity(labels.len() * 4);
    for l in labels {
        bytes.extend_from_slice(&l.to_le_bytes());
    }
    crate::io::fsutil::write_atomic(path, &bytes)
}

/// The semantic class of a SemanticKITTI label (its low 16 bits).
pub fn semantic(label: u32) -> u16 {
    (label & 0xFFFF) as u16
}

/// The instance id of a SemanticKITTI label (its high 16 bits).
pub fn instance(label: u32) -> u16 {
    (label >> 16) as u16
}
