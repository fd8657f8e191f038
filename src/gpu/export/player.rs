//! The native player of an exported frame plan: it reads `plan-HxW.json` and its data file as the
//! browser runtime (`web/src/fidnet.js`) does — the kernels' WGSL with their override constants and
//! explicit layouts, the buffer table with initial contents, the bind groups, the frame's steps —
//! and replays them with wgpu for a scan's points, without the in-memory
//! [`crate::gpu::frame::segmenter::Segmenter`]. Its labels equal `fidnet segment`'s when the plan is
//! what native fidnet records (`tests/plan_player.rs`).
//!
//! A malformed plan is an [`Error::Format`] naming the file and the field
//! (`variants[0].frame[3].buffer`); wgpu validates the rest inside error scopes.

use std::path::{Path, PathBuf};

use super::plan::{At, BindGroupJson, Plan, Step, Variant, WorkgroupsJson, WriteSymbol};
use super::FORMAT_VERSION;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// Largest plan JSON the player reads (the released model's plan is a few MiB).
const MAX_PLAN_BYTES: u64 = 256 << 20;
/// Largest data file the player reads.
const MAX_DATA_BYTES: u64 = 2 << 30;

/// One variant of a plan, compiled and allocated on a device, ready to play frames.
#[derive(Debug)]
pub struct PlanPlayer {
    ctx: GpuContext,
    file: PathBuf,
    variant: Variant,
    pipelines: Vec<wgpu::ComputePipeline>,
    buffers: Vec<wgpu::Buffer>,
    groups: Vec<wgpu::BindGroup>,
    readback: wgpu::Buffer,
}

impl PlanPlayer {
    /// Opens the plan `plan` with its data file `data` on `ctx`: the variant named `variant`, or
    /// (`None`) the first the device can run, as the browser chooses.
    pub fn open(
        ctx: &GpuContext,
        plan: &Path,
        data: &Path,
        variant: Option<&str>,
    ) -> Result<PlanPlayer> {
        let parsed = read_plan(plan)?;
        let bytes = read_limited(data, MAX_DATA_BYTES)?;
        if bytes.len() as u64 != parsed.data_bytes {
            return Err(Error::format(
                plan,
                format!(
                    "dataBytes: {} but {} holds {} bytes",
                    parsed.data_bytes,
                    data.display(),
                    bytes.len()
                ),
            ));
        }
        let (i, chosen) = choose(ctx, &parsed, variant).map_err(|m| Error::format(plan, m))?;
        check_variant(chosen, bytes.len() as u64)
            .map_err(|m| Error::format(plan, format!("variants[{i}].{m}")))?;
        build(ctx, plan, chosen.clone(), &bytes)
    }

    /// The variant's name (`f32`, `f16`).
    pub fn variant(&self) -> &str {
        &self.variant.name
    }

    /// Most points of a frame.
    pub fn max_points(&self) -> u32 {
        self.variant.max_points
    }

    /// Plays one frame on `points` (x, y, z, intensity) and reads the learning class of every point.
    pub fn segment(&self, points: &[[f32; 4]]) -> Result<Vec<u32>> {
        let n = points.len();
        if n == 0 || n > self.max_points() as usize {
            return Err(Error::InvalidSetting(format!(
                "{n} points: the plan {} takes 1 to {}",
                self.file.display(),
                self.max_points()
            )));
        }
        let mut enc = self.ctx.encoder("fidnet plan frame");
        for step in &self.variant.frame {
            self.record(&mut enc, step, points);
        }
        let out = &self.variant.output;
        let bytes = n as u64 * 4;
        self.copy_out(&mut enc, out.labels, 0, bytes);
        self.copy_out(&mut enc, out.non_finite, bytes, 4);
        self.ctx.queue.submit(Some(enc.finish()));
        let mut words: Vec<u32> = self.ctx.map_and_read(&self.readback, bytes + 4)?;
        if words.pop() != Some(0) {
            return Err(Error::NonFinite {
                path: self.file.clone(),
                stage: "the plan's logits".into(),
            });
        }
        Ok(words)
    }

    fn copy_out(&self, enc: &mut wgpu::CommandEncoder, at: At, dst: u64, size: u64) {
        let src = &self.buffers[at.buffer as usize];
        enc.copy_buffer_to_buffer(src, at.offset, &self.readback, dst, size);
    }

    /// Records one step as `fidnet.js` `Frame.record` does.
    fn record(&self, enc: &mut wgpu::CommandEncoder, step: &Step, points: &[[f32; 4]]) {
        let n = points.len() as u32;
        let buffer = |i: u32| &self.buffers[i as usize];
        match step {
            Step::Write {
                buffer: b,
                offset,
                value,
                bytes,
            } => {
                let count = n.to_le_bytes();
                let data: &[u8] = match value {
                    Some(WriteSymbol::Points) => bytemuck::cast_slice(points),
                    Some(WriteSymbol::PointCount) => &count,
                    None => bytes.as_deref().unwrap_or_default(),
                };
                if !data.is_empty() {
                    self.ctx.queue.write_buffer(buffer(*b), *offset, data);
                }
            }
            Step::Clear {
                buffer: b,
                offset,
                size,
            } => enc.clear_buffer(buffer(*b), *offset, Some(*size)),
            Step::Copy {
                src,
                src_offset,
                dst,
                dst_offset,
                size,
                per_point,
            } => {
                let bytes = size + per_point * n as u64;
                if bytes > 0 {
                    enc.copy_buffer_to_buffer(
                        buffer(*src),
                        *src_offset,
                        buffer(*dst),
                        *dst_offset,
                        bytes,
                    );
                }
            }
            Step::Pass { label, dispatches } => {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(label),
                    timestamp_writes: None,
                });
                for d in dispatches {
                    pass.set_pipeline(&self.pipelines[d.kernel as usize]);
                    pass.set_bind_group(0, &self.groups[d.bind_group as usize], &[]);
                    let [x, y, z] = workgroups(&d.workgroups, n);
                    pass.dispatch_workgroups(x, y, z);
                }
            }
        }
    }
}

/// Workgroup counts of a dispatch for `n` points, by the runtime's rule (`fidnet.js` `workgroups`):
/// g = ⌈n·invocations / group⌉ (at least 1), x = min(g, maxX), y = ⌈g / x⌉.
pub fn workgroups(w: &WorkgroupsJson, n: u32) -> [u32; 3] {
    match w {
        WorkgroupsJson::Fixed(xyz) => *xyz,
        WorkgroupsJson::PerPoint { per_point: r } => {
            let g = (n as u64 * r.invocations as u64)
                .div_ceil(r.group.max(1) as u64)
                .max(1);
            let x = g.min(r.max_x.max(1) as u64);
            [x as u32, g.div_ceil(x) as u32, 1]
        }
    }
}

fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    if len > limit {
        return Err(Error::format(
            path,
            format!("{len} bytes exceed the player's limit of {limit}"),
        ));
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// The plan, parsed into the exporter's own types, its format and version checked.
fn read_plan(path: &Path) -> Result<Plan> {
    let text = read_limited(path, MAX_PLAN_BYTES)?;
    let plan: Plan =
        serde_json::from_slice(&text).map_err(|e| Error::format(path, e.to_string()))?;
    if plan.format != "fidnet-plan" || plan.version != FORMAT_VERSION {
        return Err(Error::format(
            path,
            format!(
                "format {:?} version {}: this player reads fidnet-plan version {FORMAT_VERSION}",
                plan.format, plan.version
            ),
        ));
    }
    Ok(plan)
}

/// The WebGPU feature names a plan may require, as wgpu features.
fn feature(name: &str) -> Option<wgpu::Features> {
    match name {
        "shader-f16" => Some(wgpu::Features::SHADER_F16),
        "subgroups" => Some(wgpu::Features::SUBGROUP),
        "timestamp-query" => Some(wgpu::Features::TIMESTAMP_QUERY),
        _ => None,
    }
}

/// Whether `ctx` can run `v` (as the runtime's `eligible`).
fn eligible(ctx: &GpuContext, v: &Variant) -> bool {
    let has = |f: &String| feature(f).is_some_and(|f| ctx.features.contains(f));
    let subgroup = crate::gpu::conv::algo::subgroup::fixed_subgroup_size(ctx);
    v.requires.iter().all(has) && v.subgroup_size.is_none_or(|s| subgroup == Some(s))
}

/// The variant named `name`, or the first `ctx` can run.
fn choose<'p>(
    ctx: &GpuContext,
    plan: &'p Plan,
    name: Option<&str>,
) -> std::result::Result<(usize, &'p Variant), String> {
    let mut variants = plan.variants.iter().enumerate();
    let found = match name {
        Some(name) => variants.find(|(_, v)| v.name == name),
        None => variants.find(|(_, v)| eligible(ctx, v)),
    };
    let (i, v) = found.ok_or_else(|| match name {
        Some(name) => format!("variants: none is named {name:?}"),
        None => "variants: none runs on this device".to_string(),
    })?;
    match eligible(ctx, v) {
        true => Ok((i, v)),
        false => Err(format!(
            "variants[{i}] ({}) needs {:?}, which this device lacks",
            v.name, v.requires
        )),
    }
}

/// Every index of `v` names an entry of its tables and every range lies inside its buffer (or the
/// data file); the error is the field's path within the variant.
fn check_variant(v: &Variant, data_len: u64) -> std::result::Result<(), String> {
    let in_table = |what: &str, i: u32, len: usize| match (i as usize) < len {
        true => Ok(()),
        false => Err(format!("{what}: {i} is not one of the {len} entries")),
    };
    let buffer_range = |what: &str, b: u32, offset: u64, size: u64| {
        in_table(what, b, v.buffers.len())?;
        let have = v.buffers[b as usize].size;
        match offset.checked_add(size).is_some_and(|end| end <= have) {
            true => Ok(()),
            false => Err(format!(
                "{what}: bytes {offset}+{size} outside buffer {b} of {have}"
            )),
        }
    };
    for (i, b) in v.buffers.iter().enumerate() {
        if wgpu::BufferUsages::from_bits(b.usage).is_none() {
            return Err(format!("buffers[{i}].usage: unknown bits {:#x}", b.usage));
        }
        if let Some(r) = b.init {
            let fits =
                r.size <= b.size && r.offset.checked_add(r.size).is_some_and(|e| e <= data_len);
            if !fits {
                return Err(format!(
                    "buffers[{i}].init: outside the data file or the buffer"
                ));
            }
        }
    }
    for (i, g) in v.bind_groups.iter().enumerate() {
        check_group(v, g, &buffer_range).map_err(|m| format!("bindGroups[{i}].{m}"))?;
    }
    for (i, s) in v.frame.iter().enumerate() {
        check_step(v, s, &buffer_range, &in_table).map_err(|m| format!("frame[{i}].{m}"))?;
    }
    let out = &v.output;
    for (what, at) in [("labels", out.labels), ("nonFinite", out.non_finite)] {
        let size = if what == "labels" {
            v.max_points as u64 * 4
        } else {
            4
        };
        buffer_range(what, at.buffer, at.offset, size).map_err(|m| format!("output.{m}"))?;
    }
    Ok(())
}

type RangeCheck<'a> = dyn Fn(&str, u32, u64, u64) -> std::result::Result<(), String> + 'a;
type TableCheck<'a> = dyn Fn(&str, u32, usize) -> std::result::Result<(), String> + 'a;

fn check_group(
    v: &Variant,
    g: &BindGroupJson,
    range: &RangeCheck<'_>,
) -> std::result::Result<(), String> {
    if g.kernel as usize >= v.kernels.len() {
        return Err(format!("kernel: {} is not one of the kernels", g.kernel));
    }
    for (j, e) in g.entries.iter().enumerate() {
        range("buffer", e.buffer, e.offset, e.size).map_err(|m| format!("entries[{j}].{m}"))?;
    }
    Ok(())
}

fn check_step(
    v: &Variant,
    s: &Step,
    range: &RangeCheck<'_>,
    table: &TableCheck<'_>,
) -> std::result::Result<(), String> {
    match s {
        Step::Write {
            buffer,
            offset,
            value,
            bytes,
        } => {
            let size = match value {
                Some(WriteSymbol::Points) => v.max_points as u64 * 16,
                Some(WriteSymbol::PointCount) => 4,
                None => bytes.as_ref().map_or(0, |b| b.len() as u64),
            };
            range("buffer", *buffer, *offset, size)
        }
        Step::Clear {
            buffer,
            offset,
            size,
        } => range("buffer", *buffer, *offset, *size),
        Step::Copy {
            src,
            src_offset,
            dst,
            dst_offset,
            size,
            per_point,
        } => {
            let bytes = size + per_point * v.max_points as u64;
            range("src", *src, *src_offset, bytes)?;
            range("dst", *dst, *dst_offset, bytes)
        }
        Step::Pass { dispatches, .. } => {
            for (j, d) in dispatches.iter().enumerate() {
                let at = |m: String| format!("dispatches[{j}].{m}");
                table("kernel", d.kernel, v.kernels.len()).map_err(at)?;
                table("bindGroup", d.bind_group, v.bind_groups.len()).map_err(at)?;
                let group = &v.bind_groups[d.bind_group as usize];
                if group.kernel != d.kernel {
                    return Err(at(format!(
                        "bindGroup: {} was made for kernel {}, not {}",
                        d.bind_group, group.kernel, d.kernel
                    )));
                }
            }
            Ok(())
        }
    }
}

/// Compiles the variant's kernels, creates its buffers and bind groups (inside one validation
/// scope, so what wgpu refuses is an error naming the plan).
fn build(ctx: &GpuContext, file: &Path, variant: Variant, data: &[u8]) -> Result<PlanPlayer> {
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let (pipelines, layouts): (Vec<_>, Vec<_>) =
        variant.kernels.iter().map(|k| pipeline(ctx, k)).unzip();
    let buffers = variant
        .buffers
        .iter()
        .map(|b| buffer(ctx, b, data))
        .collect::<Result<Vec<_>>>()?;
    let groups = variant
        .bind_groups
        .iter()
        .map(|g| bind_group(ctx, &layouts[g.kernel as usize], g, &buffers))
        .collect();
    let readback = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("fidnet plan readback"),
        size: variant.max_points as u64 * 4 + 4,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    if let Some(e) = pollster::block_on(scope.pop()) {
        return Err(Error::wgpu(
            format!("building the plan {}", file.display()),
            e,
        ));
    }
    Ok(PlanPlayer {
        ctx: ctx.clone(),
        file: file.to_path_buf(),
        variant,
        pipelines,
        buffers,
        groups,
        readback,
    })
}

fn pipeline(
    ctx: &GpuContext,
    k: &super::kernels::KernelJson,
) -> (wgpu::ComputePipeline, wgpu::BindGroupLayout) {
    use super::kernels::WebgpuBindingType as T;
    let d = &ctx.device;
    let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(&k.label),
        source: wgpu::ShaderSource::Wgsl(k.source.as_str().into()),
    });
    let entries: Vec<_> = k
        .layout
        .iter()
        .map(|e| wgpu::BindGroupLayoutEntry {
            binding: e.binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match e.ty {
                    T::Uniform => wgpu::BufferBindingType::Uniform,
                    T::ReadOnlyStorage => wgpu::BufferBindingType::Storage { read_only: true },
                    T::Storage => wgpu::BufferBindingType::Storage { read_only: false },
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect();
    let layout = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(&k.label),
        entries: &entries,
    });
    let constants: Vec<(&str, f64)> = k.constants.iter().map(|(n, v)| (n.as_str(), *v)).collect();
    let pipeline = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(&k.label),
        layout: Some(&d.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(&k.label),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        })),
        module: &module,
        entry_point: Some(&k.entry),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants: &constants,
            zero_initialize_workgroup_memory: true,
        },
        cache: None,
    });
    (pipeline, layout)
}

/// A buffer of the table (size rounded up to 4 bytes, as the runtime does), its initial contents
/// written at creation.
fn buffer(ctx: &GpuContext, b: &super::plan::BufferJson, data: &[u8]) -> Result<wgpu::Buffer> {
    let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(&b.label),
        size: b.size.max(4).next_multiple_of(4),
        usage: wgpu::BufferUsages::from_bits_truncate(b.usage),
        mapped_at_creation: b.init.is_some(),
    });
    if let Some(r) = b.init {
        let src = &data[r.offset as usize..(r.offset + r.size) as usize];
        let mut view = buffer
            .slice(..)
            .get_mapped_range_mut()
            .map_err(|e| Error::Gpu(format!("filling buffer {}: {e:?}", b.label)))?;
        view.slice(..src.len()).copy_from_slice(src);
        drop(view);
        buffer.unmap();
    }
    Ok(buffer)
}

fn bind_group(
    ctx: &GpuContext,
    layout: &wgpu::BindGroupLayout,
    g: &BindGroupJson,
    buffers: &[wgpu::Buffer],
) -> wgpu::BindGroup {
    let entries: Vec<_> = g
        .entries
        .iter()
        .map(|e| wgpu::BindGroupEntry {
            binding: e.binding,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &buffers[e.buffer as usize],
                offset: e.offset,
                size: wgpu::BufferSize::new(e.size),
            }),
        })
        .collect();
    ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout,
        entries: &entries,
    })
}
