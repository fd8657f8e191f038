//! How activations are stored on the GPU: the one vocabulary word every GPU module shares (a leaf:
//! it imports nothing from `gpu`).

/// How activations are stored on the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Precision {
    /// `vec4<f32>` activations.
    F32,
    /// `vec4<f16>` activations (needs `Features::SHADER_F16`); products and sums are still f32, and
    /// weights and bias stay f32 (they are small and read from cache, so f16 would only cost
    /// accuracy). Partial sums between accumulate calls are rounded to f16.
    F16,
}

impl Precision {
    /// Bytes of one stored element (a vec4 of 4 channels of one pixel).
    pub fn element_bytes(self) -> u64 {
        match self {
            Precision::F32 => 16,
            Precision::F16 => 8,
        }
    }

    /// `f32` or `f16` (tune cache keys, labels).
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F16 => "f16",
        }
    }

    /// The WGSL vector type of one stored element.
    pub fn wgsl_vec4(self) -> &'static str {
        match self {
            Precision::F32 => "vec4<f32>",
            Precision::F16 => "vec4<f16>",
        }
    }
}
