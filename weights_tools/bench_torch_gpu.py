"""Time the PyTorch twin of the network on a GPU (or the CPU when there is none): fp32 eager, fp16
autocast and, when it compiles within a time limit, `torch.compile`, for comparison with
`fidnet bench` on the same card. Used by `benches/device_check.sh`.

    python3 weights_tools/bench_torch_gpu.py [--height 64] [--width 2048] [--iters 20]
        [--compile-limit 60] [--json out.json]

Random weights of the released shapes (the timing does not depend on the values); the input is a
random 8-channel image of the given size. Each time is CUDA-synchronised (an event pair around the
forward pass); the median and min over `--iters` runs after warm-up are reported.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fidnet_torch import FIDNet  # noqa: E402


def timed(fn, device, iters, warmup=3):
    """Milliseconds of `fn()` per run, synchronised with the device."""
    for _ in range(warmup):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    out = []
    for _ in range(iters):
        if device.type == "cuda":
            a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            a.record()
            fn()
            b.record()
            torch.cuda.synchronize()
            out.append(a.elapsed_time(b))
        else:
            t = time.perf_counter()
            fn()
            out.append((time.perf_counter() - t) * 1e3)
    return {"median_ms": statistics.median(out), "min_ms": min(out), "runs": iters}


def model_and_input(h, w, device):
    torch.manual_seed(0)
    model = FIDNet().eval().to(device)
    return model, torch.randn(1, 8, h, w, device=device)


def run_compiled(args):
    """The `torch.compile` timing, in this (child) process."""
    device = torch.device(args.device)
    model, x = model_and_input(args.height, args.width, device)
    compiled = torch.compile(model)
    with torch.no_grad():
        t = time.perf_counter()
        compiled(x)
        compile_s = time.perf_counter() - t
        r = timed(lambda: compiled(x), device, args.iters)
    r["compile_s"] = compile_s
    print(json.dumps(r))


def compiled_in_child(args):
    """`torch.compile` in a child process killed after `--compile-limit` seconds."""
    cmd = [sys.executable, os.path.abspath(__file__), "--child-compile", "--device", args.device,
           "--height", str(args.height), "--width", str(args.width), "--iters", str(args.iters)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=args.compile_limit)
    except subprocess.TimeoutExpired:
        return {"skipped": f"did not compile and run within {args.compile_limit} s"}
    if p.returncode != 0:
        return {"skipped": "failed: " + p.stderr.strip().splitlines()[-1] if p.stderr else "failed"}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--compile-limit", type=float, default=60.0)
    ap.add_argument("--json")
    ap.add_argument("--child-compile", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_compile:
        return run_compiled(args)
    device = torch.device(args.device)
    model, x = model_and_input(args.height, args.width, device)
    rep = {
        "torch": torch.__version__,
        "device": torch.cuda.get_device_name(0) if device.type == "cuda" else "cpu",
        "height": args.height,
        "width": args.width,
    }
    with torch.no_grad():
        rep["fp32_eager"] = timed(lambda: model(x), device, args.iters)
        with torch.autocast(device.type, dtype=torch.float16):
            rep["fp16_autocast"] = timed(lambda: model(x), device, args.iters)
    rep["fp32_compile"] = compiled_in_child(args)
    for k in ("fp32_eager", "fp16_autocast", "fp32_compile"):
        r = rep[k]
        text = r.get("skipped") or f"median {r['median_ms']:.2f} ms, min {r['min_ms']:.2f} ms"
        print(f"PyTorch {k:<14} {rep['device']} {args.height}x{args.width}: {text}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rep, f, indent=1)


if __name__ == "__main__":
    main()
