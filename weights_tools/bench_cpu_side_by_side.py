"""Time fidnet's CPU executors, ONNX Runtime, OpenVINO and PyTorch on the same machine in one run,
so the ratios fidnet / ORT and fidnet / OpenVINO are measured, not remembered.

    python3 weights_tools/bench_cpu_side_by_side.py [--sizes 64x2048,64x512] [--threads 2] [--iters 3]
        [--pairs 5] [--cpu-paths avx512,avx2,portable] [--executors fast,reference] [--bf16]
        [--openvino-isas ,AVX2] [--fidnet target/release/fidnet] [--json out.json]

It first prints the CPU (model, family/model, the vector extensions it has). `--cpu-paths` runs every
fidnet measurement once per vector path (`FIDNET_CPU_PATH`; default: the widest this CPU has), so an
AVX-512 machine also times its AVX2 path; `--bf16` adds `fidnet segment --precision bf16` beside
OpenVINO's bf16 hint (on a CPU without bf16 instructions OpenVINO runs its hint in f32 and fidnet
refuses: that row is then left out). `--openvino-isas` also runs OpenVINO with oneDNN's
`ONEDNN_MAX_CPU_ISA` cap (e.g. `AVX2`), which its CPU plugin's kernels obey, so fidnet's AVX2 path
meets OpenVINO's AVX2 kernels on an AVX-512 machine (ONNX Runtime's MLAS has no such cap: it runs its
widest kernels).

For each size it runs, in this order and interleaved round by round (so a change in the machine's
load hits every contestant alike):
* `fidnet bench --cpu --cpu-executor fast` and `... reference` on the bundled sample scan with random
  weights of the released shapes: the network's time (stem … argmax) and the whole frame (projection →
  labels), min over runs;
* PyTorch eager and ONNX Runtime (CPU provider; the same PyTorch model exported to ONNX opset 17) on
  an input of that size: the forward pass alone, min over runs;
* OpenVINO's CPU plugin on the same ONNX file, compiled with `INFERENCE_PRECISION_HINT` f32 and
  (with `--bf16`) bf16, each in a worker process of its own: the forward alone, min over runs;
* the whole `fidnet segment --device cpu` command at that size (`--height`/`--width`; process start,
  weight loading and preparation, projection, network, post-processing, writing the labels), min over
  runs, with its peak resident memory (GNU time's maximum resident set size). It runs in `--pairs`
  pairs, each the command on every path followed by one ORT and one OpenVINO forward, back to back,
  so that they see the same machine: this VM's speed drifts by up to 2x within minutes. Reported: the
  ratios of the minima and the median of the per-pair ratios.

Timings are min-of-N because the machine may be shared; `uptime`'s load is printed before and after.
PyTorch and ORT run in worker processes of their own (see `worker`).
Needs torch, onnxruntime and openvino (pip install torch onnxruntime onnx openvino); CI needs none.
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


def cpu_description():
    """The CPU's model, family/model and vector extensions, from /proc/cpuinfo."""
    info = {}
    if os.path.exists("/proc/cpuinfo"):
        for line in open("/proc/cpuinfo"):
            k, _, v = line.partition(":")
            info.setdefault(k.strip(), v.strip())
    flags = info.get("flags", "").split()
    vec = [f for f in flags if f.startswith(("avx", "fma", "amx", "sse4_2"))]
    return (f"{info.get('model name', '?')} (family {info.get('cpu family', '?')} model "
            f"{info.get('model', '?')}), {os.cpu_count()} logical CPUs; vector extensions: "
            f"{' '.join(vec) or 'none'}")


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


def openvino_worker(h, w, threads, iters, onnx_path, precision):
    """`--worker openvino-f32|openvino-bf16`: OpenVINO's CPU plugin on `onnx_path` with that
    inference precision hint (latency mode, `threads` threads); prints the min over `iters` forwards
    after one warm-up, and the precision the plugin actually runs."""
    import numpy as np
    import openvino as ov

    core = ov.Core()
    cfg = {"INFERENCE_PRECISION_HINT": precision, "INFERENCE_NUM_THREADS": threads,
           "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
    compiled = core.compile_model(onnx_path, "CPU", cfg)
    req = compiled.create_infer_request()
    x = np.random.default_rng(0).standard_normal((1, 8, h, w), dtype=np.float32)
    ov_ms = best(lambda: req.infer({0: x}), iters)
    ran = str(compiled.get_property("INFERENCE_PRECISION_HINT"))
    print(json.dumps({"ov": ov_ms, "ran": ran, "versions": f"OpenVINO {ov.__version__}"}),
          flush=True)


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


def segment_cmd(binary, h, w, out, precision):
    """The whole `fidnet segment --device cpu` command at `h` × `w` (random released-shape weights)."""
    return [binary, "segment", SCAN, "--device", "cpu", "--weights", "random", "--height", str(h),
            "--width", str(w), "--precision", precision, "--no-eval", "--out", out]


def path_env(env, path):
    """`env` with FIDNET_CPU_PATH set to `path` (`None`: unset, the widest path)."""
    e = dict(env)
    e.pop("FIDNET_CPU_PATH", None)
    if path:
        e["FIDNET_CPU_PATH"] = path
    return e


def label(path, what):
    return f"fidnet [{path or 'widest'}] {what}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="64x2048,64x512")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--pairs", type=int, default=5,
                    help="whole-command runs, each followed by one ORT and one OpenVINO forward")
    ap.add_argument("--rounds", type=int, default=1, help="repeat every measurement this many rounds")
    ap.add_argument("--cpu-paths", default="",
                    help="comma-separated FIDNET_CPU_PATH values (portable, avx2, avx512); "
                         "empty: the widest this CPU has")
    ap.add_argument("--executors", default="fast,reference", help="`fidnet bench` executors")
    ap.add_argument("--bf16", action="store_true",
                    help="also fidnet --precision bf16 and OpenVINO's bf16 hint")
    ap.add_argument("--openvino-isas", default="",
                    help="comma-separated ONEDNN_MAX_CPU_ISA caps for OpenVINO (e.g. ',AVX2': "
                         "uncapped and AVX2), so a narrower fidnet path meets OpenVINO on the "
                         "same instructions")
    ap.add_argument("--fidnet", default=os.path.join(REPO, "target", "release", "fidnet"))
    ap.add_argument("--json")
    ap.add_argument("--worker", choices=("torch", "ort", "openvino-f32", "openvino-bf16"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--size", help=argparse.SUPPRESS)
    ap.add_argument("--onnx", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        h, w = (int(v) for v in args.size.split("x"))
        if args.worker.startswith("openvino"):
            return openvino_worker(h, w, args.threads, args.iters, args.onnx,
                                   args.worker.split("-")[1])
        run = torch_worker if args.worker == "torch" else ort_worker
        return run(h, w, args.threads, args.iters, args.onnx)
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
    paths = [p for p in args.cpu_paths.split(",") if p] or [None]
    ov_kinds = ["openvino-f32"] + (["openvino-bf16"] if args.bf16 else [])
    isas = [i for i in args.openvino_isas.split(",")] or [""]
    print(f"CPU: {cpu_description()}")
    print(f"load before {load()}, {args.threads} threads, min of {args.iters} runs x {args.rounds} rounds")
    results = []
    tmp_dir = tempfile.TemporaryDirectory()
    tmp = tmp_dir.name
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.split("x"))
        best = {}
        pair_ratios = {}
        versions = set()
        ran = {}
        left_out = set()

        def keep(k, v):
            best[k] = v if k not in best else min(best[k], v)

        def ov_forwards(iters):
            out = {}
            for kind in ov_kinds:
                # bf16 needs AVX-512 (AVX512-BF16, AMX): under a narrower cap OpenVINO refuses it.
                for isa in (isas if kind == "openvino-f32" else [""]):
                    e = dict(env)
                    if isa:
                        e["ONEDNN_MAX_CPU_ISA"] = isa
                    name = kind + (f" (ONEDNN_MAX_CPU_ISA={isa})" if isa else "")
                    try:
                        r = worker(kind, h, w, args.threads, iters, onnx_path, e)
                    except subprocess.CalledProcessError:
                        if name not in left_out:
                            left_out.add(name)
                            print(f"  (left out: {name} failed at {h}x{w})", flush=True)
                        continue
                    versions.add(r["versions"])
                    ran[name] = r["ran"]
                    out[name] = r["ov"]
            return out

        for _ in range(args.rounds):
            for path in paths:
                for ex in [e for e in args.executors.split(",") if e]:
                    if ex == "reference" and path != paths[0]:
                        continue  # the reference has no vector paths
                    net, frame, rss = fidnet_bench(args.fidnet, ex, h, w, path_env(env, path),
                                                   args.iters)
                    keep(label(path, f"{ex} network"), net)
                    keep(label(path, f"{ex} frame"), frame)
                    if rss:
                        best[label(path, f"{ex} bench peak RSS MiB")] = rss / 2**20
            onnx_path = os.path.join(tmp, f"fidnet_{h}x{w}.onnx")
            t = worker("torch", h, w, args.threads, args.iters, onnx_path, env)
            o = worker("ort", h, w, args.threads, args.iters, onnx_path, env)
            versions.update([t["versions"], o["versions"]])
            keep("PyTorch forward", t["pt"][0])
            keep("ORT forward", o["ort"][0])
            keep("ORT forward, process CPU", o["ort"][1])
            for kind, v in ov_forwards(args.iters).items():
                keep(f"{kind} forward", v[0])
                keep(f"{kind} forward, process CPU", v[1])
            precisions = ["f32"] + (["bf16"] if args.bf16 else [])
            with tempfile.TemporaryDirectory() as d:
                for i in range(args.pairs):
                    seg = {}
                    for path in paths:
                        for prec in precisions:
                            out = os.path.join(d, f"{i}-{path}-{prec}")
                            try:
                                wall, cpu, rss = run_timed(
                                    segment_cmd(args.fidnet, h, w, out, prec), path_env(env, path))
                            except RuntimeError as e:
                                if i == 0:
                                    print(f"  (left out: {label(path, prec)}: "
                                          f"{str(e).strip().splitlines()[-1]})")
                                continue
                            k = label(path, f"segment {prec} (whole command)")
                            keep(k, wall * 1e3)
                            keep(label(path, f"segment {prec}, CPU (user + sys)"), cpu * 1e3)
                            best[label(path, f"segment {prec} peak RSS MiB")] = rss / 2**20
                            seg[(path, prec)] = wall * 1e3
                    o_wall, o_cpu = worker("ort", h, w, args.threads, 1, onnx_path, env)["ort"]
                    keep("ORT forward", o_wall)
                    keep("ORT forward, process CPU", o_cpu)
                    ovs = {k: v[0] for k, v in ov_forwards(1).items()}
                    for kind, v in ovs.items():
                        keep(f"{kind} forward", v)
                    for (path, prec), ms in seg.items():
                        what = label(path, "segment " + prec)
                        if prec == "f32":
                            pair_ratios.setdefault(f"{what} / ORT", []).append(ms / o_wall)
                        for kind, v in ovs.items():
                            if kind.startswith(f"openvino-{prec}"):
                                pair_ratios.setdefault(f"{what} / {kind}", []).append(ms / v)
        print(f"\n{h}x{w} ({', '.join(sorted(versions))}; OpenVINO ran "
              f"{', '.join(f'{k}: {v}' for k, v in ran.items())})")
        for k, v in best.items():
            unit = "" if "MiB" in k else " ms"
            print(f"  {k:<60} {v:10.1f}{unit}")
        ratios = {}
        for k, v in list(best.items()):
            if "MiB" in k or "CPU" in k or not k.startswith(("fidnet", "PyTorch")):
                continue
            prec = "bf16" if "bf16" in k else "f32"
            peers = [p for p in best if p.endswith(" forward") and (
                p.startswith(f"openvino-{prec}") or (prec == "f32" and p == "ORT forward"))]
            for peer in peers:
                ratios[f"{k} / {peer}"] = v / best[peer]
        # CPU time (user + sys of the whole command against the peer process's during its
        # forwards): on a loaded machine wall time includes waiting for a core, CPU time does not.
        for k, v in list(best.items()):
            if not (k.startswith("fidnet") and k.endswith(", CPU (user + sys)")):
                continue
            prec = "bf16" if "bf16" in k else "f32"
            for peer in [p for p in best if p.endswith(" forward, process CPU") and (
                    p.startswith(f"openvino-{prec}") or (prec == "f32" and p.startswith("ORT")))]:
                ratios[f"{k} / {peer}"] = v / best[peer]
        for k, r in ratios.items():
            print(f"  ratio of minima {k:<90} {r:6.2f}")
        for k, rs in pair_ratios.items():
            med = statistics.median(rs)
            ratios[f"{k}, median of pairs"] = med
            print(f"  median of pairs {k:<90} {med:6.2f}  ({', '.join(f'{r:.2f}' for r in rs)})")
        results.append({"height": h, "width": w, "versions": sorted(versions), "openvino_ran": ran,
                        "cpu": cpu_description(), "ms": best, "ratios": ratios})
    print(f"\nload after {load()}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
