fn main() {
    let ctx = fidnet::gpu::GpuContext::new(None).unwrap();
    let m = fidnet::model::Model::random(&fidnet::model::random::Topology::released(), 0).unwrap();
    for p in [
        fidnet::gpu::conv::Precision::F32,
        fidnet::gpu::conv::Precision::F16,
    ] {
        for mb in [None, Some(64u64 << 20), Some(32 << 20), Some(16 << 20)] {
            let o = fidnet::gpu::network::PlanOptions {
                precision: p,
                max_binding_bytes: mb,
                ..Default::default()
            };
            let n = fidnet::gpu::network::GpuNetwork::new(&ctx, &m, 64, 2048, &o, None).unwrap();
            println!(
                "{p:?} {mb:?}: {:.1} MiB, {} dispatches",
                n.memory_bytes() as f64 / 1048576.0,
                n.dispatches()
            );
        }
    }
}
