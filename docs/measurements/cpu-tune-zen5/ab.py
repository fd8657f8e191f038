"""A/B of `fidnet segment --device cpu` without and with the CPU tune cache, per vector path:
tunes each path into its own cache, then interleaves R rounds of (untuned, tuned) whole commands."""
import os, subprocess, sys, time, tempfile, json
root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
exe = f"{root}/target/release/fidnet"
rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 4
width = sys.argv[2] if len(sys.argv) > 2 else "2048"
res = {}
for path in ["avx512", "avx2"]:
    env = dict(os.environ, FIDNET_CPU_PATH=path)
    cache = f"/tmp/cpu-tune-{path}-{width}.tsv"
    if os.path.exists(cache):
        os.remove(cache)
    out = subprocess.run([exe, "tune", "--device", "cpu", "--width", width, "--tune-cache", cache],
                         env=env, capture_output=True, text=True, check=True).stdout
    print(f"== {path}\n{out}", flush=True)
    times = {"untuned": [], "tuned": []}
    for r in range(rounds):
        for what, c in [("untuned", "/tmp/no-such-cache.tsv"), ("tuned", cache)]:
            d = tempfile.mkdtemp()
            t = time.time()
            subprocess.run([exe, "segment", "--device", "cpu", "--weights", "random", "--width", width,
                            f"{root}/data/sample/000000.bin", "--no-eval", "--tune-cache", c,
                            "--out", d], env=env, capture_output=True, check=True)
            times[what].append(time.time() - t)
    res[path] = times
    print(path, {k: f"min {min(v)*1e3:.0f} ms, all " + " ".join(f"{x*1e3:.0f}" for x in v)
                 for k, v in times.items()}, flush=True)
print(json.dumps(res))
