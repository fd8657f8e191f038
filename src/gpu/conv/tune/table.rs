//! What the context carries from `fidnet tune` to the network: the chosen [`ConvVariant`] per
//! [`TuneKey`] (a leaf next to the vocabulary it holds, so that the context does not import the
//! tuner).

use std::collections::HashMap;

use crate::model::shape::ConvShape;
use crate::gpu::conv::variant::ConvVariant;
use crate::gpu::device::precision::Precision;

/// One convolution as the tuner keys it: its shape (of the dispatch: a head input slice has its own
/// input channels) and the activation precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TuneKey {
    /// The convolution.
    pub conv: ConvShape,
    /// Activation storage.
    pub precision: Precision,
}

impl TuneKey {
    /// The cache key, e.g. `k3s1 128>128 64x2048 f32`.
    pub fn key(&self) -> String {
        let c = &self.conv;
        format!(
            "k{}s{} {}>{} {}x{} {}",
            c.kernel,
            c.stride,
            c.cin,
            c.cout,
            c.in_h,
            c.in_w,
            self.precision.name()
        )
    }
}

/// The chosen variant per shape key, for one adapter.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TuneTable {
    pub(crate) choices: HashMap<String, ConvVariant>,
}

impl TuneTable {
    /// The tuned variant of `shape`, if any.
    pub fn choose(&self, shape: &TuneKey) -> Option<ConvVariant> {
        self.choices.get(&shape.key()).copied()
    }

    /// Records `variant` for `shape`.
    pub fn insert(&mut self, shape: &TuneKey, variant: ConvVariant) {
        self.choices.insert(shape.key(), variant);
    }

    /// Whether no shape has a choice.
    pub fn is_empty(&self) -> bool {
        self.choices.is_empty()
    }
}
