"""Throughput of fidnet.ray.label_dataset on the CPU path: scans/s for 1 and 2 actors at 64×2048 and
64×512, with `fidnet segment` (one process, all cores) on the same scans for reference.

A benchmark, not a test. It starts Ray, so run it only inside a network namespace with just `lo`:

    unshare -n sh -c 'ip link set lo up; python/.venv/bin/python python/bench/ray_throughput.py [--scans 23]'
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import fidnet_bin, make_sequence  # noqa: E402

import ray  # noqa: E402

import fidnet.ray  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--widths", default="2048,512")
    ap.add_argument("--actors", default="1,2")
    ap.add_argument("--cpus", type=int, default=os.cpu_count())
    ap.add_argument("--json")
    a = ap.parse_args()
    with open("/proc/net/dev") as f:
        ifaces = [l.split(":")[0].strip() for l in f.readlines()[2:]]
    if ifaces != ["lo"]:
        sys.exit(f"run inside `unshare -n` (interfaces here: {ifaces})")
    tmp = Path(tempfile.mkdtemp(prefix="fidnet-bench-"))
    seq = make_sequence(tmp / "data")
    n = len(os.listdir(seq / "velodyne"))
    ray.init(num_cpus=a.cpus, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    rows = []
    for width in map(int, a.widths.split(",")):
        t = time.perf_counter()
        subprocess.run([str(fidnet_bin()), "segment", str(seq), "--device", "cpu", "--width", str(width),
                        "--out", str(tmp / f"cli{width}"), "--no-eval"], check=True, capture_output=True)
        cli_s = time.perf_counter() - t
        rows.append({"what": "fidnet segment", "width": width, "actors": "-", "scans": n, "seconds": cli_s,
                     "scans_per_second": n / cli_s})
        print(rows[-1], flush=True)
        for actors in map(int, a.actors.split(",")):
            out = tmp / f"ray{width}_{actors}"
            s = fidnet.ray.label_dataset(seq, out, num_actors=actors, batch_size=2, device="cpu", width=width)
            same = all((out / p.relative_to(tmp / f"cli{width}")).read_bytes() == p.read_bytes()
                       for p in (tmp / f"cli{width}").rglob("*.label"))
            rows.append({"what": "fidnet.ray", "width": width, "actors": actors, "scans": s.labelled,
                         "seconds": s.seconds, "scans_per_second": s.scans_per_second, "equal_to_cli": same})
            print(rows[-1], flush=True)
    print(f"\n| path | image | actors | scans | time (s) | scans/s |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['what']} | 64×{r['width']} | {r['actors']} | {r['scans']} | {r['seconds']:.1f} | "
              f"{r['scans_per_second']:.2f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    ray.shutdown()


if __name__ == "__main__":
    main()
