#!/usr/bin/env python3
"""Tables of the side-by-side runs (side_by_side.sh) for README.md: per adapter folder and size,
each configuration's whole frame and GPU network + argmax (best and median over its runs'
medians), the ratio of the best to fully tuned's best, and the variant of every layer under the
rule beside the tuned one.  python3 summarize.py lavapipe swiftshader"""
import glob
import json
import os
import re
import sys

NETWORK = {"input", "stem", "layer1", "layer2", "layer3", "layer4", "head", "argmax"}
ORDER = ["old", "rule", "budget1", "budget2", "tuned"]
NAMES = {
    "old": "no cache, before the rule (`direct-128x128` everywhere)",
    "rule": "no cache, the rule",
    "budget1": "first use, `--tune-budget` (first run)",
    "budget2": "first use (the run after)",
    "tuned": "fully tuned (`fidnet tune`)",
}


def runs(folder):
    out = {}
    for f in sorted(glob.glob(os.path.join(folder, "*_r*.json"))):
        m = re.match(r"(\w+?)_(\d+x\d+)_r(\d+)\.json", os.path.basename(f))
        d = json.load(open(f))
        net = sum(s["median_ms"] for s in d["stages"] if s["name"] in NETWORK)
        out.setdefault(m.group(2), {}).setdefault(m.group(1), []).append(
            (d["frame_ms"]["median"], net, d["variants"])
        )
    return out


def table(folder):
    for size, confs in runs(folder).items():
        print(f"\n### {folder}, {size}\n")
        print("| configuration | runs | frame best / median (ms) | network + argmax best (ms) | best ÷ tuned best |")
        print("|---|---:|---:|---:|---:|")
        tuned = min(f for f, _, _ in confs.get("tuned", [(float("nan"), 0, [])]))
        for c in [c for c in ORDER if c in confs]:
            fr = sorted(f for f, _, _ in confs[c])
            nets = min(n for _, n, _ in confs[c])
            print(f"| {NAMES[c]} | {len(fr)} | {fr[0]:,.0f} / {fr[len(fr) // 2]:,.0f} | {nets:,.0f} | {fr[0] / tuned:.2f}× |")
        if "rule" in confs and "tuned" in confs:
            rule, tuned_v = confs["rule"][0][2], confs["tuned"][0][2]
            print(f"\nPer layer ({folder}, {size}): the rule's variant beside the tuner's\n")
            print("| layer | shape | rule | tuned | same |")
            print("|---|---|---|---|---|")
            for a, b in zip(rule, tuned_v):
                same = "yes" if a["variant"] == b["variant"] else "**no**"
                print(f"| {a['layer']} | `{a['shape']}` | {a['variant']} | {b['variant']} | {same} |")


for folder in sys.argv[1:]:
    table(folder)
