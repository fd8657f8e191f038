//! The convolution algorithms, in one list: the tuner times and the planner chooses among these. A
//! new variant is one file implementing `ConvAlgorithm` and one line here.

use crate::gpu::conv::algorithm::{ConvAlgorithm, ConvEnv, WeightLayout};
use crate::gpu::conv::family::ConvShader;
use crate::model::shape::ConvShape;
use crate::gpu::conv::variant::ConvVariant;
use crate::error::Result;
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::device::precision::Precision;
use crate::gpu::GpuContext;

/// Every algorithm, in the order the tuner times them.
pub(crate) static ALGORITHMS: &[&dyn ConvAlgorithm] = &[
    &crate::gpu::conv::algo::direct::WIDE,
    &crate::gpu::conv::algo::direct::HALF,
    &crate::gpu::conv::algo::direct::QUARTER,
    &crate::gpu::conv::algo::direct::TALL,
    &crate::gpu::conv::algo::winograd2::FUSED,
    &crate::gpu::conv::algo::winograd2::REGISTERS,
    &crate::gpu::conv::algo::winograd2::F16_ARITHMETIC,
    &crate::gpu::conv::algo::coop::COOP,
    &crate::gpu::conv::algo::winograd4::GEMM,
    &crate::gpu::conv::algo::subgroup::SUBGROUP,
    &crate::gpu::conv::algo::winograd4_subgroup::WINOGRAD4_SUBGROUP,
];

impl Kernel {
    /// Every kernel the library compiles: the convolutions of every algorithm's shader families (in
    /// registry order), then the rest (here, not in `kernels.rs`, because it walks [`ALGORITHMS`]).
    pub fn all() -> Vec<Kernel> {
        let mut out: Vec<Kernel> = ALGORITHMS
            .iter()
            .flat_map(|a| a.shaders())
            .flat_map(|f| f.all().into_iter().map(move |p| ConvShader::new(f, p)))
            .map(Kernel::Conv)
            .collect();
        out.extend(Kernel::all_but_conv());
        out
    }
}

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
    use crate::gpu::conv::interface::DirectTile;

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

    #[test]
    fn every_shader_family_is_owned_once_and_its_kernels_are_distinct() {
        let families: Vec<&str> = ALGORITHMS
            .iter()
            .flat_map(|a| a.shaders())
            .map(|f| f.key())
            .collect();
        for (i, key) in families.iter().enumerate() {
            assert!(!families[..i].contains(key), "family {key} listed twice");
        }
        let all = Kernel::all();
        let labels: std::collections::HashSet<String> = all.iter().map(Kernel::label).collect();
        assert_eq!(labels.len(), all.len(), "two kernels share a pipeline label");
        // Every kernel an algorithm dispatches is in the set (f32 and f16, every shape it computes).
        let ctx_free_kernels = [
            crate::gpu::conv::algo::direct::kernel(DirectTile::Tall, Precision::F16, true, 3, 2),
            crate::gpu::conv::algo::winograd4::input_kernel(Precision::F16),
            crate::gpu::conv::algo::winograd4::output_kernel(Precision::F32),
        ];
        for k in ctx_free_kernels {
            assert!(all.contains(&k), "{k:?} missing from Kernel::all");
        }
    }

    /// The names exported plans carry are those of when each conv kernel was a variant of `Kernel`
    /// (its derived `Debug`), so that a plan exported before the families reads the same.
    #[test]
    fn conv_kernels_keep_their_exported_names() {
        use crate::gpu::conv::algo::{coop, direct, winograd4};
        let names = [
            (
                direct::kernel(DirectTile::Wide, Precision::F32, false, 1, 1),
                "Conv { size: 1, stride: 1, precision: F32, checked: false, tile: Wide }",
            ),
            (
                direct::kernel(DirectTile::Tall, Precision::F16, true, 3, 2),
                "Conv { size: 3, stride: 2, precision: F16, checked: true, tile: Tall }",
            ),
            (
                coop::coop_kernel(Precision::F16, 64, true, 3, 1),
                "ConvCoop { size: 3, stride: 1, precision: F16, subgroup: 64, emulated: true }",
            ),
            (winograd4::output_kernel(Precision::F16), "WinogradF4Output(F16)"),
            (Kernel::PackInput(Precision::F32), "PackInput(F32)"),
            (Kernel::NlaX80, "NlaX80"),
        ];
        for (kernel, name) in names {
            assert_eq!(format!("{kernel:?}"), name);
        }
    }

    #[test]
    fn the_prelude_sets_precision_and_scratch_types() {
        let f16 = crate::gpu::conv::algo::winograd4::input_kernel(Precision::F16).source();
        assert!(f16.starts_with("enable f16;\n"));
        assert!(f16.contains(
            "alias ActVec = vec4<f16>;\nalias InVec = ActVec;\nalias OutVec = vec4<f32>;\n"
        ));
        let coop = crate::gpu::conv::algo::coop::coop_kernel(Precision::F32, 32, false, 1, 1).source();
        assert!(coop.starts_with("enable f16;\nenable wgpu_cooperative_matrix;\n// Generated"));
        assert!(!Kernel::Knn.source().contains("alias ActVec"));
    }
}
