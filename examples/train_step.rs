//! Times training steps of the released architecture on the CPU (random He-scaled weights of the
//! released shapes, a seeded random batch): the train-mode forward, the authors' loss, every
//! gradient, the BatchNorm running-statistics update and one AdamW step (the authors' settings at
//! the first epoch's rate), as `fidnet::train` computes them, with the per-op split of the last
//! step and the process's peak resident memory.
//!
//!     cargo run --release --example train_step -- [--height 64] [--width 512] [--batch 2]
//!         [--steps 3] [--kernels fast|reference] [--default-allocator] [--json OUT]
//!
//! `weights_tools/bench_train_side_by_side.py` runs it beside the PyTorch twin.

use std::time::Instant;

use fidnet::model::random::{random_state_dict, Rng, Topology};
use fidnet::model::weights::{RawTensor, WeightFile};
use fidnet::model::Network;
use fidnet::train::batchnorm::BN_MOMENTUM;
use fidnet::train::fast::Kernels;
use fidnet::train::loss::LossRecipe;
use fidnet::train::network::{loss_and_gradients_with, update_all_running_stats, Batch};
use fidnet::train::optim::{AdamState, AdamW};
use fidnet::train::params::{params_from_weights, LayerParams};
use fidnet::train::Dims;

struct Args {
    height: usize,
    width: usize,
    batch: usize,
    steps: usize,
    kernels: Kernels,
    json: Option<String>,
    default_allocator: bool,
}

fn parse() -> Result<Args, String> {
    let mut a = Args {
        height: 64,
        width: 512,
        batch: 2,
        steps: 3,
        kernels: Kernels::Fast,
        json: None,
        default_allocator: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        let number = |v: String| v.parse::<usize>().map_err(|e| format!("{flag}: {e}"));
        match flag.as_str() {
            "--height" => a.height = number(value()?)?,
            "--width" => a.width = number(value()?)?,
            "--batch" => a.batch = number(value()?)?,
            "--steps" => a.steps = number(value()?)?.max(1),
            "--kernels" => {
                a.kernels = match value()?.as_str() {
                    "fast" => Kernels::Fast,
                    "reference" => Kernels::Reference,
                    other => return Err(format!("--kernels: '{other}' (fast or reference)")),
                }
            }
            "--json" => a.json = Some(value()?),
            "--default-allocator" => a.default_allocator = true,
            "--bench" => {}
            other => return Err(format!("unknown argument '{other}'")),
        }
    }
    Ok(a)
}

/// Peak resident set of this process, bytes (`getrusage`).
fn peak_rss() -> u64 {
    // SAFETY: a zeroed rusage is a valid out-value for getrusage.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF with a valid out-pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    u.ru_maxrss as u64 * 1024
}

fn main() {
    let args = parse().unwrap_or_else(|e| {
        eprintln!("train_step: {e}");
        std::process::exit(2)
    });
    // As `fidnet train` does, unless asked to time glibc's default.
    if !args.default_allocator {
        fidnet::train::memory::keep_freed_memory();
    }
    let wf = WeightFile {
        path: "random released weights".into(),
        tensors: random_state_dict(&Topology::released(), 1)
            .into_iter()
            .map(|(name, shape, data)| {
                let t = RawTensor {
                    shape,
                    data,
                    dtype: "F32".into(),
                };
                (name, t)
            })
            .collect(),
    };
    let net = Network::from_weights(&wf).expect("released topology");
    let mut params: Vec<LayerParams<f32>> = params_from_weights(&net, &wf).expect("params");
    let dims = Dims::new(args.batch, net.in_channels, args.height, args.width);
    let mut rng = Rng::new(2);
    let input: Vec<f32> = (0..dims.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let labels: Vec<u32> = (0..dims.pixels())
        .map(|_| (rng.next_f32() * 20.0) as u32 % 20)
        .collect();
    let mask: Vec<f32> = (0..dims.pixels()).map(|_| rng.uniform(0.0, 0.8)).collect();
    let batch = Batch {
        input: &input,
        dims,
        labels: &labels,
        mask: &mask,
    };
    let recipe = LossRecipe::authors();
    let opt = AdamW::authors(4e-4);
    let mut states: Vec<Vec<AdamState<f32>>> = params
        .iter_mut()
        .map(|p| {
            p.trainable_mut()
                .iter()
                .map(|t| AdamState::new(t.len()))
                .collect()
        })
        .collect();
    let mut seconds = vec![];
    let mut ops = vec![];
    let mut loss = 0.0;
    for _ in 0..args.steps {
        let start = Instant::now();
        let step = loss_and_gradients_with(&net, &params, &batch, &recipe, args.kernels)
            .expect("training step");
        update_all_running_stats(&mut params, &step.tape, BN_MOMENTUM).expect("running stats");
        let update = Instant::now();
        for ((p, g), s) in params.iter_mut().zip(&step.grads.layers).zip(&mut states) {
            for ((t, g), s) in p.trainable_mut().into_iter().zip(g.tensors()).zip(s) {
                opt.step(t, g, s).expect("AdamW step");
            }
        }
        let update = update.elapsed().as_secs_f64();
        ops = step.tape.op_times();
        ops.push(("AdamW", update));
        loss = step.loss.total as f64;
        // Freeing the tape is part of a step.
        drop(step);
        seconds.push(start.elapsed().as_secs_f64());
    }
    let mut sorted = seconds.clone();
    sorted.sort_by(f64::total_cmp);
    let report = serde_json::json!({
        "height": args.height,
        "width": args.width,
        "batch": args.batch,
        "kernels": format!("{:?}", args.kernels),
        "default_allocator": args.default_allocator,
        "threads": rayon::current_num_threads(),
        "step_seconds": seconds,
        "min_seconds": sorted[0],
        "median_seconds": sorted[sorted.len() / 2],
        "loss": loss,
        "ops_last_step": ops.iter().map(|(k, v)| serde_json::json!([k, v])).collect::<Vec<_>>(),
        "peak_rss_bytes": peak_rss(),
    });
    println!(
        "{}x{} batch {} {:?}: step min {:.3} s, median {:.3} s, loss {loss:.5}, peak RSS {:.0} MiB",
        args.height,
        args.width,
        args.batch,
        args.kernels,
        sorted[0],
        sorted[sorted.len() / 2],
        peak_rss() as f64 / (1 << 20) as f64
    );
    for (k, v) in &ops {
        println!("  {k:<28} {:>8.1} ms", v * 1e3);
    }
    if let Some(path) = args.json {
        std::fs::write(&path, serde_json::to_string_pretty(&report).expect("json"))
            .unwrap_or_else(|e| panic!("{path}: {e}"));
    }
}
