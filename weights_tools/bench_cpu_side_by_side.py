"""Time fidnet's CPU executors, ONNX Runtime and PyTorch on the same machine in one run, so the ratio
fidnet / ORT is measured, not remembered.

    python3 weights_tools/bench_cpu_side_by_side.py [--sizes 64x2048,64x512] [--threads 2] [--iters 3]
        [--fidnet target/release/fidnet] [--json out.json]

For each size it runs, in this order and interleaved round by round (so a change in the machine's
load hits every contestant alike):
* `fidnet bench --cpu --cpu-executor fast` and `... reference` on the bundled sample scan with random
  weights of the released shapes: the network's time (stem … argmax) and the whole frame (projection →
  labels), min over runs;
* PyTorch eager and ONNX Runtime (CPU provider; the same PyTorch model exported to ONNX opset 17) on
  an input of that size: the forward pass alone, min over runs;
* at the sensor's own size only: the whole `fidnet segment --device cpu` command (process start,
  weight loading and preparation, projection, network, post-processing, writing the labels), min over
  runs, with its peak resident memory (from `wait4`).

Timings are min-of-N because the machine may be shared; `uptime`'s load is printed before and after.
Needs torch and onnxruntime (pip install torch onnxruntime onnx).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings

import torch

warnings.filterwarnings("ignore", category=DeprecationWarning)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fidnet_torch import FIDNet  # noqa: E402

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


def torch_and_ort(h, w, threads, iters):
    """(PyTorch ms, ORT ms, versions): min over `iters` forwards after one warm-up."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = FIDNet().eval()
    x = torch.randn(1, 8, h, w)

    def best(f):
        """(min wall ms, min process CPU ms) over the runs."""
        f()
        ts, cs = [], []
        for _ in range(iters):
            t, c = time.perf_counter(), time.process_time()
            f()
            ts.append(time.perf_counter() - t)
            cs.append(time.process_time() - c)
        return min(ts) * 1e3, min(cs) * 1e3

    with torch.no_grad():
        pt = best(lambda: model(x))
    import onnxruntime as ort
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "fidnet.onnx")
        torch.onnx.export(model, (x,), path, input_names=["x"], output_names=["logits"],
                          opset_version=17, dynamo=False)
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        feed = {"x": x.numpy()}
        ox = best(lambda: sess.run(None, feed))
    return pt, ox, f"PyTorch {torch.__version__}, ONNX Runtime {ort.__version__}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="64x2048,64x512")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=1, help="repeat every measurement this many rounds")
    ap.add_argument("--fidnet", default=os.path.join(REPO, "target", "release", "fidnet"))
    ap.add_argument("--json")
    args = ap.parse_args()
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
    print(f"load before {load()}, {args.threads} threads, min of {args.iters} runs x {args.rounds} rounds")
    results = []
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.split("x"))
        best = {}

        def keep(k, v):
            best[k] = v if k not in best else min(best[k], v)

        for _ in range(args.rounds):
            for ex in ("fast", "reference"):
                net, frame, rss = fidnet_bench(args.fidnet, ex, h, w, env, args.iters)
                keep(f"fidnet {ex} network", net)
                keep(f"fidnet {ex} frame", frame)
                if rss:
                    best[f"fidnet {ex} bench peak RSS MiB"] = rss / 2**20
            pt, ox, versions = torch_and_ort(h, w, args.threads, args.iters)
            keep("PyTorch forward", pt[0])
            keep("PyTorch forward, process CPU", pt[1])
            keep("ORT forward", ox[0])
            keep("ORT forward, process CPU", ox[1])
            if (h, w) == (64, 2048):
                with tempfile.TemporaryDirectory() as d:
                    cmd = [args.fidnet, "segment", SCAN, "--device", "cpu", "--weights", "random",
                           "--no-eval", "--out", d]
                    for _ in range(args.iters):
                        wall, cpu, rss = run_timed(cmd, env)
                        keep("fidnet segment --device cpu (whole command)", wall * 1e3)
                        keep("fidnet segment, CPU (user + sys)", cpu * 1e3)
                        best["segment peak RSS MiB"] = rss / 2**20
        print(f"\n{h}x{w} ({versions})")
        for k, v in best.items():
            unit = "" if "MiB" in k else " ms"
            print(f"  {k:<52} {v:10.1f}{unit}")
        ort_ms = best["ORT forward"]
        for k in ("fidnet fast network", "fidnet fast frame", "fidnet reference network",
                  "fidnet segment --device cpu (whole command)", "PyTorch forward"):
            if k in best:
                print(f"  ratio {k + ' / ORT forward':<46} {best[k] / ort_ms:10.2f}")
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
