//! Compiling kernels on the context's device: the pipeline cache's use ([`GpuContext::kernel`]),
//! bind groups by binding name, the conv kernels' shared pipeline layout, and the record of the
//! cooperative-matrix self-check. Nothing imports this file (its items are methods of
//! [`GpuContext`]), so it may use both the context and the kernel registry.

use crate::error::{Error, Result};
use crate::gpu::conv::interface::{Params, BINDINGS};
use crate::gpu::device::precision::Precision;
use crate::gpu::shader::kernels::Kernel;
use crate::gpu::{GpuContext, Region};

/// The environment variable naming a folder to write every composed shader into as it is compiled.
pub const DUMP_SHADERS_ENV: &str = "FIDNET_DUMP_SHADERS";

impl GpuContext {
    /// The pipeline of `kernel`, compiled on first use.
    pub fn kernel(&self, kernel: Kernel) -> Result<wgpu::ComputePipeline> {
        let mut cache = self
            .cache
            .pipelines
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        if let Some(p) = cache.get(&kernel) {
            return Ok(p.clone());
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = self.compile(kernel);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::wgpu(format!("compiling {}", kernel.label()), e));
        }
        cache.insert(kernel, pipeline.clone());
        Ok(pipeline)
    }

    /// A bind group for `pipeline` (of `kernel`) with each region at the binding of that name.
    pub fn bind_named(
        &self,
        kernel: Kernel,
        pipeline: &wgpu::ComputePipeline,
        named: &[(&str, Region<'_>)],
    ) -> Result<wgpu::BindGroup> {
        let entries = named
            .iter()
            .map(|(name, r)| {
                Ok(wgpu::BindGroupEntry {
                    binding: kernel.binding(name)?,
                    resource: r.resource(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(kernel.name()),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        }))
    }

    /// [`GpuContext::bind_named`] with whole buffers.
    pub fn bind_named_buffers(
        &self,
        kernel: Kernel,
        pipeline: &wgpu::ComputePipeline,
        buffers: &[(&str, &wgpu::Buffer)],
    ) -> Result<wgpu::BindGroup> {
        let named: Vec<(&str, Region<'_>)> = buffers
            .iter()
            .map(|&(n, b)| (n, Region::whole(b)))
            .collect();
        self.bind_named(kernel, pipeline, &named)
    }

    /// The outcome of the cooperative-matrix self-check for `precision` on this device, if it ran.
    pub(crate) fn coop_self_check(&self, precision: Precision) -> Option<bool> {
        let checks = self.cache.coop_self_checks.lock();
        let checks = checks.unwrap_or_else(|p| p.into_inner());
        checks.get(&precision).copied()
    }

    /// Records the self-check's outcome (later asks read it; the check runs once per device).
    pub(crate) fn record_coop_self_check(&self, precision: Precision, passed: bool) {
        let checks = self.cache.coop_self_checks.lock();
        checks
            .unwrap_or_else(|p| p.into_inner())
            .insert(precision, passed);
    }

    fn compile(&self, kernel: Kernel) -> wgpu::ComputePipeline {
        let label = kernel.label();
        let source = kernel.source();
        dump_shader(&label, &source);
        let desc = wgpu::ShaderModuleDescriptor {
            label: Some(&label),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        };
        let checks = kernel.runtime_checks();
        let module = if checks.bounds_checks && checks.force_loop_bounding {
            self.device.create_shader_module(desc)
        } else {
            // SAFETY: `runtime_checks` leaves out only checks whose reasons are stated there.
            unsafe { self.device.create_shader_module_trusted(desc, checks) }
        };
        let layout = kernel.is_conv().then(|| self.conv_layout());
        let constants = kernel.constants();
        self.device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(&label),
                layout: layout.as_ref(),
                module: &module,
                entry_point: Some(kernel.entry()),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &constants,
                    zero_initialize_workgroup_memory: false,
                },
                cache: None,
            })
    }

    /// The conv kernels' shared pipeline layout (explicit, so that one bind group fits all of them).
    fn conv_layout(&self) -> wgpu::PipelineLayout {
        let mut slot = self
            .cache
            .conv_layout
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        slot.get_or_insert_with(|| conv_pipeline_layout(&self.device))
            .clone()
    }
}

/// Writes `source` to `$FIDNET_DUMP_SHADERS/<label>.wgsl` when the variable names a folder (a note
/// on stderr if that fails: dumping is a debugging aid, never a reason to stop).
fn dump_shader(label: &str, source: &str) {
    let Some(dir) = std::env::var_os(DUMP_SHADERS_ENV).filter(|d| !d.is_empty()) else {
        return;
    };
    let file: String = label
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let path = std::path::Path::new(&dir).join(format!("{file}.wgsl"));
    if let Err(e) = std::fs::create_dir_all(&dir).and_then(|_| std::fs::write(&path, source)) {
        eprintln!(
            "note: {DUMP_SHADERS_ENV}: cannot write {}: {e}",
            path.display()
        );
    }
}

/// The conv kernels' pipeline layout: the uniform block, four read-only and one read-write storage
/// binding, at the numbers of [`BINDINGS`] (`conv_io.wgsl`'s order, checked by the reflection test).
fn conv_pipeline_layout(device: &wgpu::Device) -> wgpu::PipelineLayout {
    let entries: Vec<wgpu::BindGroupLayoutEntry> = (0u32..)
        .zip(BINDINGS)
        .map(|(binding, name)| {
            let ty = match name {
                "P" => wgpu::BufferBindingType::Uniform,
                "outp" => wgpu::BufferBindingType::Storage { read_only: false },
                _ => wgpu::BufferBindingType::Storage { read_only: true },
            };
            let min = (name == "P").then_some(std::mem::size_of::<Params>() as u64);
            wgpu::BindGroupLayoutEntry {
                binding,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty,
                    has_dynamic_offset: false,
                    min_binding_size: min.and_then(wgpu::BufferSize::new),
                },
                count: None,
            }
        })
        .collect();
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("conv"),
        entries: &entries,
    });
    device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("conv"),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    })
}
