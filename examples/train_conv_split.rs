//! Times the trainer's fast convolutions shape by shape on the released architecture: for every
//! distinct convolution shape of the network at `height × width` (batch 2 by default), the forward,
//! the data gradient and the weight gradient, the best of `--rounds`, and how often the shape
//! occurs, so that a step's convolution time can be told apart by shape.
//!
//!     cargo run --release --example train_conv_split -- [--height 64] [--width 2048] [--batch 2]
//!         [--rounds 2]

use std::collections::BTreeMap;
use std::time::Instant;

use fidnet::model::random::{Rng, Topology};
use fidnet::model::Model;
use fidnet::train::fast::conv;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse().expect("a number"))
        .unwrap_or(default)
}

/// This process's CPU time so far (user + system, every thread), milliseconds.
fn cpu_ms() -> f64 {
    // SAFETY: a zeroed rusage is a valid out-value for getrusage.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF with a valid out-pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let ms = |t: libc::timeval| t.tv_sec as f64 * 1e3 + t.tv_usec as f64 / 1e3;
    ms(u.ru_utime) + ms(u.ru_stime)
}

/// The best of `rounds` runs of `f`: `(wall, CPU)` milliseconds (on a shared machine the CPU
/// time, summed over the threads, is the steadier figure).
fn best_ms(rounds: usize, mut f: impl FnMut()) -> (f64, f64) {
    (0..rounds)
        .map(|_| {
            let (t, c) = (Instant::now(), cpu_ms());
            f();
            (t.elapsed().as_secs_f64() * 1e3, cpu_ms() - c)
        })
        .fold((f64::INFINITY, f64::INFINITY), |a, b| {
            (a.0.min(b.0), a.1.min(b.1))
        })
}

fn main() {
    let (h, w, batch, rounds) = (
        arg("--height", 64),
        arg("--width", 2048),
        arg("--batch", 2),
        arg("--rounds", 2),
    );
    fidnet::train::memory::keep_freed_memory();
    let net = Model::random(&Topology::released(), 1)
        .expect("released topology")
        .net;
    let sizes = net.shapes(h, w);
    let mut count: BTreeMap<(usize, usize, usize, usize, usize, usize), usize> = BTreeMap::new();
    for c in &net.convs {
        let (ih, iw) = sizes[c.inputs[0]];
        *count
            .entry((c.cin, c.cout, c.kernel, c.stride, ih, iw))
            .or_default() += 1;
    }
    let mut rng = Rng::new(3);
    let mut total = [(0.0f64, 0.0f64); 3];
    println!(
        "cin cout k s in_h in_w count   forward  data grad  weight grad   (ms each, wall/CPU, \
         best of {rounds})"
    );
    let only_cin = arg("--cin", 0);
    for (&(cin, cout, k, s, ih, iw), &n) in &count {
        if only_cin != 0 && cin != only_cin {
            continue;
        }
        let c = net
            .convs
            .iter()
            .find(|c| (c.cin, c.cout, c.kernel, c.stride) == (cin, cout, k, s));
        let shape = c.expect("the shape's conv").shape(cin, ih, iw);
        let x: Vec<f32> = (0..batch * shape.input_len())
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect();
        let wt: Vec<f32> = (0..shape.weight_len())
            .map(|_| rng.uniform(-0.1, 0.1))
            .collect();
        let dy: Vec<f32> = (0..batch * shape.output_len())
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect();
        let t = [
            best_ms(rounds, || drop(conv::forward(&x, batch, &shape, &wt, None))),
            best_ms(rounds, || {
                drop(conv::input_gradient(&dy, batch, &shape, &wt))
            }),
            best_ms(rounds, || {
                drop(conv::weight_gradient(&x, batch, &shape, &dy))
            }),
        ];
        for (a, v) in total.iter_mut().zip(t) {
            *a = (a.0 + v.0 * n as f64, a.1 + v.1 * n as f64);
        }
        let cell = |(wall, cpu): (f64, f64)| format!("{wall:6.0}/{cpu:<6.0}");
        println!(
            "{cin:4} {cout:4} {k} {s} {ih:4} {iw:5} {n:4}  {} {} {}",
            cell(t[0]),
            cell(t[1]),
            cell(t[2])
        );
    }
    let cell = |(wall, cpu): (f64, f64)| format!("{wall:.0} ms wall / {cpu:.0} ms CPU");
    println!("total (each shape × its count):");
    for (name, t) in ["forward", "data gradient", "weight gradient"]
        .iter()
        .zip(total)
    {
        println!("  {name}: {}", cell(t));
    }
}
