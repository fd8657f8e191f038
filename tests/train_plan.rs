//! The GPU training step's memory plan (`fidnet::gpu::TrainPlan`, `fidnet train --dry-run`),
//! without a device: its weights and optimizer state against the weight file's own parameter count,
//! its placement (no two buffers alive at once share memory, nothing persistent is shared), and the
//! command's report.

mod common;

use std::process::Command;

use fidnet::gpu::device::dispatch::BufferCategory;
use fidnet::gpu::TrainPlan;
use fidnet::model::Network;
use fidnet::train::init::Arch;
use fidnet::train::recipe::OptimizerKind;
use fidnet::train::run::initial_network;
use fidnet::train::Init;

fn network(arch: Arch) -> Network {
    initial_network(&Init::Kaiming { arch }, 0).unwrap()
}

fn listed(plan: &TrainPlan, category: BufferCategory) -> u64 {
    let memory = plan.memory();
    memory
        .rows
        .iter()
        .find(|r| r.0 == category)
        .map_or(0, |r| r.1)
}

/// Weights: the weight file's trainable parameters, the BatchNorms' running mean and variance, the
/// loss's class weights; AdamW keeps two moments of every trainable value, plain SGD none.
fn weights_and_optimizer_state_follow_the_weight_file() {
    for arch in [Arch::Demo, Arch::Released] {
        let net = network(arch);
        let running: usize = net
            .convs
            .iter()
            .filter(|c| c.bn.is_some())
            .map(|c| 2 * c.cout)
            .sum();
        let adamw = TrainPlan::new(&net, 16, 64, 2, OptimizerKind::AdamW);
        let weights = 4 * (net.trainable_params + running + net.classes) as u64;
        assert_eq!(listed(&adamw, BufferCategory::Weights), weights, "{arch:?}");
        let moments = 2 * 4 * net.trainable_params as u64;
        assert_eq!(
            listed(&adamw, BufferCategory::OptimizerState),
            moments,
            "{arch:?}"
        );
        let sgd = TrainPlan::new(&net, 16, 64, 2, OptimizerKind::Sgd);
        assert_eq!(listed(&sgd, BufferCategory::OptimizerState), 0, "{arch:?}");
    }
}

/// Every allocation holds buffers of one category whose lifetimes are disjoint, is as large as the
/// largest of them, and a buffer that lives across steps has one to itself.
fn placement_never_shares_memory_between_live_buffers() {
    let net = network(Arch::Released);
    let plan = TrainPlan::new(&net, 64, 512, 2, OptimizerKind::AdamW);
    let (slot_of, slots) = plan.place();
    for (k, &(category, bytes)) in slots.iter().enumerate() {
        let members: Vec<_> = (0..plan.buffers.len())
            .filter(|&i| slot_of[i] == k)
            .collect();
        for (n, &i) in members.iter().enumerate() {
            let b = &plan.buffers[i];
            assert_eq!(b.category, category, "{}", b.label);
            assert!(b.bytes <= bytes, "{}", b.label);
            assert!(b.shareable || members.len() == 1, "{} shares", b.label);
            for &j in &members[n + 1..] {
                let o = &plan.buffers[j];
                let apart = b.phases.1 < o.phases.0 || o.phases.1 < b.phases.0;
                assert!(
                    apart,
                    "{} {:?} and {} {:?}",
                    b.label, b.phases, o.label, o.phases
                );
            }
        }
    }
    let memory = plan.memory();
    let (all, placed): (u64, u64) = memory
        .rows
        .iter()
        .fold((0, 0), |s, r| (s.0 + r.1, s.1 + r.2));
    assert!(
        placed < all && placed == memory.total(),
        "{placed} of {all}"
    );
}

/// `fidnet train --dry-run` reads no data and writes nothing: it prints each category and the total
/// (the plan's, in MiB).
fn dry_run_prints_the_plan_by_category() {
    let out = Command::new(env!("CARGO_BIN_EXE_fidnet"))
        .args(["train", "--dry-run", "--init", "kaiming", "--arch", "demo"])
        .args(["--batch", "2", "--height", "16", "--width", "256"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plan = TrainPlan::new(&network(Arch::Demo), 16, 256, 2, OptimizerKind::AdamW);
    let total_mib = plan.memory().total() as f64 / (1u64 << 20) as f64;
    let total = stdout
        .lines()
        .find(|l| l.starts_with("total"))
        .unwrap_or_default();
    assert!(total.ends_with(&format!("{total_mib:.1}")), "{stdout}");
    for name in [
        "activations",
        "weights",
        "scratch",
        "gradients",
        "optimizer state",
    ] {
        assert!(
            stdout.lines().any(|l| l.starts_with(name)),
            "{name}: {stdout}"
        );
    }
}

/// A batch or crop no run can follow is refused as a training run refuses it, naming the flag.
fn dry_run_refuses_what_a_run_refuses() {
    for (flag, value) in [("--batch", "0"), ("--crop-width", "9000")] {
        let out = Command::new(env!("CARGO_BIN_EXE_fidnet"))
            .args(["train", "--dry-run", "--init", "kaiming", flag, value])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && stderr.contains(flag),
            "{flag} {value}: {stderr}"
        );
    }
}

test_main!(
    cpu: [
        weights_and_optimizer_state_follow_the_weight_file,
        placement_never_shares_memory_between_live_buffers,
        dry_run_prints_the_plan_by_category,
        dry_run_refuses_what_a_run_refuses,
    ],
    gpu: [],
);
