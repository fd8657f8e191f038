//! The buffer registry: every buffer a context scope creates, with its label, allocated size, usage
//! and [`BufferCategory`] (the memory figure and the frame export read it). A leaf: it knows wgpu
//! buffers, not the context that fills it.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// What a buffer holds, for the memory figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum BufferCategory {
    /// The network's activation arenas, its planar input and its pixel labels (in training, the
    /// tensors the forward keeps for the backward).
    Activations,
    /// Convolution weights and biases as packed for their kernel variant.
    Weights,
    /// Per-layer scratch (Winograd V/M, split-K partials).
    Scratch,
    /// Training: the weights' and the activations' gradients.
    Gradients,
    /// Training: the optimizer's state (AdamW's moments, SGD's momentum).
    OptimizerState,
    /// The projection stage: points, rings, step tables, z-buffer, range/idx images, hole filling.
    Projector,
    /// Post-processing: per-point labels, the ×80 range image, the KNN weight table.
    PostProcessing,
    /// Host-visible buffers for uploads and read-backs.
    Staging,
    /// Uniform parameter blocks.
    Uniforms,
    /// Timestamp query resolve and read-back buffers.
    Queries,
}

impl BufferCategory {
    /// Every category, in report order.
    pub const ALL: [BufferCategory; 10] = [
        BufferCategory::Activations,
        BufferCategory::Weights,
        BufferCategory::Scratch,
        BufferCategory::Gradients,
        BufferCategory::OptimizerState,
        BufferCategory::Projector,
        BufferCategory::PostProcessing,
        BufferCategory::Staging,
        BufferCategory::Uniforms,
        BufferCategory::Queries,
    ];

    /// Lower-case name (reports, JSON).
    pub fn name(self) -> &'static str {
        match self {
            BufferCategory::Activations => "activations",
            BufferCategory::Weights => "weights",
            BufferCategory::Scratch => "scratch",
            BufferCategory::Gradients => "gradients",
            BufferCategory::OptimizerState => "optimizer state",
            BufferCategory::Projector => "projector",
            BufferCategory::PostProcessing => "post-processing",
            BufferCategory::Staging => "staging",
            BufferCategory::Uniforms => "uniforms",
            BufferCategory::Queries => "queries",
        }
    }
}

/// A buffer's index in its registry (stable for the registry's life, dense from 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BufferId(pub u32);

/// What the registry knows about one buffer.
#[derive(Clone, Debug)]
pub struct BufferEntry {
    /// Its id.
    pub id: BufferId,
    /// Its label.
    pub label: String,
    /// Allocated bytes (`wgpu::Buffer::size`).
    pub size: u64,
    /// Its usages.
    pub usage: wgpu::BufferUsages,
    /// What it holds.
    pub category: BufferCategory,
    /// The bytes it was created with, when the context records and it was created with contents.
    pub contents: Option<Arc<[u8]>>,
    /// The buffer itself.
    pub buffer: wgpu::Buffer,
}

#[derive(Debug)]
pub(super) struct RegistryInner {
    pub(super) entries: Vec<BufferEntry>,
    by_buffer: HashMap<wgpu::Buffer, BufferId>,
    pub(super) default_category: BufferCategory,
}

/// Every buffer created through one context scope
/// ([`GpuContext::with_registry`](crate::gpu::GpuContext::with_registry)). It holds the buffers
/// (they live as long as the registry, i.e. as long as the frame owner that made it).
#[derive(Debug)]
pub struct BufferRegistry {
    inner: Mutex<RegistryInner>,
}

impl BufferRegistry {
    pub(super) fn new() -> Arc<BufferRegistry> {
        Arc::new(BufferRegistry {
            inner: Mutex::new(RegistryInner {
                entries: vec![],
                by_buffer: HashMap::new(),
                default_category: BufferCategory::Activations,
            }),
        })
    }

    pub(super) fn lock(&self) -> std::sync::MutexGuard<'_, RegistryInner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(super) fn add(
        &self,
        buffer: &wgpu::Buffer,
        label: &str,
        category: Option<BufferCategory>,
        contents: Option<Arc<[u8]>>,
    ) -> BufferId {
        let mut r = self.lock();
        if let Some(&id) = r.by_buffer.get(buffer) {
            return id;
        }
        let usage = buffer.usage();
        let category = category.unwrap_or(if usage.contains(wgpu::BufferUsages::UNIFORM) {
            BufferCategory::Uniforms
        } else if usage.intersects(wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::MAP_WRITE) {
            BufferCategory::Staging
        } else {
            r.default_category
        });
        let id = BufferId(r.entries.len() as u32);
        r.entries.push(BufferEntry {
            id,
            label: label.to_string(),
            size: buffer.size(),
            usage,
            category,
            contents,
            buffer: buffer.clone(),
        });
        r.by_buffer.insert(buffer.clone(), id);
        id
    }

    /// The id of `buffer`, when it was created through this registry.
    pub fn id_of(&self, buffer: &wgpu::Buffer) -> Option<BufferId> {
        self.lock().by_buffer.get(buffer).copied()
    }

    /// A copy of every entry, by id.
    pub fn entries(&self) -> Vec<BufferEntry> {
        self.lock().entries.clone()
    }

    /// Allocated bytes per category (every category, in [`BufferCategory::ALL`] order).
    pub fn bytes_by_category(&self) -> Vec<(BufferCategory, u64)> {
        let r = self.lock();
        BufferCategory::ALL
            .iter()
            .map(|&c| {
                let bytes = r.entries.iter().filter(|e| e.category == c).map(|e| e.size);
                (c, bytes.sum())
            })
            .collect()
    }

    /// Allocated bytes of every buffer.
    pub fn total_bytes(&self) -> u64 {
        self.lock().entries.iter().map(|e| e.size).sum()
    }
}
