//! The convolution algorithms, in one list: the tuner times and the planner chooses among these. A
//! new variant is one file implementing `ConvAlgorithm` and one line here.

use super::algorithm::{ConvAlgorithm, ConvEnv, WeightLayout};
use super::shape::ConvShape;
use super::variant::ConvVariant;
use crate::error::Result;
use crate::gpu::kernels::Kernel;
use crate::gpu::precision::Precision;
use crate::gpu::GpuContext;

/// Every algorithm, in the order the tuner times them.
pub(crate) static ALGORITHMS: &[&dyn ConvAlgorithm] = &[
    &super::direct::WIDE,
    &super::direct::HALF,
    &super::direct::QUARTER,
    &super::direct::TALL,
    &super::winograd2::FUSED,
    &super::winograd2::REGISTERS,
    &super::winograd2::F16_ARITHMETIC,
    &super::coop::COOP,
    &super::winograd4::GEMM,
    &super::subgroup::SUBGROUP,
    &super::winograd4_subgroup::WINOGRAD4_SUBGROUP,
];

impl ConvVariant {
    /// Every variant, in registry order.
    pub fn all() -> impl Iterator<Item = ConvVariant> {
        ALGORITHMS.iter().map(|a| a.variant())
    }

    /// The variant called `name`.
    pub fn from_name(name: &str) -> Option<ConvVariant> {
        Self::all().find(|v| v.name() == name)
    }

    /// Its algorithm.
    pub(crate) fn algorithm(self) -> &'static dyn ConvAlgorithm {
        let found = ALGORITHMS.iter().find(|a| a.variant() == self);
        // Variants are made only by the algorithms' files, each listed above (a unit test checks).
        *found.unwrap_or(&ALGORITHMS[0])
    }

    /// Whether the variant computes a `kernel`×`kernel` stride-`stride` convolution.
    pub fn supports(self, kernel: usize, stride: usize) -> bool {
        self.algorithm().supports(kernel, stride)
    }

    /// Whether the variant runs with `precision` activations.
    pub fn supports_precision(self, precision: Precision) -> bool {
        self.algorithm().supports_precision(precision)
    }

    /// Whether the variant computes `shape` with `precision` activations.
    pub fn computes(self, shape: &ConvShape, precision: Precision) -> bool {
        self.supports(shape.kernel, shape.stride) && self.supports_precision(precision)
    }

    /// Whether the variant runs on `ctx` with `precision` activations: the precision and the
    /// device's features allow it. Reads the context only; runs nothing on the device (the
    /// cooperative-matrix self-check runs on that variant's first call).
    pub fn available_on(self, ctx: &GpuContext, precision: Precision) -> bool {
        self.supports_precision(precision) && self.algorithm().runs_on(ctx)
    }

    /// Whether the tuner times the variant on `shape` (the 32-channel tile only on narrow layers).
    pub fn worth_timing(self, shape: &ConvShape) -> bool {
        self.algorithm().worth_timing(shape)
    }

    /// The kernels the variant's dispatches of a `kernel`×`kernel` stride-`stride` call run on
    /// `ctx` with `precision` activations, in order (without runtime checks).
    pub fn kernels(
        self,
        ctx: &GpuContext,
        precision: Precision,
        kernel: usize,
        stride: usize,
    ) -> Result<Vec<Kernel>> {
        let scratch = std::sync::OnceLock::new();
        let env = ConvEnv {
            ctx,
            precision,
            checked: false,
            scratch: &scratch,
        };
        self.algorithm().kernels(&env, kernel, stride)
    }

    /// Whether the variant reads the direct weight layout (`pack_weights`).
    pub fn direct_layout(self) -> bool {
        self.algorithm().layout() == WeightLayout::Direct
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_variant_is_registered_once_by_name() {
        let names: Vec<&str> = ConvVariant::all().map(ConvVariant::name).collect();
        for (i, n) in names.iter().enumerate() {
            assert!(!names[..i].contains(n), "{n} registered twice");
            assert_eq!(ConvVariant::from_name(n).map(ConvVariant::name), Some(*n));
        }
        assert_eq!(
            ConvVariant::Direct.algorithm().variant(),
            ConvVariant::Direct
        );
        assert_eq!(ConvVariant::from_name("no-such-kernel"), None);
    }
}
