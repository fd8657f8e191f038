#!/usr/bin/env python3
"""Soak and kill trials of `fidnet segment` (issue 13): many frames through one process, resident
memory sampled at the start, middle and end, no temporary file left, every `.label` complete; then
runs killed with SIGKILL at random points, after each of which every `.label` present must be
complete, and a rerun must finish the set.

    python3 benches/soak.py [--frames 1000] [--kills 20] [--fidnet target/release/fidnet] [--json F]

Frames are the bundled sample and the real scans of tests/data, copied and perturbed (jitter, dropped
points, a few NaN intensities, a reversed point order). Standard library only.
"""

import argparse
import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SOURCES = [
    ("data/sample/000000.bin", 4),
    ("tests/data/rellis3d_velodyne_vlp32c_000104.bin", 4),
    ("tests/data/rellis3d_ouster_os1_64_000104.bin", 4),
    ("tests/data/nuscenes_hdl32e_LIDAR_TOP_1532402927647951.pcd.bin", 5),
]


def read_points(path, cols):
    data = open(path, "rb").read()
    n = len(data) // (4 * cols)
    vals = struct.unpack(f"<{n * cols}f", data[: n * cols * 4])
    return [list(vals[i * cols: i * cols + 4]) for i in range(n)]


def perturbed(points, rng):
    """A copy with jitter, dropped points, some NaN intensities and maybe a reversed order."""
    keep = rng.uniform(0.6, 1.0)
    out = []
    for p in points:
        if rng.random() > keep:
            continue
        q = [p[0] + rng.gauss(0, 0.01), p[1] + rng.gauss(0, 0.01), p[2], p[3]]
        if rng.random() < 0.0005:
            q[3] = float("nan")
        out.append(q)
    if rng.random() < 0.3:
        out.reverse()
    return out


def make_frames(folder, count, seed):
    rng = random.Random(seed)
    sources = [read_points(os.path.join(ROOT, p), c) for p, c in SOURCES]
    sizes = {}
    os.makedirs(folder, exist_ok=True)
    for i in range(count):
        pts = perturbed(sources[i % len(sources)], rng)
        name = f"{i:06d}.bin"
        with open(os.path.join(folder, name), "wb") as f:
            f.write(struct.pack(f"<{len(pts) * 4}f", *[v for p in pts for v in p]))
        sizes[f"{i:06d}"] = len(pts)
    return sizes


def rss_kib(pid):
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def check_labels(out, sizes, require_all):
    """Every .label present is complete (4 bytes a point); with require_all, every scan has one."""
    present, bad = 0, []
    for stem, n in sizes.items():
        p = os.path.join(out, f"{stem}.label")
        if os.path.exists(p):
            present += 1
            if os.path.getsize(p) != 4 * n:
                bad.append(stem)
        elif require_all:
            bad.append(stem + " (missing)")
    temps = [f for f in os.listdir(out) if f.endswith(".tmp")] if os.path.isdir(out) else []
    return present, bad, temps


def segment_cmd(args, scans, out, device, width, height):
    cmd = [args.fidnet, "segment", scans, "--out", out, "--device", device, "--width", str(width),
           "--no-eval"]
    if height:
        cmd += ["--height", str(height)]
    return cmd


def soak(args, scans, sizes, device, width, height, tmp):
    out = os.path.join(tmp, f"out-{device}-{height or 64}x{width}")
    cmd = segment_cmd(args, scans, out, device, width, height)
    t0 = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    marks = {1: "start", len(sizes) // 2: "middle", len(sizes) - 1: "end"}
    rss = {}
    done = 0
    for line in proc.stdout:
        if line.startswith("["):
            done += 1
            if done in marks:
                rss[marks[done]] = rss_kib(proc.pid)
    code = proc.wait()
    present, bad, temps = check_labels(out, sizes, True)
    r = {"device": device, "size": f"{height or 64}x{width}", "frames": len(sizes), "exit": code,
         "seconds": round(time.time() - t0, 1), "rss_kib": rss, "labels_complete": present - len(bad),
         "bad_labels": bad, "temp_files_left": temps}
    vals = [v for v in rss.values() if v]
    r["rss_growth_start_to_end"] = round(rss["end"] / rss["start"] - 1, 4) if len(vals) == 3 else None
    print(json.dumps(r), flush=True)
    return r


def kill_trials(args, scans, sizes, tmp, rng):
    out = os.path.join(tmp, "out-kill")
    trials = []
    for k in range(args.kills):
        proc = subprocess.Popen(segment_cmd(args, scans, out, "cpu", 512, None),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.2, args.kill_window))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        present, bad, temps = check_labels(out, sizes, False)
        trials.append({"trial": k, "labels_present": present, "incomplete": bad,
                       "temp_files": len(temps)})
    code = subprocess.call(segment_cmd(args, scans, out, "cpu", 512, None),
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    present, bad, temps = check_labels(out, sizes, True)
    return {"trials": trials, "rerun_exit": code, "rerun_complete": present - len(bad),
            "rerun_bad": bad, "temp_files_after_rerun": temps,
            "any_incomplete": any(t["incomplete"] for t in trials)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--kill-frames", type=int, default=200, help="frames in the kill-trial folder")
    ap.add_argument("--kill-window", type=float, default=4.0, help="kill within this many seconds")
    ap.add_argument("--fidnet", default=os.path.join(ROOT, "target/release/fidnet"))
    ap.add_argument("--gpu-frames", type=int, default=0,
                    help="also soak on the GPU (lavapipe) at 16x512 over this many of the frames")
    ap.add_argument("--only-kills", action="store_true", help="run the kill trials alone")
    ap.add_argument("--json")
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="fidnet-soak-")
    rng = random.Random(7)
    try:
        report = {"soak": []}
        if not args.only_kills:
            scans = os.path.join(tmp, "scans")
            sizes = make_frames(scans, args.frames, 1)
            report["soak"].append(soak(args, scans, sizes, "cpu", 512, None, tmp))
        if args.gpu_frames and not args.only_kills:
            gpu_scans = os.path.join(tmp, "gpu-scans")
            gpu_sizes = make_frames(gpu_scans, args.gpu_frames, 3)
            report["soak"].append(soak(args, gpu_scans, gpu_sizes, "gpu", 512, 16, tmp))
        kill_scans = os.path.join(tmp, "kill-scans")
        kill_sizes = make_frames(kill_scans, args.kill_frames, 2)
        report["kills"] = kill_trials(args, kill_scans, kill_sizes, tmp, rng)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    ok = all(r["exit"] == 0 and not r["bad_labels"] and not r["temp_files_left"]
             for r in report["soak"])
    k = report["kills"]
    ok &= k["rerun_exit"] == 0 and not k["rerun_bad"] and not k["any_incomplete"]
    ok &= not k["temp_files_after_rerun"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
