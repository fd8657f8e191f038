//! GPU twin of [`crate::postprocess`]: a label per point from the 2-D prediction, one invocation per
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
//! [`PostCall::set_points`] and [`PostCall::encode`]. [`run_on_gpu`] does all of it for data in CPU memory.

use wgpu::util::DeviceExt;

use super::layers::grid_for;
use super::GpuContext;
use crate::error::{Error, Result};
use crate::postprocess::{inv_gaussian, KnnParams, PostInput, PostProcess};
use crate::projection::{Projection, NOT_PROJECTED};

const NLA_WGSL: &str = include_str!("../../shaders/nla.wgsl");
const KNN_WGSL: &str = include_str!("../../shaders/knn.wgsl");

/// Most neighbours the KNN kernel lets one point vote with (`MAX_K` in `shaders/knn.wgsl`).
pub const GPU_MAX_KNN_K: usize = 64;

/// The kernels of one post-processing method.
#[derive(Debug)]
enum Kernels {
    /// `none` (mode 0) or NLA (mode 1, with the ×80 pre-pass).
    Nla {
        main: wgpu::ComputePipeline,
        x80: Option<wgpu::ComputePipeline>,
    },
    /// KNN with its (1 − G) table.
    Knn {
        main: wgpu::ComputePipeline,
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
    dispatches: Vec<(wgpu::ComputePipeline, wgpu::BindGroup, [u32; 3])>,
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
                let m = ctx.shader("fidnet nla", NLA_WGSL);
                Kernels::Nla {
                    main: ctx.pipeline("fidnet nla", &m, "main", &[]),
                    x80: matches!(post, PostProcess::Nla)
                        .then(|| ctx.pipeline("fidnet nla x80", &m, "x80_image", &[])),
                }
            }
            PostProcess::Knn(p) => {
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
                let m = ctx.shader("fidnet knn", KNN_WGSL);
                let table = inv_gaussian(p.search, p.sigma);
                let inv_gauss = ctx
                    .device
                    .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                        label: Some("fidnet knn 1-G"),
                        contents: bytemuck::cast_slice(&table),
                        usage: wgpu::BufferUsages::STORAGE,
                    });
                Kernels::Knn {
                    main: ctx.pipeline("fidnet knn", &m, "main", &[]),
                    inv_gauss,
                    params: *p,
                }
            }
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
    #[allow(clippy::too_many_arguments)]
    pub fn prepare(
        &self,
        ctx: &GpuContext,
        pixel: &wgpu::Buffer,
        unproj_range: &wgpu::Buffer,
        range: &wgpu::Buffer,
        pred: &wgpu::Buffer,
        out_labels: &wgpu::Buffer,
        n_points_capacity: usize,
    ) -> Result<PostCall> {
        let hw = self.height * self.width;
        let cap = n_points_capacity;
        to_u32("point capacity", cap)?;
        check_buffer("pixel", pixel, cap)?;
        check_buffer("unproj_range", unproj_range, cap)?;
        check_buffer("out_labels", out_labels, cap)?;
        check_buffer("range", range, hw)?;
        check_buffer("pred", pred, hw)?;
        let (groups, row_len) = grid_for(cap);
        let (pix_groups, row_len_pix) = grid_for(hw);
        let (h, w) = (self.height as u32, self.width as u32);
        match &self.kernels {
            Kernels::Nla { main, x80 } => {
                let words = [
                    cap as u32,
                    w,
                    h,
                    x80.is_some() as u32,
                    row_len,
                    row_len_pix,
                    hw as u32,
                    0,
                ];
                let uniform = uniform(ctx, "fidnet nla params", &words);
                let mut dispatches = vec![];
                let scratch = x80.as_ref().map(|x80| {
                    let buf = ctx.storage_buffer(
                        "fidnet nla range80",
                        4 * hw as u64,
                        wgpu::BufferUsages::empty(),
                    );
                    let bg = ctx.bind_buffers_at(
                        "fidnet nla x80",
                        x80,
                        &[(0, &uniform), (3, range), (7, &buf)],
                    );
                    dispatches.push((x80.clone(), bg, pix_groups));
                    buf
                });
                // `none` never reads the ×80 image; the original one stands in for the binding.
                let range80 = scratch.as_ref().unwrap_or(range);
                let bg = ctx.bind_buffers_at(
                    "fidnet nla",
                    main,
                    &[
                        (0, &uniform),
                        (1, pixel),
                        (2, unproj_range),
                        (3, range),
                        (4, range80),
                        (5, pred),
                        (6, out_labels),
                    ],
                );
                dispatches.push((main.clone(), bg, groups));
                Ok(PostCall {
                    dispatches,
                    uniform,
                    capacity: cap,
                    range_x80: scratch,
                })
            }
            Kernels::Knn {
                main,
                inv_gauss,
                params,
            } => {
                let use_cutoff = params.cutoff > 0.0;
                let words = [
                    cap as u32,
                    w,
                    h,
                    params.search as u32,
                    params.k as u32,
                    self.classes as u32,
                    use_cutoff as u32,
                    params.cutoff.to_bits(),
                    row_len,
                    0,
                    0,
                    0,
                ];
                let uniform = uniform(ctx, "fidnet knn params", &words);
                let bg = ctx.bind_buffers_at(
                    "fidnet knn",
                    main,
                    &[
                        (0, &uniform),
                        (1, pixel),
                        (2, unproj_range),
                        (3, range),
                        (4, pred),
                        (5, inv_gauss),
                        (6, out_labels),
                    ],
                );
                Ok(PostCall {
                    dispatches: vec![(main.clone(), bg, groups)],
                    uniform,
                    capacity: cap,
                    range_x80: None,
                })
            }
        }
    }
}

fn uniform(ctx: &GpuContext, label: &str, words: &[u32]) -> wgpu::Buffer {
    ctx.device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::cast_slice(words),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
}

impl PostCall {
    /// Records the dispatches (NLA: the ×80 range image, then the per-point pass; otherwise one pass).
    /// Encode it after the passes that write its inputs; wgpu orders dispatches within a pass.
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        for (pipeline, bg, g) in &self.dispatches {
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, bg, &[]);
            pass.dispatch_workgroups(g[0], g[1], g[2]);
        }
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

/// Uploads `projection` and the 2-D prediction `pred` (H×W learning classes), runs `post` on the GPU and
/// reads back a label per point (points left out get 0), as [`crate::postprocess::assign`] computes it.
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
    let upload = |label: &str, bytes: &[u8]| {
        ctx.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage: wgpu::BufferUsages::STORAGE,
            })
    };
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
    let call = kernels.prepare(ctx, &pixel_b, &unproj_b, &range_b, &pred_b, &out, n)?;
    let mut enc = ctx
        .device
        .create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("fidnet post"),
        });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("fidnet post"),
            timestamp_writes: None,
        });
        call.encode(&mut pass);
    }
    ctx.queue.submit(Some(enc.finish()));
    ctx.read_buffer(&out, 0, 4 * n as u64)
}
