//! GPU twin of [`crate::stages::postprocess`]: a label per point from the 2-D prediction, one invocation per
//! point (`shaders/nla.wgsl` for NLA and "none", `shaders/knn.wgsl` for KNN).
//!
//! Every input is a GPU buffer, so the stage follows the projection and the network's argmax in the same
//! command encoder without a round trip: per point the pixel (`py·W + px`, `u32::MAX` when not projected,
//! as `GpuProjector::pixel_buffer` holds it) and the depth, per pixel the range image (−1 empty) and the
//! predicted learning class. The labels are bit-identical to the CPU reference: NLA's ×80 range image is
//! computed in integer arithmetic (`x80` in the shader), and each rounded f32 operation goes through an
//! opaque identity so that no driver can fuse it.
//!
//! Usage: [`GpuPostProcess::new`] once per image size (pipelines, the KNN weight table), then
//! [`GpuPostProcess::prepare`] once per set of buffers (bind groups and the uniform), then per frame
//! play its steps ([`FrameStage::frame_steps`], as the segmenter does) or, inside an application's
//! pass, [`PostCall::set_points`] and [`PostCall::encode`]. [`run_on_gpu`] does all of it for data in
//! CPU memory.

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::gpu::device::dispatch::{
    BufferCategory, FrameListing, FrameStep, FrameValue, Prepared, Workgroups,
};
use crate::gpu::device::player::{play_dispatches, FrameInputs, FrameSources, FrameStage};
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::{GpuContext, Region};
use crate::stages::postprocess::{inv_gaussian, KnnParams, PostInput, PostProcess};
use crate::stages::projection::{Projection, NOT_PROJECTED};

/// Most neighbours the KNN kernel lets one point vote with (generated into `shaders/knn.wgsl` as
/// `MAX_K`).
pub use crate::gpu::shader::kernels::GPU_MAX_KNN_K;

/// The kernels of one post-processing method.
#[derive(Debug)]
enum Kernels {
    /// `none` (mode 0) or NLA (mode 1, with the ×80 pre-pass).
    Nla {
        /// With the ×80 pre-pass (NLA).
        x80: bool,
    },
    /// KNN with its (1 − G) table.
    Knn {
        inv_gauss: wgpu::Buffer,
        params: KnnParams,
    },
}

/// Post-processing pipelines for one image size and method; make once, [`prepare`](Self::prepare) per
/// set of buffers.
#[derive(Debug)]
pub struct GpuPostProcess {
    post: PostProcess,
    height: usize,
    width: usize,
    classes: usize,
    kernels: Kernels,
}

/// One prepared post-processing call: bind groups and uniform made, ready to encode every frame.
#[derive(Debug)]
pub struct PostCall {
    /// The scope whose registry holds the uniform (the steps name it).
    ctx: GpuContext,
    dispatches: Vec<Prepared>,
    uniform: wgpu::Buffer,
    capacity: usize,
    range_x80: Option<wgpu::Buffer>,
}

/// Refuses a buffer that is not a storage buffer or is smaller than `elems` 4-byte values.
fn check_buffer(name: &str, b: &wgpu::Buffer, elems: usize) -> Result<()> {
    if !b.usage().contains(wgpu::BufferUsages::STORAGE) {
        return Err(Error::InvalidSetting(format!(
            "post-processing: the {name} buffer lacks STORAGE usage"
        )));
    }
    let need = 4 * elems as u64;
    if b.size() < need {
        return Err(Error::InvalidSetting(format!(
            "post-processing: the {name} buffer has {} bytes, needs {need}",
            b.size()
        )));
    }
    Ok(())
}

fn to_u32(what: &str, v: usize) -> Result<u32> {
    u32::try_from(v)
        .ok()
        .filter(|&v| v != u32::MAX)
        .ok_or_else(|| Error::InvalidSetting(format!("post-processing: {what} {v} is too large")))
}

/// The KNN kernel and its (1 − G) table; refuses what the GPU kernel cannot do.
fn knn_kernels(ctx: &GpuContext, p: &KnnParams, classes: usize) -> Result<Kernels> {
    if p.k > GPU_MAX_KNN_K {
        return Err(Error::InvalidSetting(format!(
            "KNN post-processing on the GPU takes k ≤ {GPU_MAX_KNN_K}, got {}",
            p.k
        )));
    }
    if classes == 0 {
        return Err(Error::InvalidSetting(
            "KNN post-processing needs at least one class".to_string(),
        ));
    }
    to_u32("class count", classes)?;
    let table = inv_gaussian(p.search, p.sigma);
    let inv_gauss = ctx.create_buffer_init(
        "fidnet knn 1-G",
        bytemuck::cast_slice(&table),
        wgpu::BufferUsages::STORAGE,
        BufferCategory::PostProcessing,
    );
    ctx.kernel(Kernel::Knn)?;
    Ok(Kernels::Knn {
        inv_gauss,
        params: *p,
    })
}

/// The caller's buffers one [`PostCall`] binds (see [`GpuPostProcess::prepare`]).
#[derive(Clone, Copy, Debug)]
pub struct PostBuffers<'a> {
    /// u32 per point: `py·W + px`, `u32::MAX` when not projected.
    pub pixel: &'a wgpu::Buffer,
    /// f32 depth per point.
    pub unproj_range: &'a wgpu::Buffer,
    /// The range image (f32, −1 empty).
    pub range: &'a wgpu::Buffer,
    /// The predicted learning class per pixel (u32).
    pub pred: &'a wgpu::Buffer,
    /// Receives one u32 label per point; must not alias the inputs.
    pub out_labels: &'a wgpu::Buffer,
}

impl<'a> PostBuffers<'a> {
    /// The bindings NLA and KNN share, by name, with the uniform `params`.
    fn common(&self, params: &'a wgpu::Buffer) -> Vec<(&'static str, &'a wgpu::Buffer)> {
        vec![
            ("params", params),
            ("pixel", self.pixel),
            ("unproj", self.unproj_range),
            ("range_img", self.range),
            ("labels", self.out_labels),
        ]
    }
}

/// `Params` of `nla.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NlaParams {
    n_points: u32,
    width: u32,
    height: u32,
    mode: u32,
    row_len: u32,
    row_len_pix: u32,
    n_pixels: u32,
    zero: u32,
}

/// `Params` of `knn.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct KnnGpuParams {
    n_points: u32,
    width: u32,
    height: u32,
    search: u32,
    k: u32,
    classes: u32,
    use_cutoff: u32,
    cutoff: f32,
    row_len: u32,
    zero: u32,
    _pad0: u32,
    _pad1: u32,
}

crate::gpu::shader::host_struct::host_struct!(
    nla_layout,
    NlaParams {
        n_points,
        width,
        height,
        mode,
        row_len,
        row_len_pix,
        n_pixels,
        zero
    }
);
crate::gpu::shader::host_struct::host_struct!(
    knn_layout,
    KnnGpuParams {
        n_points,
        width,
        height,
        search,
        k,
        classes,
        use_cutoff,
        cutoff,
        row_len,
        zero,
        _pad0,
        _pad1
    }
);

impl GpuPostProcess {
    /// Compiles the kernels of `post` for a `height × width` image and `classes` learning classes (used
    /// by KNN: its invalid class is `classes`). Refuses invalid KNN parameters and, on the GPU only,
    /// `k` > [`GPU_MAX_KNN_K`].
    pub fn new(
        ctx: &GpuContext,
        post: &PostProcess,
        height: usize,
        width: usize,
        classes: usize,
    ) -> Result<GpuPostProcess> {
        post.validate()?;
        if height == 0 || width == 0 {
            return Err(Error::InvalidSetting(
                "post-processing: empty image".to_string(),
            ));
        }
        to_u32("pixel count", height * width)?;
        let kernels = match post {
            PostProcess::None | PostProcess::Nla => {
                let x80 = matches!(post, PostProcess::Nla);
                ctx.kernel(Kernel::Nla)?;
                if x80 {
                    ctx.kernel(Kernel::NlaX80)?;
                }
                Kernels::Nla { x80 }
            }
            PostProcess::Knn(p) => knn_kernels(ctx, p, classes)?,
        };
        Ok(GpuPostProcess {
            post: *post,
            height,
            width,
            classes,
            kernels,
        })
    }

    /// The method these kernels implement.
    pub fn method(&self) -> &PostProcess {
        &self.post
    }

    /// Binds the caller's buffers for frames of up to `n_points_capacity` points and creates the uniform
    /// (its point count starts at the capacity; change it with [`PostCall::set_points`]).
    ///
    /// `pixel` (u32 per point: `py·W + px`, `u32::MAX` when not projected) and `unproj_range` (f32 per
    /// point) need `n_points_capacity` values, `range` (f32, −1 empty) and `pred` (u32 learning class)
    /// H·W, and `out_labels` receives one u32 label per point. All need STORAGE usage; `out_labels` must
    /// not alias the inputs. NLA also allocates its ×80 range image here.
    pub fn prepare(
        &self,
        ctx: &GpuContext,
        bufs: &PostBuffers<'_>,
        n_points_capacity: usize,
    ) -> Result<PostCall> {
        let hw = self.height * self.width;
        let cap = n_points_capacity;
        // The call's steps name its uniform by registry id.
        let ctx = &ctx.with_registry();
        to_u32("point capacity", cap)?;
        check_buffer("pixel", bufs.pixel, cap)?;
        check_buffer("unproj_range", bufs.unproj_range, cap)?;
        check_buffer("out_labels", bufs.out_labels, cap)?;
        check_buffer("range", bufs.range, hw)?;
        check_buffer("pred", bufs.pred, hw)?;
        match &self.kernels {
            Kernels::Nla { x80 } => self.prepare_nla(ctx, bufs, cap, *x80),
            Kernels::Knn { inv_gauss, params } => {
                self.prepare_knn(ctx, bufs, cap, inv_gauss, params)
            }
        }
    }

    /// The ×80 pre-pass (NLA) over the pixels, then the per-point pass. Both dispatches cover the
    /// capacity; the kernels stop at the frame's `n_points`, the uniform's first word.
    fn prepare_nla(
        &self,
        ctx: &GpuContext,
        b: &PostBuffers<'_>,
        cap: usize,
        x80: bool,
    ) -> Result<PostCall> {
        let hw = self.height * self.width;
        let (points, pixels) = (Workgroups::invocations(cap), Workgroups::invocations(hw));
        let params = NlaParams {
            n_points: cap as u32,
            width: self.width as u32,
            height: self.height as u32,
            mode: x80 as u32,
            row_len: points.row_len(0),
            row_len_pix: pixels.row_len(0),
            n_pixels: hw as u32,
            zero: 0,
        };
        let uniform = uniform(ctx, "fidnet nla params", &params);
        let mut dispatches = vec![];
        let scratch = match x80 {
            true => {
                let buf = ctx.storage(
                    "fidnet nla range80",
                    4 * hw as u64,
                    BufferCategory::PostProcessing,
                );
                dispatches.push(ctx.prepare(
                    Kernel::NlaX80,
                    &[
                        ("params", Region::whole(&uniform)),
                        ("range_img", Region::whole(b.range)),
                        ("range80_out", Region::whole(&buf)),
                    ],
                    pixels,
                )?);
                Some(buf)
            }
            false => None,
        };
        // `none` never reads the ×80 image; the original one stands in for the binding.
        let range80 = scratch.as_ref().unwrap_or(b.range);
        let mut named = b.common(&uniform);
        named.extend([("range80", range80), ("pred", b.pred)]);
        dispatches.push(ctx.prepare(Kernel::Nla, &whole(&named), points)?);
        Ok(PostCall {
            ctx: ctx.clone(),
            dispatches,
            uniform,
            capacity: cap,
            range_x80: scratch,
        })
    }

    /// The one per-point KNN pass.
    fn prepare_knn(
        &self,
        ctx: &GpuContext,
        b: &PostBuffers<'_>,
        cap: usize,
        inv_gauss: &wgpu::Buffer,
        p: &KnnParams,
    ) -> Result<PostCall> {
        let points = Workgroups::invocations(cap);
        let params = KnnGpuParams {
            n_points: cap as u32,
            width: self.width as u32,
            height: self.height as u32,
            search: p.search as u32,
            k: p.k as u32,
            classes: self.classes as u32,
            use_cutoff: (p.cutoff > 0.0) as u32,
            cutoff: p.cutoff,
            row_len: points.row_len(0),
            zero: 0,
            _pad0: 0,
            _pad1: 0,
        };
        let uniform = uniform(ctx, "fidnet knn params", &params);
        let mut named = b.common(&uniform);
        named.extend([("pred", b.pred), ("inv_gauss", inv_gauss)]);
        Ok(PostCall {
            ctx: ctx.clone(),
            dispatches: vec![ctx.prepare(Kernel::Knn, &whole(&named), points)?],
            uniform,
            capacity: cap,
            range_x80: None,
        })
    }
}

/// Named whole buffers as named regions.
fn whole<'a>(named: &[(&'static str, &'a wgpu::Buffer)]) -> Vec<(&'static str, Region<'a>)> {
    named.iter().map(|&(n, b)| (n, Region::whole(b))).collect()
}

/// A uniform buffer (with COPY_DST: [`PostCall::set_points`] rewrites the point count).
fn uniform<T: Pod>(ctx: &GpuContext, label: &str, params: &T) -> wgpu::Buffer {
    let usage = wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST;
    ctx.create_buffer_init(
        label,
        bytemuck::bytes_of(params),
        usage,
        BufferCategory::Uniforms,
    )
}

impl PostCall {
    /// Records the dispatches of the call's pass step (NLA: the ×80 range image, then the
    /// per-point pass; otherwise one pass) into an application's pass, after the passes that write
    /// its inputs (wgpu orders dispatches within a pass); the point count is
    /// [`PostCall::set_points`]'s.
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        play_dispatches(pass, &self.dispatches, 0);
    }

    /// Sets the number of points of the next frames (≤ the capacity): the kernels write labels
    /// `0..n` only. Written with `Queue::write_buffer`, so it takes effect at the next submit.
    pub fn set_points(&self, queue: &wgpu::Queue, n: usize) -> Result<()> {
        if n > self.capacity {
            return Err(Error::InvalidSetting(format!(
                "post-processing: {n} points exceed the prepared capacity {}",
                self.capacity
            )));
        }
        queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&(n as u32)));
        Ok(())
    }

    /// The point capacity the call was prepared for.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// NLA's ×80 range image (`f32(f32(r/80)·80)`, H×W; COPY_SRC, for checks), `None` for other methods.
    pub fn range_x80(&self) -> Option<&wgpu::Buffer> {
        self.range_x80.as_ref()
    }
}

impl FrameStage for PostCall {
    /// The point count written at the uniform's first word, then one pass (it reads no points:
    /// `sources` is unused).
    fn frame_steps(&self, _sources: &FrameSources<'_>) -> Result<Vec<FrameStep>> {
        Ok(vec![
            FrameStep::Write {
                buffer: self.ctx.buffer_id(&self.uniform),
                label: "post-processing params".into(),
                offset: 0,
                value: FrameValue::PointCount,
            },
            FrameStep::Pass {
                label: "fidnet post-processing".into(),
                dispatches: self.dispatches.clone(),
            },
        ])
    }
}

/// Uploads `projection` and the 2-D prediction `pred` (H×W learning classes), runs `post` on the GPU and
/// reads back a label per point (points left out get 0), as [`crate::stages::postprocess::assign`] computes it.
pub fn run_on_gpu(
    ctx: &GpuContext,
    post: &PostProcess,
    projection: &Projection,
    pred: &[u32],
    classes: usize,
) -> Result<Vec<u32>> {
    let p = projection;
    let hw = p.height * p.width;
    if pred.len() != hw {
        return Err(Error::InvalidSetting(format!(
            "post-processing: prediction has {} labels, the image {}×{}",
            pred.len(),
            p.height,
            p.width
        )));
    }
    // Same checks as the CPU (consistent lengths, points inside the image).
    PostInput::new(p.height, p.width, &p.range, &p.px, &p.py, &p.unproj_range)?;
    let kernels = GpuPostProcess::new(ctx, post, p.height, p.width, classes)?;
    let n = p.px.len();
    if n == 0 {
        return Ok(vec![]);
    }
    let pixel: Vec<u32> =
        p.px.iter()
            .zip(&p.py)
            .map(|(&x, &y)| {
                if x == NOT_PROJECTED || y == NOT_PROJECTED {
                    u32::MAX
                } else {
                    y * p.width as u32 + x
                }
            })
            .collect();
    let upload =
        |label: &str, bytes: &[u8]| ctx.buffer_init(label, bytes, wgpu::BufferUsages::STORAGE);
    let pixel_b = upload("fidnet post pixel", bytemuck::cast_slice(&pixel));
    let unproj_b = upload(
        "fidnet post unproj_range",
        bytemuck::cast_slice(&p.unproj_range),
    );
    let range_b = upload("fidnet post range", bytemuck::cast_slice(&p.range));
    let pred_b = upload("fidnet post pred", bytemuck::cast_slice(pred));
    let out = ctx.storage_buffer(
        "fidnet post labels",
        4 * n as u64,
        wgpu::BufferUsages::empty(),
    );
    let bufs = PostBuffers {
        pixel: &pixel_b,
        unproj_range: &unproj_b,
        range: &range_b,
        pred: &pred_b,
        out_labels: &out,
    };
    let call = kernels.prepare(ctx, &bufs, n)?;
    let listing = FrameListing::of_stage(&call.ctx, &call, &FrameSources::default())?;
    let mut enc = ctx.encoder("fidnet post");
    let inputs = FrameInputs {
        n_points: n as u32,
        ..FrameInputs::default()
    };
    listing.record(&call.ctx, &mut enc, &inputs)?;
    ctx.queue.submit(Some(enc.finish()));
    ctx.read_buffer(&out, 0, 4 * n as u64)
}
