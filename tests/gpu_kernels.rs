//! The closed kernel set on a device: every kernel compiles through the context's pipeline cache,
//! once per kernel, and a network allocates the buffers its placement planned.

mod common;

use fidnet::gpu::conv::Precision;
use fidnet::gpu::kernels::Kernel;
use fidnet::gpu::network::{GpuNetwork, PlanOptions};
use fidnet::gpu::placement::{Limits, Placement};
use fidnet::gpu::plan::{Budget, Plan};
use fidnet::model::random::Topology;
use fidnet::model::Model;

fn every_kernel_compiles_once_through_the_pipeline_cache() {
    let Some(ctx) = common::gpu() else { return };
    let _g = common::gpu_lock();
    let f16 = ctx.features.contains(wgpu::Features::SHADER_F16);
    for k in Kernel::all() {
        if k.precision() == Some(Precision::F16) && !f16 {
            continue;
        }
        if let Kernel::ConvCoop { emulated, .. } = k {
            // The tensor-core kernel needs cooperative matrices, its emulated twin subgroups.
            let subgroups = ctx
                .features
                .contains(wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16);
            if !subgroups || (!emulated && fidnet::gpu::coop::availability(ctx).is_err()) {
                continue;
            }
        }
        let first = ctx.kernel(k).unwrap_or_else(|e| panic!("{k:?}: {e}"));
        let again = ctx.kernel(k).unwrap();
        assert_eq!(first, again, "{k:?} compiled twice");
    }
    // Clones of the context share the cache.
    let k = Kernel::Argmax(Precision::F32);
    assert_eq!(ctx.clone().kernel(k).unwrap(), ctx.kernel(k).unwrap());
}

fn the_network_allocates_what_placement_planned() {
    let Some(ctx) = common::gpu() else { return };
    let _g = common::gpu_lock();
    let model = Model::random(&Topology::narrow(8), 9).unwrap();
    let (h, w) = (16, 64);
    let budget = Budget {
        element_bytes: 16,
        max_binding: ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size),
        device_max: ctx
            .limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size),
    };
    let plan = Plan::lower(&model.net, h, w, budget).unwrap();
    let placement = Placement::for_plan(
        &plan,
        &budget,
        &[model.net.logits()],
        Limits::of(&ctx.limits),
    )
    .unwrap();
    // Fewer buffers than tensors: buffers are shared (across time, and at offsets on large images).
    let placed_tensors = placement.chunks.iter().filter(|c| !c.is_empty()).count();
    assert!(placement.arenas.len() * 2 < placed_tensors);
    let net = GpuNetwork::new(ctx, &model, h, w, &PlanOptions::default(), None).unwrap();
    // Input, and the labels with their non-finite flag word (and its read-back copy).
    let io = (model.net.in_channels * h * w * 4 + 2 * (h * w * 4 + 4)) as u64;
    let weights: u64 = model.params.iter().map(|p| p.weight.len() as u64 * 4).sum();
    assert_eq!(net.memory_bytes(), placement.total_bytes() + weights + io);
}

test_main!(
    cpu: [
    ],
    gpu: [
        every_kernel_compiles_once_through_the_pipeline_cache,
        the_network_allocates_what_placement_planned,
    ],
);
