//! The closed kernel set on a device: every kernel compiles through the context's pipeline cache,
//! once per kernel, and a network allocates the buffers its placement planned.

mod common;

use fidnet::gpu::conv::Precision;
use fidnet::gpu::device::dispatch::BufferCategory;
use fidnet::gpu::network::placement::{Limits, Placement};
use fidnet::gpu::network::plan::{Budget, Plan};
use fidnet::gpu::network::{GpuNetwork, PlanOptions};
use fidnet::gpu::shader::kernels::Kernel;
use fidnet::gpu::GpuContext;
use fidnet::model::random::Topology;
use fidnet::model::Model;

fn every_kernel_compiles_once_through_the_pipeline_cache(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let f16 = ctx.features.contains(wgpu::Features::SHADER_F16);
    for k in Kernel::all() {
        if k.precision() == Some(Precision::F16) && !f16 {
            continue;
        }
        if let Some(emulated) = coop_emulated(&k) {
            // The tensor-core kernel needs cooperative matrices, its emulated twin subgroups.
            let subgroups = ctx
                .features
                .contains(wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16);
            if !subgroups
                || (!emulated && fidnet::gpu::conv::algo::coop::availability(ctx).is_err())
            {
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

fn the_network_allocates_what_placement_planned(ctx: &GpuContext) {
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
    // The registry holds the buffers themselves: every entry's size is what wgpu allocated.
    let buffers = net.buffers();
    for b in &buffers {
        assert_eq!(b.size, b.buffer.size(), "{}", b.label);
    }
    // The activation arenas are the placement's, one buffer each, at its size (rounded up to 4).
    let mut arenas: Vec<u64> = buffers
        .iter()
        .filter(|b| b.label == "fidnet activations")
        .map(|b| b.size)
        .collect();
    let mut planned: Vec<u64> = placement
        .arenas
        .iter()
        .map(|a| a.max(&4).next_multiple_of(4))
        .collect();
    arenas.sort();
    planned.sort();
    assert_eq!(arenas, planned);
    // Input (C·H·W f32) and labels (H·W u32 and the non-finite flag word) by their own formulas.
    let size_of = |label: &str| {
        let found: Vec<u64> = buffers
            .iter()
            .filter(|b| b.label == label)
            .map(|b| b.size)
            .collect();
        assert_eq!(found.len(), 1, "{label}: {found:?}");
        found[0]
    };
    assert_eq!(
        size_of("fidnet input"),
        (model.net.in_channels * h * w * 4) as u64
    );
    assert_eq!(size_of("fidnet labels"), (h * w * 4 + 4) as u64);
    // Weights as packed: at least the model's values (direct layout pads channels to vec4 blocks).
    let weights: u64 = model.params.iter().map(|p| p.weight.len() as u64 * 4).sum();
    let by_cat = net.memory();
    let cat = |c: BufferCategory| by_cat.iter().find(|(k, _)| *k == c).map_or(0, |e| e.1);
    assert!(cat(BufferCategory::Weights) >= weights);
    // The categories cover every buffer once.
    let total: u64 = buffers.iter().map(|b| b.size).sum();
    assert_eq!(by_cat.iter().map(|e| e.1).sum::<u64>(), total);
}

/// The frame listing is what the frame records: every dispatch's bindings are its kernel's, at
/// their numbers, each inside its buffer; the dispatch count is the network's plus the projector's
/// (3 projection + 6 fill/blur + normals) plus NLA's two; the memory categories add up to the
/// buffers' allocated sizes and the point count reaches the parameter blocks as a symbol.
fn the_frame_listing_names_every_dispatch_and_buffer(ctx: &GpuContext) {
    use fidnet::gpu::device::dispatch::{FrameStep, FrameValue};
    use fidnet::gpu::frame::segmenter::{Segmenter, SegmenterOptions};
    let _g = common::gpu_lock();
    let model = Model::random(&Topology::narrow(8), 9).unwrap();
    let sensor = fidnet::sensor::Sensor {
        width: 128,
        ..Default::default()
    };
    let options = SegmenterOptions {
        capacity: 1000,
        ..Default::default()
    };
    let seg = Segmenter::new(&ctx.with_recording(true), &model, &sensor, &options).unwrap();
    let listing = seg.frame_listing(false).unwrap();
    let (mut listed, mut point_counts) = (0, 0);
    for step in &listing.steps {
        match step {
            FrameStep::Pass { dispatches, .. } => {
                for d in dispatches {
                    listed += 1;
                    // Bound at the kernel's number for the name, each once, in binding order (an
                    // entry point may use a subset of its module's bindings: NLA's ×80 pass).
                    let names = d.kernel.bindings();
                    assert!(d.bindings.windows(2).all(|w| w[0].binding < w[1].binding));
                    for b in &d.bindings {
                        assert_eq!(names[b.binding as usize], b.name, "{:?}", d.kernel);
                        let id = b.buffer.expect("every buffer is the segmenter's");
                        let entry = &listing.buffers[id.0 as usize];
                        assert_eq!(entry.label, b.label);
                        assert!(
                            b.offset + b.size <= entry.size,
                            "{} of {:?}",
                            b.name,
                            d.kernel
                        );
                    }
                }
            }
            FrameStep::Write {
                value: FrameValue::PointCount,
                ..
            } => point_counts += 1,
            _ => {}
        }
    }
    assert_eq!(listed, seg.network().dispatches() + 10 + 2);
    assert_eq!(
        point_counts, 2,
        "projection params and post-processing params"
    );
    // Categories cover every buffer; each named stage holds some.
    let memory = seg.memory();
    let sizes: u64 = listing.buffers.iter().map(|b| b.buffer.size()).sum();
    assert_eq!(memory.iter().map(|m| m.1).sum::<u64>(), sizes);
    assert_eq!(seg.memory_bytes(), sizes);
    for (c, bytes) in &memory {
        // Scratch only with F(4×4) layers; queries only where the device has timestamps; the
        // training categories never in an inference frame.
        let optional = matches!(
            c,
            BufferCategory::Scratch
                | BufferCategory::Queries
                | BufferCategory::Gradients
                | BufferCategory::OptimizerState
        );
        if !optional {
            assert!(*bytes > 0, "{} holds nothing", c.name());
        }
    }
    // Recording keeps the uniforms' bytes.
    assert!(listing
        .buffers
        .iter()
        .filter(|b| b.category == BufferCategory::Uniforms)
        .all(|b| b.contents.as_ref().map(|c| c.len() as u64) == Some(b.size)));
}

test_main!(
    cpu: [
    ],
    gpu: [
        every_kernel_compiles_once_through_the_pipeline_cache,
        the_network_allocates_what_placement_planned,
        the_frame_listing_names_every_dispatch_and_buffer,
    ],
);

/// For a `conv_coop.wgsl` kernel, whether it is the emulated twin.
fn coop_emulated(k: &Kernel) -> Option<bool> {
    match k {
        Kernel::Conv(c) if c.family.name() == "conv_coop" => Some(c.family.key() != "conv_coop"),
        _ => None,
    }
}
