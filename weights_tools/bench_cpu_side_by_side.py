"""Time fidnet's CPU executors, ONNX Runtime and PyTorch on the same machine in one run, so the ratio
fidnet / ORT is measured, not remembered.

    python3 weights_tools/bench_cpu_side_by_side.py [--sizes 64x2048,64x512] [--threads 2] [--iters 3]
        [--pairs 5] [--fidnet target/release/fidnet] [--json out.json]

For each size it runs, in this order and interleaved round by round (so a change in the machine's
load hits every contestant alike):
* `fidnet bench --cpu --cpu-executor fast` and `... reference` on the bundled sample scan with random
  weights of the released shapes: the network's time (stem … argmax) and the whole frame (projection →
  labels), min over runs;
* PyTorch eager and ONNX Runtime (CPU provider; the same PyTorch model exported to ONNX opset 17) on
  an input of that size: the forward pass alone, min over runs;
* at the sensor's own size only: the whole `fidnet segment --device cpu` command (process start,
  weight loading and preparation, projection, network, post-processing, writing the labels), min over
  runs, with its peak resident memory (GNU time's maximum resident set size). It runs in `--pairs`
  pairs with one ORT forward each, back to back, so that the two see the same machine: this VM's
  speed drifts by up to 2x within minutes. Reported: the ratio of the two minima and the median of the
  per-pair ratios.

Timings are min-of-N because the machine may be shared; `uptime`'s load is printed before and after.
PyTorch and ORT run in worker processes of their own (see `worker`).
Needs torch and onnxruntime (pip install torch onnxruntime onnx).
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings

warnings.filterwarnings("ignore", category=DeprecationWarning)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCAN = os.path.join(REPO, "data", "sample", "000000.bin")
NET_STAGES = {"stem", "layer1", "layer2", "layer3", "layer4", "head", "argmax"}


def load():
    return open("/proc/loadavg").read().split()[0] if os.path.exists("/proc/loadavg") else "?"


def run_timed(cmd, env):
    """(wall s, CPU s = user + sys, peak RSS bytes) of one child process, measured by GNU time
    (not by `wait4` here: a child forked from this process, which holds torch and ONNX Runtime,
    would report this process's resident set as its own peak)."""
    with tempfile.NamedTemporaryFile("r", suffix=".time") as tf:
        full = ["/usr/bin/time", "-f", "%e %U %S %M", "-o", tf.name] + cmd
        p = subprocess.run(full, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {p.stderr.decode()}")
        wall, user, sys_, rss_kib = tf.read().split()[-4:]
    return float(wall), float(user) + float(sys_), int(rss_kib) * 1024


def fidnet_bench(binary, executor, h, w, env, iters):
    """(network ms, frame ms, peak RSS bytes) from one `fidnet bench --cpu` process."""
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "b.json")
        cmd = [binary, "bench", "--cpu", "--cpu-executor", executor, "--weights", "random",
               "--height", str(h), "--width", str(w), "--iters", str(iters), "--warmup", "1",
               "--json", out, SCAN]
        run_timed(cmd, env)
        with open(out) as f:
            rep = json.load(f)
    net = sum(s["min_ms"] for s in rep["stages"] if s["name"] in NET_STAGES)
    return net, rep["frame_ms"]["min"], rep.get("peak_rss_bytes")


def timed(f):
    """(wall ms, process CPU ms) of one call."""
    t, c = time.perf_counter(), time.process_time()
    f()
    return (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3


def best(f, iters):
    """(min wall ms, min process CPU ms) over `iters` calls after one warm-up."""
    f()
    runs = [timed(f) for _ in range(iters)]
    return min(r[0] for r in runs), min(r[1] for r in runs)


def torch_worker(h, w, threads, iters, onnx_path):
    """`--worker torch`: times PyTorch eager (min over `iters` forwards after one warm-up), exports
    the same model to `onnx_path` (opset 17) and prints the time and versions as a JSON line."""
    import torch
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from fidnet_torch import FIDNet

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = FIDNet().eval()
    x = torch.randn(1, 8, h, w)
    with torch.no_grad():
        pt = best(lambda: model(x), iters)
    torch.onnx.export(model, (x,), onnx_path, input_names=["x"], output_names=["logits"],
                      opset_version=17, dynamo=False)
    print(json.dumps({"pt": pt, "versions": f"PyTorch {torch.__version__}"}), flush=True)


def ort_worker(h, w, threads, iters, onnx_path):
    """`--worker ort`: ONNX Runtime's CPU provider on `onnx_path`; prints the min over `iters`
    forwards after one warm-up (the forward alone: session creation and warm-up excluded)."""
    import numpy as np
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    feed = {"x": np.random.default_rng(0).standard_normal((1, 8, h, w), dtype=np.float32)}
    ox = best(lambda: sess.run(None, feed), iters)
    print(json.dumps({"ort": ox, "versions": f"ONNX Runtime {ort.__version__}"}), flush=True)


def worker(kind, h, w, threads, iters, onnx_path, env):
    """Runs a `--worker` child to its end and returns its JSON line. PyTorch and ORT run in
    processes of their own, which have exited when a `fidnet segment` child runs: on this VM a
    process's first touch of fresh pages costs several times more while another process holds
    gigabytes (measured: 0.3 s of system time for the command alone, 2–10 s beside an idle
    PyTorch + ORT process)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", kind, "--size", f"{h}x{w}",
           "--threads", str(threads), "--iters", str(iters), "--onnx", onnx_path]
    p = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def whole_command_pairs(binary, env, pairs, ort_forward):
    """`pairs` × (one whole `fidnet segment --device cpu` command, then `ort_forward()`), back to
    back: [(segment wall ms, segment CPU ms, peak RSS bytes, ORT wall ms, ORT CPU ms)]."""
    out = []
    with tempfile.TemporaryDirectory() as d:
        cmd = [binary, "segment", SCAN, "--device", "cpu", "--weights", "random",
               "--no-eval", "--out", d]
        for _ in range(pairs):
            wall, cpu, rss = run_timed(cmd, env)
            o_wall, o_cpu = ort_forward()
            out.append((wall * 1e3, cpu * 1e3, rss, o_wall, o_cpu))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="64x2048,64x512")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--pairs", type=int, default=5,
                    help="whole-command runs, each followed by one ORT forward")
    ap.add_argument("--rounds", type=int, default=1, help="repeat every measurement this many rounds")
    ap.add_argument("--fidnet", default=os.path.join(REPO, "target", "release", "fidnet"))
    ap.add_argument("--json")
    ap.add_argument("--worker", choices=("torch", "ort"), help=argparse.SUPPRESS)
    ap.add_argument("--size", help=argparse.SUPPRESS)
    ap.add_argument("--onnx", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        h, w = (int(v) for v in args.size.split("x"))
        run = torch_worker if args.worker == "torch" else ort_worker
        return run(h, w, args.threads, args.iters, args.onnx)
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
    print(f"load before {load()}, {args.threads} threads, min of {args.iters} runs x {args.rounds} rounds")
    results = []
    tmp_dir = tempfile.TemporaryDirectory()
    tmp = tmp_dir.name
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.split("x"))
        best = {}
        pair_ratios = []

        def keep(k, v):
            best[k] = v if k not in best else min(best[k], v)

        for _ in range(args.rounds):
            for ex in ("fast", "reference"):
                net, frame, rss = fidnet_bench(args.fidnet, ex, h, w, env, args.iters)
                keep(f"fidnet {ex} network", net)
                keep(f"fidnet {ex} frame", frame)
                if rss:
                    best[f"fidnet {ex} bench peak RSS MiB"] = rss / 2**20
            onnx_path = os.path.join(tmp, f"fidnet_{h}x{w}.onnx")
            t = worker("torch", h, w, args.threads, args.iters, onnx_path, env)
            o = worker("ort", h, w, args.threads, args.iters, onnx_path, env)
            pt, ox, versions = t["pt"], o["ort"], f"{t['versions']}, {o['versions']}"
            keep("PyTorch forward", pt[0])
            keep("PyTorch forward, process CPU", pt[1])
            keep("ORT forward", ox[0])
            keep("ORT forward, process CPU", ox[1])
            if (h, w) == (64, 2048):
                def ort_forward():
                    return worker("ort", h, w, args.threads, 1, onnx_path, env)["ort"]

                for wall, cpu, rss, o_wall, o_cpu in whole_command_pairs(
                        args.fidnet, env, args.pairs, ort_forward):
                    keep("fidnet segment --device cpu (whole command)", wall)
                    keep("fidnet segment, CPU (user + sys)", cpu)
                    best["segment peak RSS MiB"] = rss / 2**20
                    keep("ORT forward", o_wall)
                    keep("ORT forward, process CPU", o_cpu)
                    pair_ratios.append(wall / o_wall)
        print(f"\n{h}x{w} ({versions})")
        for k, v in best.items():
            unit = "" if "MiB" in k else " ms"
            print(f"  {k:<52} {v:10.1f}{unit}")
        ort_ms = best["ORT forward"]
        for k in ("fidnet fast network", "fidnet fast frame", "fidnet reference network",
                  "fidnet segment --device cpu (whole command)", "PyTorch forward"):
            if k in best:
                print(f"  ratio {k + ' / ORT forward':<46} {best[k] / ort_ms:10.2f}")
        if pair_ratios:
            best["whole command / ORT forward, median of pairs"] = statistics.median(pair_ratios)
            print(f"  ratio {'whole command / ORT forward, median of pairs':<46} "
                  f"{best['whole command / ORT forward, median of pairs']:10.2f}"
                  f"  (pairs: {', '.join(f'{r:.2f}' for r in pair_ratios)})")
        seg_cpu = best.get("fidnet segment, CPU (user + sys)")
        if seg_cpu:
            r = seg_cpu / best["ORT forward, process CPU"]
            print(f"  ratio {'segment CPU time / ORT forward CPU time':<46} {r:10.2f}")
        results.append({"height": h, "width": w, "versions": versions, "ms": best})
    print(f"\nload after {load()}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
