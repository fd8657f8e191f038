//! A scan in CPU memory through the stage and everything read back ([`GpuProjector::run`], the
//! hole filling alone for tests).

use crate::error::{Error, Result};
use crate::io::scan::Scan;
use crate::stages::projection::{InputTensor, ProjectionStats, RowSource, NOT_PROJECTED};

use super::{own_write, GpuProjector};
use crate::gpu::device::dispatch::{FrameListing, FrameStep, FrameValue};
use crate::gpu::device::player::{FrameInputs, FrameSources, FrameStage};

/// Debug read-back of the hole-filling stage (for tests against [`crate::stages::projection::fill_nearest`]).
#[derive(Clone, Debug, PartialEq)]
pub struct GpuFillDebug {
    /// Seed label of every pixel (1-based row-major seed rank, 0 = no seed reached).
    pub labels: Vec<u32>,
    /// L1 distance to that seed (`i32::MAX` where none was reached).
    pub dist: Vec<u32>,
    /// `D[label − 1]`, the nearest-filled range before blurring.
    pub nearest: Vec<f32>,
    /// The 7×7 Gaussian of `nearest`.
    pub blurred: Vec<f32>,
}

/// What [`GpuProjector::run`] reads back: the fields of [`crate::stages::projection::Projection`] that the GPU
/// produces, plus the input tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuProjectionOutput {
    /// Image rows.
    pub height: usize,
    /// Image columns.
    pub width: usize,
    /// Depth of the winning point, −1 where empty (H×W, row-major).
    pub range: Vec<f32>,
    /// Original index of the winning point, −1 where empty.
    pub idx: Vec<i32>,
    /// `py·W + px` of every point (original order), [`NOT_PROJECTED`] if left out.
    pub pixel: Vec<u32>,
    /// Column of every point, [`NOT_PROJECTED`] if left out.
    pub px: Vec<u32>,
    /// Row of every point, [`NOT_PROJECTED`] if left out.
    pub py: Vec<u32>,
    /// Depth of every point; 0 for points left out.
    pub unproj_range: Vec<f32>,
    /// Counts, as the CPU reports them.
    pub stats: ProjectionStats,
    /// The network input, `[C][H][W]` (C = 8, or 5 without normals).
    pub input: InputTensor,
}

impl GpuProjector {
    /// Uploads `scan`, runs the stage and reads everything back (the GPU counterpart of
    /// `project` + `build_input`). Fails like [`crate::stages::projection::project`] on a scan with no
    /// projectable point, and when the scan has more points than the capacity.
    pub fn run(&self, scan: &Scan) -> Result<GpuProjectionOutput> {
        let _guard = self.run_lock.lock().unwrap_or_else(|p| p.into_inner());
        let n = scan.points.len();
        if n > self.capacity as usize {
            return Err(Error::Limit {
                what: format!("{}: points", scan.source.display()),
                limit: format!("the GPU projector's capacity of {}", self.capacity),
                found: n.to_string(),
            });
        }
        let rings = RowSource::resolve(scan, &self.sensor)?.ring_u32(n);
        let mut steps = vec![own_write(&self.ctx, &self.b.points, FrameValue::Points)];
        if rings.is_some() {
            steps.push(own_write(&self.ctx, &self.b.rings, FrameValue::Rings));
        }
        let sources = FrameSources {
            points: None,
            rings: rings.is_some().then_some(&self.b.rings),
        };
        steps.extend(self.frame_steps(&sources)?);
        let inputs = FrameInputs {
            n_points: n as u32,
            points: Some(&scan.points),
            rings: rings.as_deref(),
            timestamps: None,
        };
        let mut enc = self.ctx.encoder("fidnet projection");
        FrameListing::new(&self.ctx, steps).record(&self.ctx, &mut enc, &inputs)?;
        let (offsets, bytes) = self.copy_outputs(&mut enc, n as u64);
        self.ctx.queue.submit(Some(enc.finish()));
        let words: Vec<u32> = self.ctx.map_and_read(&self.b.staging, bytes)?;
        self.unpack(scan, &words, &offsets)
    }

    /// Copies pixel, unproj_range, range, idx and the input into the staging buffer; returns their
    /// word offsets there and the bytes copied.
    fn copy_outputs(&self, enc: &mut wgpu::CommandEncoder, n: u64) -> ([usize; 5], u64) {
        let hw = (self.height * self.width) as u64;
        let c = self.channels() as u64;
        let b = &self.b;
        let mut off = 0u64;
        let mut offsets = [0; 5];
        let parts = [
            (&b.pixel, n * 4),
            (&b.unproj, n * 4),
            (&b.range, hw * 4),
            (&b.idx, hw * 4),
            (&b.input, c * hw * 4),
        ];
        for (k, (buf, bytes)) in parts.into_iter().enumerate() {
            if bytes > 0 {
                enc.copy_buffer_to_buffer(buf, 0, &b.staging, off, bytes);
            }
            offsets[k] = off as usize / 4;
            off += bytes;
        }
        (offsets, off)
    }

    /// The read-back words as the stage's output.
    fn unpack(
        &self,
        scan: &Scan,
        words: &[u32],
        offsets: &[usize; 5],
    ) -> Result<GpuProjectionOutput> {
        let n = scan.points.len();
        let (hw, c) = ((self.height * self.width) as usize, self.channels());
        let f32s =
            |a: usize, len: usize| bytemuck::cast_slice::<u32, f32>(&words[a..a + len]).to_vec();
        let pixel = words[offsets[0]..offsets[0] + n].to_vec();
        let idx: Vec<i32> = bytemuck::cast_slice(&words[offsets[3]..offsets[3] + hw]).to_vec();
        let w = self.width;
        let split = |f: fn(u32, u32) -> u32| -> Vec<u32> {
            pixel
                .iter()
                .map(|&p| if p == NOT_PROJECTED { p } else { f(p, w) })
                .collect()
        };
        let (px, py) = (split(|p, w| p % w), split(|p, w| p / w));
        let not_projected = pixel.iter().filter(|&&p| p == NOT_PROJECTED).count();
        let filled = idx.iter().filter(|&&i| i >= 0).count();
        if filled == 0 {
            return Err(Error::UnusableScan {
                path: scan.source.clone(),
                msg: format!("none of its {n} points can be projected"),
            });
        }
        Ok(GpuProjectionOutput {
            height: self.height as usize,
            width: self.width as usize,
            range: f32s(offsets[2], hw),
            idx,
            pixel,
            px,
            py,
            unproj_range: f32s(offsets[1], n),
            stats: ProjectionStats {
                points: n,
                not_projected,
                filled_pixels: filled,
                shared: n - not_projected - filled,
            },
            input: InputTensor {
                channels: c,
                height: self.height as usize,
                width: self.width as usize,
                data: f32s(offsets[4], c * hw),
            },
        })
    }

    /// Reads back the hole-filling buffers of the last frame (labels, distances, nearest fill, blur).
    pub fn read_fill(&self) -> Result<GpuFillDebug> {
        let st = self.stage.as_ref().ok_or_else(|| {
            Error::InvalidSetting(
                "this GPU projector was built without normals (no hole filling)".into(),
            )
        })?;
        let bytes = (self.height * self.width) as u64 * 4;
        Ok(GpuFillDebug {
            labels: self.ctx.read_buffer(&st.f.labels, 0, bytes)?,
            dist: self.ctx.read_buffer(&st.f.dist, 0, bytes)?,
            nearest: self.ctx.read_buffer(&st.f.nearest, 0, bytes)?,
            blurred: self.ctx.read_buffer(&st.f.blurred, 0, bytes)?,
        })
    }

    /// Runs only the hole filling and blur on a given H×W range image (−1 = empty) and reads them back:
    /// the GPU counterpart of [`crate::stages::projection::fill_nearest`] + [`crate::stages::projection::gaussian_blur_7`],
    /// for tests on hand-made images. Overwrites the projector's range image.
    pub fn run_fill(&self, range: &[f32]) -> Result<GpuFillDebug> {
        let _guard = self.run_lock.lock().unwrap_or_else(|p| p.into_inner());
        let st = self.stage.as_ref().ok_or_else(|| {
            Error::InvalidSetting(
                "this GPU projector was built without normals (no hole filling)".into(),
            )
        })?;
        let hw = (self.height * self.width) as usize;
        if range.len() != hw {
            return Err(Error::InvalidSetting(format!(
                "range image has {} values, the projector's image {hw}",
                range.len()
            )));
        }
        let bytes = |b: &[u8]| FrameValue::Bytes(b.to_vec());
        let steps = vec![
            own_write(&self.ctx, &self.b.range, bytes(bytemuck::cast_slice(range))),
            own_write(
                &self.ctx,
                &self.b.params,
                bytes(bytemuck::bytes_of(&self.base_params)),
            ),
            FrameStep::Pass {
                label: "fidnet fill".into(),
                dispatches: st.passes.clone(),
            },
        ];
        let mut enc = self.ctx.encoder("fidnet fill");
        FrameListing::new(&self.ctx, steps).record(&self.ctx, &mut enc, &FrameInputs::default())?;
        self.ctx.queue.submit(Some(enc.finish()));
        drop(_guard);
        self.read_fill()
    }
}
