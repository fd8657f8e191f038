//! The GPU context: a wgpu device and queue, either created here (best adapter, its own limits) or
//! handed over by the application, plus the helpers every stage uses (shader modules, read-back).

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::device::buffers::{BufferCategory, BufferRegistry};
use crate::gpu::shader::kernels::PipelineCache;

/// A device and queue with what fidnet needs to know about them.
#[derive(Clone, Debug)]
pub struct GpuContext {
    /// The device all buffers and pipelines are created on.
    pub device: wgpu::Device,
    /// The queue work is submitted to.
    pub queue: wgpu::Queue,
    /// Adapter name, driver, backend (for reports); `None` when the application gave only a device.
    pub adapter_info: Option<wgpu::AdapterInfo>,
    /// The device's limits (fidnet splits or shrinks what does not fit them).
    pub limits: wgpu::Limits,
    /// The device's features (f16, timestamps).
    pub features: wgpu::Features,
    /// The adapter's cooperative matrix configurations when the device was opened with
    /// `EXPERIMENTAL_COOPERATIVE_MATRIX` (else empty); see `conv::algo::coop`.
    pub cooperative_matrix: Vec<wgpu::CooperativeMatrixProperties>,
    /// Pipelines compiled on this device ([`GpuContext::kernel`]).
    pub(crate) cache: Arc<PipelineCache>,
    /// The kernel variant per layer shape measured on this adapter (`fidnet tune`); `None` uses
    /// the default rule ([`crate::gpu::conv::rule::default_variant`]) everywhere.
    pub tuning: Option<Arc<crate::gpu::conv::tune::table::TuneTable>>,
    /// Every buffer made through this context scope ([`GpuContext::with_registry`]); `None` on a
    /// fresh context (buffers are then made unrecorded).
    pub(crate) registry: Option<Arc<BufferRegistry>>,
    /// Keep the initial contents of buffers created with contents ([`GpuContext::with_recording`]).
    pub(crate) recording: bool,
}

/// A byte range of a buffer, bound as one storage binding (tensors share buffers at offsets).
#[derive(Clone, Copy, Debug)]
pub struct Region<'a> {
    /// The buffer.
    pub buffer: &'a wgpu::Buffer,
    /// First byte (a multiple of `min_storage_buffer_offset_alignment`).
    pub offset: u64,
    /// Bytes bound.
    pub size: u64,
}

impl<'a> Region<'a> {
    /// All of `buffer`.
    pub fn whole(buffer: &'a wgpu::Buffer) -> Self {
        Region {
            buffer,
            offset: 0,
            size: buffer.size(),
        }
    }

    /// As a bind-group resource.
    pub fn resource(&self) -> wgpu::BindingResource<'a> {
        wgpu::BindingResource::Buffer(wgpu::BufferBinding {
            buffer: self.buffer,
            offset: self.offset,
            size: wgpu::BufferSize::new(self.size),
        })
    }
}

impl<'a> From<&'a wgpu::Buffer> for Region<'a> {
    fn from(buffer: &'a wgpu::Buffer) -> Self {
        Region::whole(buffer)
    }
}

/// A timestamp query set with the buffers to resolve it and read it back.
#[derive(Debug)]
pub struct TimestampQueries {
    /// The query set.
    pub set: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    read: wgpu::Buffer,
    /// Entries.
    pub count: u32,
}

impl TimestampQueries {
    /// Records the resolve and the copy to the read-back buffer (after the last timestamp).
    pub fn resolve(&self, encoder: &mut wgpu::CommandEncoder) {
        encoder.resolve_query_set(&self.set, 0..self.count, &self.resolve, 0);
        encoder.copy_buffer_to_buffer(&self.resolve, 0, &self.read, 0, self.count as u64 * 8);
    }

    /// Reads the resolved timestamps back as milliseconds since an arbitrary origin.
    pub fn read_ms(&self, ctx: &GpuContext) -> Result<Vec<f64>> {
        let ticks: Vec<u64> = ctx.map_and_read(&self.read, self.count as u64 * 8)?;
        let period = ctx.queue.get_timestamp_period() as f64 / 1e6;
        Ok(ticks.iter().map(|&t| t as f64 * period).collect())
    }
}

/// Features fidnet uses when the adapter has them; none is required. Subgroups are for the
/// tensor-core conv (`conv::algo::coop`), which also needs the experimental
/// `EXPERIMENTAL_COOPERATIVE_MATRIX`: [`GpuContext::from_adapter`] adds that one where the adapter
/// reports it (an application device can request it itself, with `ExperimentalFeatures::enabled`).
pub fn wanted_features() -> wgpu::Features {
    wgpu::Features::SHADER_F16
        | wgpu::Features::SUBGROUP
        | wgpu::Features::TIMESTAMP_QUERY
        | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS
        | wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES
}

fn adapter_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// Every adapter wgpu finds on this machine.
pub fn list_adapters() -> Vec<wgpu::AdapterInfo> {
    let instance = new_instance();
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| a.get_info())
        .collect()
}

fn new_instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

impl GpuContext {
    /// Opens the best adapter: the one whose name contains `name_filter` (case-insensitive; else the
    /// `WGPU_ADAPTER_NAME` variable), otherwise a discrete GPU before an integrated one before a CPU
    /// rasteriser such as lavapipe. The device gets the adapter's own limits.
    pub fn new(name_filter: Option<&str>) -> Result<GpuContext> {
        let instance = new_instance();
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let filter = name_filter
            .map(str::to_string)
            .or_else(|| std::env::var("WGPU_ADAPTER_NAME").ok())
            .map(|s| s.to_lowercase());
        let mut candidates: Vec<wgpu::Adapter> = adapters
            .into_iter()
            .filter(|a| {
                let name = a.get_info().name.to_lowercase();
                filter.as_ref().is_none_or(|f| name.contains(f))
            })
            .collect();
        candidates.sort_by_key(|a| adapter_rank(a.get_info().device_type));
        let adapter = candidates.into_iter().next().ok_or_else(|| {
            Error::NoAdapter(match &filter {
                Some(f) => format!(
                    "no adapter whose name contains '{f}' (see `fidnet bench --list-adapters`)"
                ),
                None => "wgpu found no adapter (install a Vulkan driver, e.g. mesa-vulkan-drivers)"
                    .into(),
            })
        })?;
        Self::from_adapter(&adapter)
    }

    /// Opens a device on `adapter` with its limits and the wanted features it has.
    pub fn from_adapter(adapter: &wgpu::Adapter) -> Result<GpuContext> {
        let coop_feature = wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX;
        let coop = adapter.features().contains(coop_feature);
        let mut features = adapter.features() & wanted_features();
        features.set(coop_feature, coop);
        let experimental_features = if coop {
            // SAFETY: only the conv_coop kernel uses the experimental feature, and it runs only after
            // its self-check against the plain kernel passed on this adapter (`crate::gpu::coop`).
            unsafe { wgpu::ExperimentalFeatures::enabled() }
        } else {
            wgpu::ExperimentalFeatures::disabled()
        };
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("fidnet"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features,
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::wgpu("requesting a device", e))?;
        let mut ctx = GpuContext::from_device(device, queue);
        ctx.adapter_info = Some(adapter.get_info());
        if coop {
            ctx.cooperative_matrix = adapter.cooperative_matrix_properties();
        }
        Ok(ctx)
    }

    /// Wraps the application's device and queue; fidnet works within whatever limits and features the
    /// application requested.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> GpuContext {
        GpuContext {
            limits: device.limits(),
            features: device.features(),
            adapter_info: None,
            cooperative_matrix: vec![],
            device,
            queue,
            cache: PipelineCache::new(),
            tuning: None,
            registry: None,
            recording: false,
        }
    }

    /// A timestamp query set of `count` entries, when the device has `features` (pass-level timestamps
    /// need `TIMESTAMP_QUERY`; encoder-level ones also `TIMESTAMP_QUERY_INSIDE_ENCODERS`).
    pub fn timestamp_queries(
        &self,
        label: &str,
        count: u32,
        features: wgpu::Features,
    ) -> Option<TimestampQueries> {
        if count == 0
            || !self
                .features
                .contains(features | wgpu::Features::TIMESTAMP_QUERY)
        {
            return None;
        }
        let buffer =
            |usage| self.create_buffer(label, count as u64 * 8, usage, BufferCategory::Queries);
        Some(TimestampQueries {
            set: self.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some(label),
                ty: wgpu::QueryType::Timestamp,
                count,
            }),
            resolve: buffer(wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC),
            read: buffer(wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST),
            count,
        })
    }

    /// True when the adapter is a CPU rasteriser (lavapipe, WARP, SwiftShader).
    pub fn is_cpu_adapter(&self) -> bool {
        self.adapter_info
            .as_ref()
            .is_some_and(|i| i.device_type == wgpu::DeviceType::Cpu)
    }

    /// A one-line description: name, driver, backend.
    pub fn describe(&self) -> String {
        match &self.adapter_info {
            Some(i) => format!(
                "{} ({:?}, {:?}, driver {} {})",
                i.name, i.device_type, i.backend, i.driver, i.driver_info
            ),
            None => "application-provided device".into(),
        }
    }

    /// A uniform buffer holding `params`.
    pub fn uniform<T: bytemuck::Pod>(&self, label: &str, params: &T) -> wgpu::Buffer {
        self.buffer_init(
            label,
            bytemuck::bytes_of(params),
            wgpu::BufferUsages::UNIFORM,
        )
    }

    /// A buffer created holding `contents`, recorded under the registry's current default category
    /// (uniform and mappable buffers under theirs); prefer [`GpuContext::create_buffer_init`].
    pub fn buffer_init(
        &self,
        label: &str,
        contents: &[u8],
        usage: wgpu::BufferUsages,
    ) -> wgpu::Buffer {
        self.buffer_with_contents(label, contents, usage, None)
    }

    /// A buffer holding `contents`, registered under `category` (else by its usage / the default).
    pub(super) fn buffer_with_contents(
        &self,
        label: &str,
        contents: &[u8],
        usage: wgpu::BufferUsages,
        category: Option<BufferCategory>,
    ) -> wgpu::Buffer {
        use wgpu::util::DeviceExt;
        let descriptor = wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents,
            usage,
        };
        let buffer = self.device.create_buffer_init(&descriptor);
        self.register(&buffer, label, category, Some(contents));
        buffer
    }

    /// A command encoder.
    pub fn encoder(&self, label: &str) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) })
    }

    /// Records one compute pass with `record` and submits it.
    pub fn submit_pass(&self, label: &str, record: impl FnOnce(&mut wgpu::ComputePass<'_>)) {
        let mut enc = self.encoder(label);
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(label),
                timestamp_writes: None,
            });
            record(&mut pass);
        }
        self.queue.submit(Some(enc.finish()));
    }

    /// A storage buffer of `size` bytes (at least 4), recorded like [`GpuContext::buffer_init`];
    /// prefer [`GpuContext::storage`].
    pub fn storage_buffer(
        &self,
        label: &str,
        size: u64,
        extra: wgpu::BufferUsages,
    ) -> wgpu::Buffer {
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(4).next_multiple_of(4),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC
                | extra,
            mapped_at_creation: false,
        });
        self.register(&buffer, label, None, None);
        buffer
    }

    /// Copies `size` bytes of `buffer` (which needs COPY_SRC) back to the CPU and waits.
    pub fn read_buffer<T: bytemuck::Pod>(
        &self,
        buffer: &wgpu::Buffer,
        offset: u64,
        size: u64,
    ) -> Result<Vec<T>> {
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("fidnet readback"),
            size: size.max(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.encoder("readback");
        enc.copy_buffer_to_buffer(buffer, offset, &staging, 0, size);
        self.queue.submit(Some(enc.finish()));
        self.map_and_read(&staging, size)
    }

    /// Maps a MAP_READ buffer that the queue has finished writing and returns its first `size` bytes.
    pub fn map_and_read<T: bytemuck::Pod>(
        &self,
        staging: &wgpu::Buffer,
        size: u64,
    ) -> Result<Vec<T>> {
        let slice = staging.slice(..size);
        let status = Arc::new(std::sync::Mutex::new(None));
        let s2 = status.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            *s2.lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::wgpu("waiting for the device", e))?;
        match status.lock().unwrap_or_else(|p| p.into_inner()).take() {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(Error::wgpu("mapping a buffer", e)),
            None => {
                return Err(Error::Internal(
                    "buffer mapping did not complete after waiting".into(),
                ))
            }
        }
        let data = {
            let view = slice
                .get_mapped_range()
                .map_err(|e| Error::wgpu("reading a mapped range", e))?;
            bytemuck::pod_collect_to_vec(&view)
        };
        staging.unmap();
        Ok(data)
    }
}
