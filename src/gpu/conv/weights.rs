//! A layer's weights as the GPU holds them ([`ConvWeights`]: packed for one variant's layout, and the
//! bias), the packings of the direct and F(2×2) layouts, and the C4HW4 activation helpers.

use crate::gpu::conv::variant::ConvVariant;
use crate::error::Result;
use crate::gpu::device::dispatch::BufferCategory;
use crate::gpu::device::precision::Precision;
use crate::gpu::{GpuContext, Region};

/// Layer weights packed for one variant, and the bias.
///
/// The direct layout ([`pack_weights`]): a row-major matrix of `k²·⌈cin/4⌉·4` rows × `⌈cout/4⌉`
/// vec4 columns, row `(tap·⌈cin/4⌉ + ci/4)·4 + ci%4` (tap = ky·k + kx), column `co/4`, lane `co%4`;
/// zero for padding channels. The Winograd variants pack transformed weights (their files say how).
/// The bias is `⌈cout/4⌉` vec4 (zeros when the layer has none). Both are f32.
#[derive(Debug)]
pub struct ConvWeights {
    precision: Precision,
    variant: ConvVariant,
    cin: usize,
    cout: usize,
    kernel: usize,
    weights: wgpu::Buffer,
    bias: wgpu::Buffer,
}

/// One layer's weights as the network holds them (OIHW f32), for [`ConvWeights::upload_for`].
#[derive(Clone, Copy, Debug)]
pub struct LayerWeights<'a> {
    /// `[cout][cin][k][k]`.
    pub weight_oihw: &'a [f32],
    /// `[cout]`, or none.
    pub bias: Option<&'a [f32]>,
    /// Output channels.
    pub cout: usize,
    /// Input channels.
    pub cin: usize,
    /// Kernel size (1 or 3).
    pub kernel: usize,
}

impl ConvWeights {
    /// Uploads `packed` (the layout of `variant`) and `layer`'s bias.
    pub(crate) fn from_packed(
        ctx: &GpuContext,
        precision: Precision,
        variant: ConvVariant,
        layer: &LayerWeights<'_>,
        packed: &[f32],
    ) -> Result<Self> {
        let mut b = vec![0.0f32; layer.cout.div_ceil(4) * 4];
        if let Some(src) = layer.bias {
            b[..layer.cout].copy_from_slice(src);
        }
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let upload = |label, bytes: &[u8]| {
            ctx.create_buffer_init(label, bytes, usage, BufferCategory::Weights)
        };
        let weights = upload("conv weights", bytemuck::cast_slice(packed));
        let bias = upload("conv bias", bytemuck::cast_slice(&b));
        Ok(ConvWeights {
            precision,
            variant,
            cin: layer.cin,
            cout: layer.cout,
            kernel: layer.kernel,
            weights,
            bias,
        })
    }

    /// Input channels of the layer.
    pub fn cin(&self) -> usize {
        self.cin
    }

    /// Output channels of the layer.
    pub fn cout(&self) -> usize {
        self.cout
    }

    /// Kernel size (1 or 3).
    pub fn kernel(&self) -> usize {
        self.kernel
    }

    /// The activation precision these weights were uploaded for.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The kernel variant the weights are packed for.
    pub fn variant(&self) -> ConvVariant {
        self.variant
    }

    /// Bytes of the packed weights and the bias on the device.
    pub fn bytes(&self) -> u64 {
        self.weights.size() + self.bias.size()
    }

    /// The packed weights, as a binding.
    pub(crate) fn weights_region(&self) -> Region<'_> {
        Region::whole(&self.weights)
    }

    /// The bias, as a binding.
    pub(crate) fn bias_region(&self) -> Region<'_> {
        Region::whole(&self.bias)
    }
}

/// OIHW → the direct layout described at [`ConvWeights`] (as f32 values).
pub fn pack_weights(weight_oihw: &[f32], cout: usize, cin: usize, kernel: usize) -> Vec<f32> {
    let (cbw, cols) = (cin.div_ceil(4), cout.div_ceil(4) * 4);
    let taps = kernel * kernel;
    let mut packed = vec![0.0f32; taps * cbw * 4 * cols];
    for co in 0..cout {
        for ci in 0..cin {
            for tap in 0..taps {
                let row = (tap * cbw + ci / 4) * 4 + ci % 4;
                packed[row * cols + co] = weight_oihw[(co * cin + ci) * taps + tap];
            }
        }
    }
    packed
}

/// Planar `[C][H][W]` → C4HW4 (`[⌈C/4⌉][H][W][4]`, zero channels appended up to a multiple of 4).
pub fn to_blocked(chw: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    assert_eq!(chw.len(), c * h * w, "to_blocked: size");
    let hw = h * w;
    let mut out = vec![0.0f32; c.div_ceil(4) * hw * 4];
    for ch in 0..c {
        let (b, j) = (ch / 4, ch % 4);
        let plane = &chw[ch * hw..(ch + 1) * hw];
        for (p, &v) in plane.iter().enumerate() {
            out[(b * hw + p) * 4 + j] = v;
        }
    }
    out
}

/// C4HW4 → planar `[C][H][W]` (padding channels dropped).
pub fn from_blocked(blocked: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let hw = h * w;
    assert!(
        blocked.len() >= c.div_ceil(4) * hw * 4,
        "from_blocked: size"
    );
    let mut out = vec![0.0f32; c * hw];
    for ch in 0..c {
        let (b, j) = (ch / 4, ch % 4);
        for p in 0..hw {
            out[ch * hw + p] = blocked[(b * hw + p) * 4 + j];
        }
    }
    out
}

/// Bytes of a C4HW4 tensor of `c` channels (padded to a multiple of 4) and `h`×`w` pixels.
pub fn activation_bytes(precision: Precision, c: usize, h: usize, w: usize) -> u64 {
    (c.div_ceil(4) * h * w) as u64 * precision.element_bytes()
}

/// A storage buffer holding the C4HW4 data `blocked` (f32 values, converted for `precision`).
pub fn upload_blocked(
    ctx: &GpuContext,
    label: &str,
    precision: Precision,
    blocked: &[f32],
) -> wgpu::Buffer {
    let usage =
        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
    let bytes: Vec<u8> = match precision {
        Precision::F32 => bytemuck::cast_slice(blocked).to_vec(),
        Precision::F16 => {
            let h: Vec<half::f16> = blocked.iter().map(|&v| half::f16::from_f32(v)).collect();
            bytemuck::cast_slice(&h).to_vec()
        }
    };
    ctx.buffer_init(label, &bytes, usage)
}

/// Reads the first `floats` values (f32 or f16, returned as f32) of a C4HW4 buffer back.
pub fn read_blocked(
    ctx: &GpuContext,
    precision: Precision,
    buffer: &wgpu::Buffer,
    floats: usize,
) -> Result<Vec<f32>> {
    read_blocked_at(ctx, precision, buffer, 0, floats)
}

/// [`read_blocked`] from byte `offset` of `buffer`.
pub fn read_blocked_at(
    ctx: &GpuContext,
    precision: Precision,
    buffer: &wgpu::Buffer,
    offset: u64,
    floats: usize,
) -> Result<Vec<f32>> {
    match precision {
        Precision::F32 => ctx.read_buffer::<f32>(buffer, offset, floats as u64 * 4),
        Precision::F16 => {
            let h: Vec<half::f16> =
                ctx.read_buffer(buffer, offset, (floats as u64 * 2).next_multiple_of(4))?;
            Ok(h[..floats].iter().map(|v| v.to_f32()).collect())
        }
    }
}
