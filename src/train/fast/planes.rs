//! The training's planar `[batch][channels][h][w]` f32 tensors as the fast convolutions read them
//! (a leaf).

/// A batch of planar images.
#[derive(Clone, Copy, Debug)]
pub struct Planes<'a> {
    /// `[batch][channels][h][w]`.
    pub data: &'a [f32],
    /// Images.
    pub batch: usize,
    /// Channels.
    pub channels: usize,
    /// Rows.
    pub h: usize,
    /// Columns.
    pub w: usize,
}

impl Planes<'_> {
    /// Values of one plane (`h · w`).
    pub(super) fn plane(&self) -> usize {
        self.h * self.w
    }

    /// Row `y` of channel `c` of image `n`.
    pub(super) fn row(&self, n: usize, c: usize, y: usize) -> &[f32] {
        let start = ((n * self.channels + c) * self.h + y) * self.w;
        &self.data[start..start + self.w]
    }
}
