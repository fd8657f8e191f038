//! [`Dims`]: the shape of a batched planar tensor `[batch][channels][height][width]`, the layout
//! every training operation takes and returns (the CPU reference's `[C][H][W]`, one per image).

use crate::error::{Error, Result};

/// `[batch][channels][height][width]`, C order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Dims {
    /// Images in the batch.
    pub batch: usize,
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
}

impl Dims {
    /// A shape.
    pub fn new(batch: usize, channels: usize, height: usize, width: usize) -> Dims {
        Dims {
            batch,
            channels,
            height,
            width,
        }
    }

    /// Pixels of one plane (`height · width`).
    pub fn plane(&self) -> usize {
        self.height * self.width
    }

    /// Pixels of the batch (`batch · height · width`).
    pub fn pixels(&self) -> usize {
        self.batch * self.plane()
    }

    /// Values of the tensor.
    pub fn len(&self) -> usize {
        self.batch * self.channels * self.plane()
    }

    /// Whether it holds no value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The same batch and plane with another channel count.
    pub fn with_channels(self, channels: usize) -> Dims {
        Dims { channels, ..self }
    }

    /// The same batch and channels at another resolution.
    pub fn with_plane(self, height: usize, width: usize) -> Dims {
        Dims {
            height,
            width,
            ..self
        }
    }

    /// Offset of plane `(n, c)`.
    pub fn plane_offset(&self, n: usize, c: usize) -> usize {
        (n * self.channels + c) * self.plane()
    }

    /// `[B, C, H, W]` for messages.
    pub fn describe(&self) -> String {
        format!(
            "[{}, {}, {}, {}]",
            self.batch, self.channels, self.height, self.width
        )
    }
}

/// Refuses a slice whose length is not `expected` ([`Error::ShapeMismatch`] naming `what`).
pub fn check_len(what: &str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        return Ok(());
    }
    Err(Error::ShapeMismatch {
        what: what.to_string(),
        expected: format!("{expected} values"),
        found: format!("{found} values"),
    })
}
