"""Time the PyTorch twin (and, when onnxruntime is installed, the same model exported to ONNX) on the
CPU, for comparison with `fidnet bench --cpu` on the same machine.

    python3 weights_tools/bench_torch.py [--height 64] [--width 2048] [--threads 2] [--iters 3]

Uses random weights of the released shapes (the timing does not depend on the values).
"""
import argparse
import os
import sys
import tempfile
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from fidnet_torch import FIDNet  # noqa: E402


def median(ts):
    ts = sorted(ts)
    return ts[len(ts) // 2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--iters", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = FIDNet().eval()
    x = torch.randn(1, 8, args.height, args.width)
    with torch.no_grad():
        model(x)
        ts = []
        for _ in range(args.iters):
            t = time.perf_counter()
            model(x)
            ts.append(time.perf_counter() - t)
    print(f"PyTorch {torch.__version__}, {args.threads} threads, {args.height}x{args.width}: "
          f"median {median(ts) * 1e3:.0f} ms over {args.iters} runs")
    try:
        import onnxruntime as ort
    except ImportError:
        print("onnxruntime not installed: skipping the ONNX Runtime timing")
        return
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "fidnet.onnx")
        torch.onnx.export(model, (x,), path, input_names=["x"], output_names=["logits"], opset_version=17,
                          dynamo=False)
        so = ort.SessionOptions()
        so.intra_op_num_threads = args.threads
        sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        feed = {"x": x.numpy()}
        sess.run(None, feed)
        ts = []
        for _ in range(args.iters):
            t = time.perf_counter()
            sess.run(None, feed)
            ts.append(time.perf_counter() - t)
    print(f"ONNX Runtime {ort.__version__}, {args.threads} threads, {args.height}x{args.width}: "
          f"median {median(ts) * 1e3:.0f} ms over {args.iters} runs")


if __name__ == "__main__":
    main()
