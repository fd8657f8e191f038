//! [`ConvVariant`]: which convolution algorithm a layer runs, as a small value (a leaf: the tune
//! table and the context hold it without importing the algorithms). Each algorithm's file defines its
//! variant's constant (`ConvVariant::Direct`, ...); [`crate::gpu::conv::algorithms`] maps a variant to its
//! algorithm.

/// How a layer's convolution is computed: one of the algorithms of `registry::ALGORITHMS`,
/// named as in the tune cache and `bench --json`. Every variant computes the same function; they
/// differ in speed and rounding. The constants keep the spelling of the enum this replaced.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct ConvVariant(&'static str);

impl ConvVariant {
    /// The variant named `name` (only the algorithms' files make them, each its own).
    pub(crate) const fn named(name: &'static str) -> ConvVariant {
        ConvVariant(name)
    }

    /// The variant's name (tune cache, `bench --json`).
    pub fn name(self) -> &'static str {
        self.0
    }
}

impl std::fmt::Debug for ConvVariant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0)
    }
}
