//! The one dispatch path of the GPU executor, and the buffer registry.
//!
//! * Every buffer of a frame is created through [`GpuContext::create_buffer`] /
//!   [`GpuContext::create_buffer_init`] (or the older helpers, which file under the registry's current
//!   default category, see [`GpuContext::in_category`]). The registry records its label, allocated
//!   size, usage and [`BufferCategory`], and gives it a [`BufferId`]; `bench` reads it for the memory
//!   figure, and with recording on ([`GpuContext::with_recording`]) it also keeps the initial bytes of
//!   buffers created with contents, so a frame can be exported.
//! * Every compute dispatch is a [`Prepared`], made only by [`GpuContext::prepare`]: it looks the
//!   pipeline up in the pipeline cache, binds the named regions, and folds the workgroup grid by the
//!   one rule of [`fold`].
//! * A frame is an ordered list of [`FrameStep`]s (passes of prepared dispatches, copies, clears and
//!   per-frame queue writes whose values are symbols such as the point count), which is both what the
//!   executor records and what `fidnet bench --list-dispatches` prints.

use std::fmt::Write as _;
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::shader::kernels::{Kernel, WORKGROUP};
use crate::gpu::{GpuContext, Region};

pub use crate::gpu::device::buffers::{BufferCategory, BufferEntry, BufferId, BufferRegistry};

/// How many workgroups a dispatch runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Workgroups {
    /// Exactly these counts (per-row or single-workgroup kernels).
    Fixed([u32; 3]),
    /// One invocation per element of `n` elements, `group` invocations per workgroup, folded by
    /// [`fold`]. The kernel linearises `gid.y · (num_workgroups.x · group) + gid.x` (the row length
    /// is also [`Workgroups::row_len`]).
    Invocations {
        /// Elements (≥ 0; 0 still runs one workgroup).
        n: u64,
        /// Invocations per workgroup.
        group: u32,
    },
    /// `per_point` invocations per point of the frame, `group` per workgroup, folded by [`fold`]
    /// at record time from the frame's point count (a JS host folds the same way).
    PerPoint {
        /// Invocations per point.
        per_point: u32,
        /// Invocations per workgroup.
        group: u32,
    },
}

/// The largest workgroup count per grid dimension that every WebGPU/Vulkan device accepts.
pub const MAX_GROUPS_PER_DIM: u32 = 65535;

/// The one grid rule of the crate: `g = max(1, ⌈invocations / group⌉)` workgroups as
/// `[min(g, 65535), ⌈g / min(g, 65535)⌉, 1]`. Kernels linearise with the row length
/// `x · group` ([`row_len`]), and return for ids past their element count.
pub fn fold(invocations: u64, group: u32) -> [u32; 3] {
    let g = invocations.div_ceil(group as u64).max(1);
    let x = g.min(MAX_GROUPS_PER_DIM as u64);
    [x as u32, g.div_ceil(x) as u32, 1]
}

/// Invocations per grid row of [`fold`]`(invocations, group)`.
pub fn row_len(invocations: u64, group: u32) -> u32 {
    fold(invocations, group)[0] * group
}

impl Workgroups {
    /// `n` invocations of a 256 (`WORKGROUP`)-wide kernel.
    pub fn invocations(n: usize) -> Workgroups {
        Workgroups::Invocations {
            n: n as u64,
            group: WORKGROUP,
        }
    }

    /// One invocation per point of a 256 (`WORKGROUP`)-wide kernel.
    pub fn per_point() -> Workgroups {
        Workgroups::PerPoint {
            per_point: 1,
            group: WORKGROUP,
        }
    }

    /// The counts for a frame of `n_points` points.
    pub fn counts(&self, n_points: u32) -> [u32; 3] {
        match *self {
            Workgroups::Fixed(g) => g,
            Workgroups::Invocations { n, group } => fold(n, group),
            Workgroups::PerPoint { per_point, group } => {
                fold(n_points as u64 * per_point as u64, group)
            }
        }
    }

    /// The row length the kernel linearises with (for `Invocations`; for `PerPoint` at `n_points`).
    pub fn row_len(&self, n_points: u32) -> u32 {
        match *self {
            Workgroups::Fixed(g) => g[0] * WORKGROUP,
            Workgroups::Invocations { n, group } => row_len(n, group),
            Workgroups::PerPoint { per_point, group } => {
                row_len(n_points as u64 * per_point as u64, group)
            }
        }
    }
}

/// One bound byte range of a prepared dispatch.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BoundRegion {
    /// The binding's name in the kernel's WGSL.
    pub name: &'static str,
    /// Its binding number (group 0).
    pub binding: u32,
    /// The buffer's id in the context's registry; `None` for a buffer the application made.
    pub buffer: Option<BufferId>,
    /// The buffer's label (also for application buffers).
    pub label: String,
    /// First byte bound.
    pub offset: u64,
    /// Bytes bound.
    pub size: u64,
}

/// A dispatch ready to record: the pipeline, its bind group, the workgroups, and what is bound
/// where. Made only by [`GpuContext::prepare`].
#[derive(Clone, Debug)]
pub struct Prepared {
    /// The kernel.
    pub kernel: Kernel,
    pipeline: wgpu::ComputePipeline,
    bind_group: wgpu::BindGroup,
    /// The workgroups.
    pub workgroups: Workgroups,
    /// The bound regions, by binding number.
    pub bindings: Vec<BoundRegion>,
}

impl Prepared {
    /// Records the dispatch for a frame of `n_points` points (only [`Workgroups::PerPoint`] reads
    /// it).
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>, n_points: u32) {
        let [x, y, z] = self.workgroups.counts(n_points);
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.dispatch_workgroups(x, y, z);
    }
}

/// A value a frame writes with `Queue::write_buffer` before its passes.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameValue {
    /// The frame's point count, as a u32.
    PointCount,
    /// The frame's points (`vec4<f32>` x, y, z, intensity), `16 · n` bytes.
    Points,
    /// The frame's ring indices (one u32 per point), `4 · n` bytes.
    Rings,
    /// Fixed bytes (the same every frame).
    Bytes(Vec<u8>),
}

/// One step of a frame, in order.
#[derive(Clone, Debug)]
pub enum FrameStep {
    /// A queue write of `value` at `offset` of `buffer` (before the frame's command buffer).
    Write {
        /// Destination.
        buffer: Option<BufferId>,
        /// Its label.
        label: String,
        /// First byte.
        offset: u64,
        /// What is written.
        value: FrameValue,
    },
    /// `clear_buffer` of `size` bytes (`None`: to the end).
    Clear {
        /// The buffer.
        buffer: Option<BufferId>,
        /// Its label.
        label: String,
        /// First byte.
        offset: u64,
        /// Bytes cleared.
        size: Option<u64>,
    },
    /// `copy_buffer_to_buffer`; `size` in bytes, or per point when `per_point` is set.
    Copy {
        /// Source buffer and offset.
        src: (Option<BufferId>, String, u64),
        /// Destination buffer and offset.
        dst: (Option<BufferId>, String, u64),
        /// Bytes copied (fixed part).
        size: u64,
        /// Bytes copied per point of the frame (added to `size`).
        per_point: u64,
    },
    /// A compute pass of dispatches.
    Pass {
        /// The pass label (stage).
        label: String,
        /// Its dispatches, in order.
        dispatches: Vec<Prepared>,
    },
}

/// The ordered steps of one frame, with the registry its buffer ids refer to.
#[derive(Clone, Debug)]
pub struct FrameListing {
    /// The steps.
    pub steps: Vec<FrameStep>,
    /// The buffers the ids refer to.
    pub buffers: Vec<BufferEntry>,
}

impl GpuContext {
    /// This context with a fresh buffer registry, unless it has one (then itself): frame owners
    /// call it once at construction so that every buffer they and their parts make is recorded.
    pub fn with_registry(&self) -> GpuContext {
        let mut ctx = self.clone();
        if ctx.registry.is_none() {
            ctx.registry = Some(BufferRegistry::new());
        }
        ctx
    }

    /// This context without a registry (for work whose buffers are not a frame's: self-checks,
    /// one-off uploads).
    pub fn without_registry(&self) -> GpuContext {
        GpuContext {
            registry: None,
            ..self.clone()
        }
    }

    /// This context keeping (or not) the initial contents of buffers created with contents.
    pub fn with_recording(&self, on: bool) -> GpuContext {
        GpuContext {
            recording: on,
            ..self.clone()
        }
    }

    /// The registry of this context scope, when it has one.
    pub fn registry(&self) -> Option<&Arc<BufferRegistry>> {
        self.registry.as_ref()
    }

    /// Runs `f` with `category` as the category of buffers created by helpers that do not name one
    /// (uniform and mappable buffers keep theirs).
    pub fn in_category<T>(&self, category: BufferCategory, f: impl FnOnce() -> T) -> T {
        let Some(r) = &self.registry else {
            return f();
        };
        let old = std::mem::replace(&mut r.lock().default_category, category);
        let out = f();
        r.lock().default_category = old;
        out
    }

    /// Records `buffer` in the registry (no-op without one).
    pub(crate) fn register(
        &self,
        buffer: &wgpu::Buffer,
        label: &str,
        category: Option<BufferCategory>,
        contents: Option<&[u8]>,
    ) {
        if let Some(r) = &self.registry {
            let kept = contents.filter(|_| self.recording).map(Arc::from);
            r.add(buffer, label, category, kept);
        }
    }

    /// The registry id of `buffer`.
    pub fn buffer_id(&self, buffer: &wgpu::Buffer) -> Option<BufferId> {
        self.registry.as_ref().and_then(|r| r.id_of(buffer))
    }

    /// A buffer of `size` bytes (rounded up to 4, at least 4), recorded under `category`.
    pub fn create_buffer(
        &self,
        label: &str,
        size: u64,
        usage: wgpu::BufferUsages,
        category: BufferCategory,
    ) -> wgpu::Buffer {
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(4).next_multiple_of(4),
            usage,
            mapped_at_creation: false,
        });
        self.register(&buffer, label, Some(category), None);
        buffer
    }

    /// A buffer created holding `contents`, recorded under `category` (with its contents when
    /// recording).
    pub fn create_buffer_init(
        &self,
        label: &str,
        contents: &[u8],
        usage: wgpu::BufferUsages,
        category: BufferCategory,
    ) -> wgpu::Buffer {
        self.buffer_with_contents(label, contents, usage, Some(category))
    }

    /// A storage buffer (also COPY_SRC | COPY_DST) of `size` bytes under `category`.
    pub fn storage(&self, label: &str, size: u64, category: BufferCategory) -> wgpu::Buffer {
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC;
        self.create_buffer(label, size, usage, category)
    }

    /// The one maker of dispatches: the pipeline of `kernel` from the pipeline cache, a bind group
    /// with each region at the binding of its name, and `workgroups`.
    pub fn prepare(
        &self,
        kernel: Kernel,
        named: &[(&'static str, Region<'_>)],
        workgroups: Workgroups,
    ) -> Result<Prepared> {
        let pipeline = self.kernel(kernel)?;
        let bind_group = self.bind_named(kernel, &pipeline, named)?;
        let mut bindings = named
            .iter()
            .map(|&(name, r)| {
                Ok(BoundRegion {
                    name,
                    binding: kernel.binding(name)?,
                    buffer: self.buffer_id(r.buffer),
                    label: self.buffer_label(r.buffer),
                    offset: r.offset,
                    size: r.size,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        bindings.sort_by_key(|b| b.binding);
        if let Some(w) = bindings.windows(2).find(|w| w[0].binding == w[1].binding) {
            return Err(Error::Internal(format!(
                "{}: binding '{}' bound twice",
                kernel.name(),
                w[0].name
            )));
        }
        Ok(Prepared {
            kernel,
            pipeline,
            bind_group,
            workgroups,
            bindings,
        })
    }

    /// [`GpuContext::prepare`] with a uniform `P`-style parameter block bound at `uniform_name`
    /// (created here, under [`BufferCategory::Uniforms`], with COPY_DST so frames can write
    /// fields of it).
    pub fn prepare_with_uniform<T: bytemuck::Pod>(
        &self,
        kernel: Kernel,
        uniform_name: &'static str,
        params: &T,
        storage: &[(&'static str, Region<'_>)],
        workgroups: Workgroups,
    ) -> Result<(Prepared, wgpu::Buffer)> {
        let u = self.create_buffer_init(
            kernel.name(),
            bytemuck::bytes_of(params),
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            BufferCategory::Uniforms,
        );
        let mut named = vec![(uniform_name, Region::whole(&u))];
        named.extend_from_slice(storage);
        Ok((self.prepare(kernel, &named, workgroups)?, u))
    }

    /// The registry label of `buffer` ("application buffer" outside the registry).
    pub(crate) fn buffer_label(&self, buffer: &wgpu::Buffer) -> String {
        let id = self.buffer_id(buffer);
        match (id, &self.registry) {
            (Some(id), Some(r)) => r.lock().entries[id.0 as usize].label.clone(),
            _ => "application buffer".to_string(),
        }
    }
}

impl FrameListing {
    /// The listing as text: one line per step, and per dispatch its kernel, workgroups, bindings
    /// with offsets and sizes, and the bytes of its uniforms (when they were recorded).
    pub fn describe(&self) -> String {
        let mut out = String::new();
        let name = |id: &Option<BufferId>, label: &str| match id {
            Some(id) => format!("#{}({label})", id.0),
            None => format!("app({label})"),
        };
        for (i, s) in self.steps.iter().enumerate() {
            match s {
                FrameStep::Write {
                    buffer,
                    label,
                    offset,
                    value,
                } => {
                    let v = match value {
                        FrameValue::Bytes(b) => format!("{} bytes", b.len()),
                        v => format!("{v:?}"),
                    };
                    let _ = writeln!(out, "{i:4} write {} @{offset}: {v}", name(buffer, label));
                }
                FrameStep::Clear {
                    buffer,
                    label,
                    offset,
                    size,
                } => {
                    let size = size.map_or("end".into(), |s| s.to_string());
                    let _ = writeln!(out, "{i:4} clear {} @{offset} +{size}", name(buffer, label));
                }
                FrameStep::Copy {
                    src,
                    dst,
                    size,
                    per_point,
                } => {
                    let _ = writeln!(
                        out,
                        "{i:4} copy {}@{} -> {}@{} bytes {size} + {per_point}·n",
                        name(&src.0, &src.1),
                        src.2,
                        name(&dst.0, &dst.1),
                        dst.2
                    );
                }
                FrameStep::Pass { label, dispatches } => {
                    let _ = writeln!(out, "{i:4} pass '{label}': {} dispatches", dispatches.len());
                    for d in dispatches {
                        self.describe_dispatch(&mut out, d);
                    }
                }
            }
        }
        out
    }

    fn describe_dispatch(&self, out: &mut String, d: &Prepared) {
        let wg = match d.workgroups {
            Workgroups::PerPoint { per_point, group } => {
                format!("per point ×{per_point} / {group}")
            }
            w => format!("{:?}", w.counts(0)),
        };
        let _ = writeln!(out, "       {:?} workgroups {wg}", d.kernel);
        for b in &d.bindings {
            let entry = b.buffer.and_then(|id| self.buffers.get(id.0 as usize));
            let id = b.buffer.map_or("app".into(), |id| format!("#{}", id.0));
            let _ = write!(
                out,
                "         {}={}: {id}({}) @{} +{}",
                b.binding, b.name, b.label, b.offset, b.size
            );
            let uniform = entry.filter(|e| e.category == BufferCategory::Uniforms);
            if let Some(bytes) = uniform.and_then(|e| e.contents.as_ref()) {
                let words: Vec<String> = bytes
                    .chunks(4)
                    .map(|w| format!("{:08x}", u32::from_le_bytes(w.try_into().unwrap_or([0; 4]))))
                    .collect();
                let _ = write!(out, " [{}]", words.join(" "));
            }
            out.push('\n');
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fold_covers_every_invocation_within_the_dimension_limit() {
        for n in [
            0u64,
            1,
            255,
            256,
            257,
            65535 * 256,
            65535 * 256 + 1,
            1 << 28,
            3 << 30,
        ] {
            let [x, y, z] = fold(n, 256);
            assert!(x <= MAX_GROUPS_PER_DIM && y <= MAX_GROUPS_PER_DIM && z == 1);
            let covered = x as u64 * y as u64 * 256;
            assert!(covered >= n.max(1), "{n}: {x}×{y}");
            // No more than one grid row of waste beyond the ⌈n/256⌉ workgroups needed.
            assert!(
                x as u64 * y as u64 - n.div_ceil(256).max(1) < x as u64,
                "{n}"
            );
            assert_eq!(row_len(n, 256), x * 256);
        }
        assert_eq!(fold(0, 256), [1, 1, 1]);
        assert_eq!(fold(65535 * 256 + 1, 256), [65535, 2, 1]);
    }
}
