"""Time a training step of fidnet's CPU trainer and of the PyTorch twin on the same machine in one
run, so the ratio is measured, not remembered.

    cargo build --release --example train_step
    python3 weights_tools/bench_train_side_by_side.py [--sizes 64x512,64x2048] [--threads 2]
        [--steps 3] [--rounds 2] [--fidnet target/release/examples/train_step] [--json out.json]

A step is what a training loop does per batch of 2 (f32, no augmentation): the train-mode forward
(BatchNorm on the batch's statistics, running statistics updated), the authors' loss (1.0 x weighted
hard-mined cross-entropy + 3.0 x Lovasz-Softmax), the backward through every layer and one AdamW
update of every parameter, on the released architecture (6,054,612 parameters, random weights).
For each size it runs, round by round, one fidnet process (`examples/train_step.rs`, `--steps`
steps) and one PyTorch process (`fidnet_torch.FIDNet`, eager, the same number of steps, its
threads set to `--threads`), so a change in this shared machine's load hits both alike, and
reports per contestant the minimum step time over all rounds (fidnet as `fidnet train` runs,
with glibc's malloc told to keep freed memory so that a step reuses the pages of the last, and
also with `--default-allocator`, glibc's defaults, which fault a fresh tape in every step), fidnet's per-op split of its last
step, PyTorch's forward / loss / backward / optimizer split of its fastest step, and each
process's peak resident memory (getrusage). Needs torch (pip install torch).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load():
    return open("/proc/loadavg").read().split()[0] if os.path.exists("/proc/loadavg") else "?"


def torch_worker(h, w, steps, threads):
    """Runs `steps` PyTorch training steps in this process; prints one JSON line."""
    import torch
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from fidnet_torch import FIDNet
    from make_train_fixtures import authors_total_loss
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = FIDNet()
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=4e-4, betas=(0.9, 0.999), eps=1e-8,
                            weight_decay=0.005)
    x = torch.randn(2, 8, h, w)
    labels = torch.randint(0, 20, (2, h, w))
    mask = torch.rand(2, h, w) * 0.8
    rows = []
    for _ in range(steps):
        t0 = time.perf_counter()
        opt.zero_grad()
        logits = model(x)
        t1 = time.perf_counter()
        loss, _, _ = authors_total_loss(logits, labels, mask)
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
        opt.step()
        t4 = time.perf_counter()
        rows.append({"step": t4 - t0, "forward": t1 - t0, "loss": t2 - t1, "backward": t3 - t2,
                     "optimizer": t4 - t3})
    best = min(rows, key=lambda r: r["step"])
    print(json.dumps({"steps": [r["step"] for r in rows], "best": best,
                      "torch": torch.__version__, "threads": torch.get_num_threads(),
                      "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))


def run_torch(h, w, steps, threads):
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", f"{h}x{w}",
                          "--steps", str(steps), "--threads", str(threads)],
                         env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_fidnet(binary, h, w, steps, threads, extra=()):
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "step.json")
        subprocess.run([binary, "--height", str(h), "--width", str(w), "--steps", str(steps),
                        "--json", path, *extra], env=env, check=True, capture_output=True)
        with open(path) as f:
            return json.load(f)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="64x512,64x2048")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3, help="steps per process")
    ap.add_argument("--rounds", type=int, default=2, help="processes per contestant and size")
    ap.add_argument("--fidnet", default=os.path.join(REPO, "target", "release", "examples",
                                                    "train_step"))
    ap.add_argument("--json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        h, w = map(int, args.worker.split("x"))
        return torch_worker(h, w, args.steps, args.threads)
    report = {"load_before": load(), "threads": args.threads, "sizes": {}}
    print(f"load before {report['load_before']}, {args.threads} threads, {args.rounds} rounds x "
          f"{args.steps} steps, min step time", flush=True)
    for size in args.sizes.split(","):
        h, w = map(int, size.split("x"))
        fid, keep, tor = [], [], []
        for _ in range(args.rounds):
            fid.append(run_fidnet(args.fidnet, h, w, args.steps, args.threads))
            tor.append(run_torch(h, w, args.steps, args.threads))
            keep.append(run_fidnet(args.fidnet, h, w, args.steps, args.threads,
                                   ["--default-allocator"]))
        f_best = min(fid, key=lambda r: r["min_seconds"])
        t_best = min(tor, key=lambda r: r["best"]["step"])
        f_min, t_min = f_best["min_seconds"], t_best["best"]["step"]
        k_min = min(r["min_seconds"] for r in keep)
        entry = {"fidnet": fid, "fidnet_default_allocator": keep, "pytorch": tor,
                 "fidnet_min_s": f_min, "fidnet_default_allocator_min_s": k_min,
                 "pytorch_min_s": t_min, "ratio": f_min / t_min}
        report["sizes"][size] = entry
        print(f"{size} batch 2 (PyTorch {t_best['torch']})")
        print(f"  {'fidnet train step (fast CPU trainer)':<44} {f_min * 1e3:>10.1f} ms")
        print(f"  {'PyTorch CPU train step':<44} {t_min * 1e3:>10.1f} ms")
        print(f"  {'ratio fidnet / PyTorch':<44} {f_min / t_min:>10.2f}")
        print(f"  {'fidnet, glibc malloc defaults':<44} {k_min * 1e3:>10.1f} ms")
        print(f"  {'ratio of that / PyTorch':<44} {k_min / t_min:>10.2f}")
        print(f"  {'fidnet peak RSS MiB':<44} {max(r['peak_rss_bytes'] for r in fid) / 2**20:>10.0f}")
        print(f"  {'PyTorch peak RSS MiB':<44} {max(r['peak_rss_bytes'] for r in tor) / 2**20:>10.0f}")
        print("  fidnet per op (last step of the fastest process):")
        for name, s in f_best["ops_last_step"]:
            print(f"    {name:<42} {s * 1e3:>10.1f} ms")
        print("  PyTorch split (its fastest step):")
        for k in ("forward", "loss", "backward", "optimizer"):
            print(f"    {k:<42} {t_best['best'][k] * 1e3:>10.1f} ms")
        sys.stdout.flush()
    report["load_after"] = load()
    print(f"load after {report['load_after']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
