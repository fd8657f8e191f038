"""The Python API against the CLI on the bundled sample: same labels (CPU reference and a GPU adapter,
lavapipe on CPU-only machines), `evaluate` equal to `fidnet eval`, every error case raising its
documented exception with the CLI's message."""

from __future__ import annotations

import ast
import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import fidnet
from conftest import REPO, SAMPLE, SAMPLE_LABEL, SAMPLE_POINTS, cli_error


@pytest.fixture(scope="module")
def points():
    return fidnet.read_scan(SAMPLE)


@pytest.fixture(scope="module")
def cpu():
    return fidnet.Segmenter(device="cpu")


@pytest.fixture(scope="module")
def cli_cpu_label(cli, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli_cpu")
    cli("segment", SAMPLE, "--device", "cpu", "--out", out, "--no-eval")
    return out / "000000.label"


def _gpu_available() -> bool:
    try:
        fidnet.Segmenter(device="gpu", width=8)
        return True
    except fidnet.GpuUnavailableError:
        return False


# ------------------------------------------------------------------------------------------------
# Labels equal to the CLI's


def test_read_scan_matches_file(points):
    raw = np.fromfile(SAMPLE, dtype=np.float32).reshape(-1, 4)
    assert points.shape == (SAMPLE_POINTS, 4) and points.dtype == np.float32
    assert np.array_equal(points.view(np.uint32), raw.view(np.uint32))


def test_cpu_labels_equal_cli(cpu, points, cli_cpu_label, tmp_path):
    cli_bytes = cli_cpu_label.read_bytes()
    ids = cpu.segment(points)
    assert ids.shape == (SAMPLE_POINTS,) and ids.dtype == np.uint32
    assert ids.tobytes() == cli_bytes, "Segmenter.segment differs from fidnet segment --device cpu"
    assert np.array_equal(ids, fidnet.read_label(cli_cpu_label))
    # segment_file, and the learning classes on request
    ids2, learning = cpu.segment_file(SAMPLE, return_learning=True)
    assert ids2.tobytes() == cli_bytes
    assert learning.max() <= 19 and np.array_equal(fidnet.to_original(learning), ids)
    assert np.array_equal(fidnet.to_learning(ids), learning)
    # write_label writes the same bytes
    fidnet.write_label(tmp_path / "a" / "x.label", ids)
    fidnet.write_label(tmp_path / "b.label", learning, learning=True)
    assert (tmp_path / "a" / "x.label").read_bytes() == cli_bytes
    assert (tmp_path / "b.label").read_bytes() == cli_bytes
    print(f"\nCPU: {SAMPLE_POINTS} of {SAMPLE_POINTS} points equal to fidnet segment --device cpu")


def test_gpu_labels_equal_cli(points, cli, tmp_path):
    if not _gpu_available():
        if os.environ.get("FIDNET_REQUIRE_GPU") == "1":
            pytest.fail("FIDNET_REQUIRE_GPU=1 but no GPU adapter (install mesa-vulkan-drivers for lavapipe)")
        pytest.skip("no GPU adapter")
    cli("segment", SAMPLE, "--device", "gpu", "--out", tmp_path, "--no-eval")
    cli_bytes = (tmp_path / "000000.label").read_bytes()
    gpu = fidnet.Segmenter(device="gpu")
    assert gpu.is_gpu and gpu.device.startswith("GPU: ")
    ids = gpu.segment(points)
    assert ids.tobytes() == cli_bytes, "Segmenter(device='gpu') differs from fidnet segment --device gpu"
    print(f"\n{gpu.device}: {SAMPLE_POINTS} of {SAMPLE_POINTS} points equal to fidnet segment --device gpu")


def test_gpu_follows_the_tune_cache(points, cli, tmp_path):
    """A cache written by `fidnet tune` is followed layer by layer; without one the defaults run; a
    damaged one warns and runs the defaults. Labels agree (the variants differ in summation order)."""
    if not _gpu_available():
        if os.environ.get("FIDNET_REQUIRE_GPU") == "1":
            pytest.fail("FIDNET_REQUIRE_GPU=1 but no GPU adapter (install mesa-vulkan-drivers for lavapipe)")
        pytest.skip("no GPU adapter")
    size = dict(height=16, width=128)
    cache = tmp_path / "tune.tsv"
    cli("tune", "--weights", "demo", "--height", "16", "--width", "128", "--tune-cache", cache)
    chosen = {}
    for line in cache.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            _adapter, shape, variant, _ms = line.split("\t")
            chosen[shape] = variant
    tuned = fidnet.Segmenter(device="gpu", tune_cache=cache, **size)
    assert tuned.kernels and all(t for *_, t in tuned.kernels)
    for layer, shape, variant, _ in tuned.kernels:
        assert chosen[shape] == variant, f"{layer}: {variant}, the cache says {chosen[shape]}"
    plain = fidnet.Segmenter(device="gpu", tune_cache=tmp_path / "absent.tsv", **size)
    assert plain.kernels and not any(t for *_, t in plain.kernels)
    damaged = tmp_path / "damaged.tsv"
    damaged.write_text("not\ta cache\n")
    with pytest.warns(UserWarning, match="ignoring the tune cache"):
        fallback = fidnet.Segmenter(device="gpu", tune_cache=damaged, **size)
    assert [k[2] for k in fallback.kernels] == [k[2] for k in plain.kernels]
    a, b = tuned.segment(points), plain.segment(points)
    agree = float(np.mean(a == b))
    assert agree >= 0.999, f"tuned vs default labels agree on {agree:.4%}"
    print(f"\ntuned kernels: {len(tuned.kernels)} layers as the cache says; labels agree {agree:.4%}")


def test_auto_device_matches_cli_choice(cpu, cli, tmp_path):
    auto = fidnet.Segmenter(width=64)
    # The CLI's own choice on this machine, from its `device` line.
    out = cli("segment", SAMPLE, "--width", "64", "--out", tmp_path, "--no-eval").stdout
    line = next(l for l in out.splitlines() if l.startswith("device "))
    chosen = line.split(None, 1)[1]
    if chosen.startswith("GPU: "):
        assert auto.is_gpu and auto.device == chosen, (auto.device, line)
    else:
        assert chosen.startswith("CPU (fast executor"), line
        assert not auto.is_gpu and auto.device == "CPU (fast executor)", (auto.device, line)
    # A CPU rasteriser (lavapipe) is never chosen automatically.
    assert "llvmpipe" not in auto.device and "lavapipe" not in auto.device.lower(), auto.device


def test_input_variants_give_same_labels(cpu, points, cli_cpu_label):
    cli_bytes = cli_cpu_label.read_bytes()
    # float64, and a non-contiguous view of a wider array
    assert cpu.segment(points.astype(np.float64)).tobytes() == cli_bytes
    wide = np.concatenate([points, np.zeros((len(points), 2), np.float32)], axis=1)
    assert cpu.segment(wide[:, :4]).tobytes() == cli_bytes
    # (N, 3): intensity 0, same as a file whose intensities are 0
    xyz0 = points.copy()
    xyz0[:, 3] = 0
    assert np.array_equal(cpu.segment(points[:, :3]), cpu.segment(xyz0))


def _manifest_points(entry):
    # JSON numbers (exact f32 values) or "NaN", "Infinity", "-Infinity", which float() reads.
    return np.array([[float(v) for v in p] for p in entry["points"]], dtype=np.float32)


def test_pcd_binary_compressed_reads_as_binary_and_ascii(cpu):
    """PCD DATA binary_compressed: every compressed file of tests/scan_vectors/ (LZF written by its
    generate.py, field after field; every field type, organized with NaN, padding and multi-count
    fields, ring and intensity fields) gives the manifest's points, bit for bit as the same cloud in
    binary and ascii, and labels as they do; a malformed one raises FormatError naming the file."""
    vec = REPO / "tests" / "scan_vectors"
    manifest = json.loads((vec / "manifest.json").read_text(encoding="utf-8"))
    by_file = {v["file"]: v for v in manifest["vectors"]}
    seen = 0
    for v in manifest["vectors"]:
        if ".compressed" not in v["file"] or "error" in v:
            continue
        ascii_name = v["same_as"]
        got = fidnet.read_scan(vec / v["file"])
        want = _manifest_points(by_file[ascii_name])
        for twin in (ascii_name, ascii_name.replace(".ascii.", ".binary.")):
            t = fidnet.read_scan(vec / twin)
            assert got.shape == t.shape, (v["file"], twin)
            same = (got.view(np.uint32) == t.view(np.uint32)) | (np.isnan(got) & np.isnan(t))
            assert same.all(), (v["file"], twin)
        xyzi = got[:, :4]
        same = (xyzi.view(np.uint32) == want.view(np.uint32)) | (np.isnan(xyzi) & np.isnan(want))
        assert same.all(), v["file"]
        if "ring" in by_file[ascii_name]:
            assert got.shape[1] == 5 and got[:, 4].tolist() == by_file[ascii_name]["ring"], v["file"]
        seen += 1
    assert seen >= 15
    stem = vec / "pcd" / "padding_multicount_ring"
    labels = cpu.segment_file(f"{stem}.compressed.pcd")
    assert np.array_equal(labels, cpu.segment_file(f"{stem}.binary.pcd"))
    assert np.array_equal(labels, cpu.segment_file(f"{stem}.ascii.pcd"))
    bad = vec / "pcd" / "err_lzf_before_start.pcd"
    with pytest.raises(fidnet.FormatError, match="back-reference before the start of the output") as e:
        fidnet.read_scan(bad)
    assert str(bad) in str(e.value)


def test_ring_column(tmp_path):
    seg = fidnet.Segmenter(device="cpu", sensor="hdl32e", width=256)
    rng = np.random.default_rng(1)
    n = 5000
    ring = rng.integers(0, 32, n)
    elev = np.deg2rad(-30.67 + ring * (41.34 / 31))
    az = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(3, 40, n)
    pts = np.stack(
        [r * np.cos(elev) * np.cos(az), r * np.cos(elev) * np.sin(az), r * np.sin(elev), rng.uniform(0, 255, n), ring],
        axis=1,
    ).astype(np.float32)
    ids = seg.segment(pts)
    assert ids.shape == (n,)
    # the ring is used: a scan with the rows shuffled differently gets different input
    assert not np.array_equal(seg.project(pts), seg.project(np.concatenate([pts[:, :4], (31 - ring)[:, None]], 1).astype(np.float32)))


def test_logits_and_project(cpu, points, cli, tmp_path):
    logits = cpu.logits(points)
    assert logits.shape == (20, 64, 2048) and logits.dtype == np.float32
    cli("segment", SAMPLE, "--device", "cpu", "--out", tmp_path, "--no-eval", "--save-logits", tmp_path / "l.npy")
    assert np.array_equal(np.load(tmp_path / "l.npy"), logits)
    inp = cpu.project(points)
    assert inp.shape == (8, 64, 2048) and inp.dtype == np.float32
    cli("project", SAMPLE, "--save-input", tmp_path / "in.npy")
    assert np.array_equal(np.load(tmp_path / "in.npy"), inp)


def test_properties(cpu):
    assert cpu.weights == "demo" and cpu.sensor == "hdl64" and cpu.image_size == (64, 2048)
    assert cpu.post == "nla" and cpu.num_classes == 20 and cpu.parameters > 0
    assert cpu.device == "CPU (fast executor)" and not cpu.is_gpu
    assert "fidnet.Segmenter(" in repr(cpu)
    s = fidnet.Segmenter(fidnet_demo_path(), device="cpu")
    assert s.parameters == cpu.parameters


def fidnet_demo_path() -> Path:
    return REPO / "data" / "demo_w4.safetensors"


def test_demo_weights_equal_file(points, cpu):
    file_model = fidnet.Segmenter(fidnet_demo_path(), device="cpu", width=512)
    demo = fidnet.Segmenter(device="cpu", width=512)
    assert np.array_equal(file_model.segment(points), demo.segment(points))


def test_gil_released(points):
    seg = fidnet.Segmenter(device="cpu", width=512)
    done = threading.Event()
    result = {}

    def work():
        result["ids"] = seg.segment(points)
        done.set()

    t = threading.Thread(target=work)
    spins = 0
    t0 = time.perf_counter()
    t.start()
    while not done.is_set():
        spins += 1
    elapsed = time.perf_counter() - t0
    t.join()
    assert result["ids"].shape == (SAMPLE_POINTS,)
    # while fidnet works (hundreds of ms) this thread keeps running Python
    assert spins > 10_000, f"the main thread ran only {spins} iterations in {elapsed:.2f} s"


def test_class_counts(cpu, points):
    ids = cpu.segment(points)
    counts = fidnet.class_counts(ids)
    assert sum(counts.values()) == SAMPLE_POINTS
    assert list(counts.values()) == sorted(counts.values(), reverse=True)
    assert set(counts) <= set(fidnet.CLASS_NAMES)


# ------------------------------------------------------------------------------------------------
# Evaluation equal to `fidnet eval`


def test_evaluate_equals_cli(cli, cli_cpu_label, tmp_path):
    p = cli("eval", "--gt", SAMPLE_LABEL, "--pred", cli_cpu_label, "--json", tmp_path / "e.json")
    cli_report = json.loads((tmp_path / "e.json").read_text())
    report = fidnet.evaluate(SAMPLE_LABEL, cli_cpu_label)
    table = report.pop("table")
    assert report == cli_report
    assert p.stdout.startswith(table)
    # with scans: IoU by distance
    p = cli("eval", "--gt", SAMPLE_LABEL, "--pred", cli_cpu_label, "--scans", SAMPLE, "--json", tmp_path / "d.json")
    report = fidnet.evaluate(SAMPLE_LABEL, cli_cpu_label, scans=SAMPLE)
    assert p.stdout.startswith(report.pop("table"))
    assert report == json.loads((tmp_path / "d.json").read_text())
    # arrays: the overall numbers
    arrays = fidnet.evaluate(fidnet.read_label(SAMPLE_LABEL), fidnet.read_label(cli_cpu_label))
    arrays.pop("table")
    assert arrays == cli_report["overall"]
    print(f"\nevaluate == fidnet eval: mIoU {100 * cli_report['overall']['miou']:.2f} %")


# ------------------------------------------------------------------------------------------------
# Errors: the documented class, the CLI's message


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "trunc.bin").write_bytes(SAMPLE.read_bytes()[:100])
    (d / "empty.bin").write_bytes(b"")
    (d / "scan.txt").write_bytes(SAMPLE.read_bytes())
    (d / "nan.bin").write_bytes(np.full((10, 4), np.nan, np.float32).tobytes())
    (d / "bad.safetensors").write_bytes((REPO / "data" / "demo_w4.safetensors").read_bytes()[:100])
    (d / "bad.label").write_bytes(b"\x00" * 6)
    (d / "short.label").write_bytes(b"\x00" * 8)
    return d


CLI_CASES = [
    # (name, python call, exception, CLI arguments giving the same message)
    ("missing scan", lambda d: fidnet.read_scan(d / "missing.bin"), fidnet.FileError,
     lambda d: ["project", d / "missing.bin"]),
    ("unknown extension", lambda d: fidnet.read_scan(d / "scan.txt"), fidnet.FormatError,
     lambda d: ["project", d / "scan.txt"]),
    ("truncated scan", lambda d: fidnet.read_scan(d / "trunc.bin"), fidnet.FormatError,
     lambda d: ["project", d / "trunc.bin"]),
    ("empty scan", lambda d: fidnet.read_scan(d / "empty.bin"), fidnet.ScanError,
     lambda d: ["project", d / "empty.bin"]),
    ("segment_file missing", lambda d: fidnet.Segmenter(device="cpu", width=64).segment_file(d / "missing.bin"),
     fidnet.FileError, lambda d: ["segment", d / "missing.bin", "--device", "cpu", "--no-eval", "--out", d / "o"]),
    ("segment_file truncated", lambda d: fidnet.Segmenter(device="cpu", width=64).segment_file(d / "trunc.bin"),
     fidnet.FormatError, lambda d: ["segment", d / "trunc.bin", "--device", "cpu", "--no-eval", "--out", d / "o"]),
    ("all points invalid", lambda d: fidnet.Segmenter(device="cpu", width=64).segment_file(d / "nan.bin"),
     fidnet.ScanError, lambda d: ["segment", d / "nan.bin", "--device", "cpu", "--no-eval", "--out", d / "o", "--width", "64"]),
    ("image size", lambda d: fidnet.Segmenter(width=0, device="cpu"), fidnet.SettingError,
     lambda d: ["segment", SAMPLE, "--width", "0", "--no-eval", "--out", d / "o"]),
    ("knn search even", lambda d: fidnet.Segmenter(post="knn", knn_search=4, device="cpu"), fidnet.SettingError,
     lambda d: ["segment", SAMPLE, "--post", "knn", "--knn-search", "4", "--no-eval", "--out", d / "o"]),
    ("missing weights", lambda d: fidnet.Segmenter(d / "none.safetensors", device="cpu"), fidnet.FileError,
     lambda d: ["segment", SAMPLE, "--weights", d / "none.safetensors", "--device", "cpu", "--no-eval", "--out", d / "o"]),
    ("corrupt weights", lambda d: fidnet.Segmenter(d / "bad.safetensors", device="cpu"), fidnet.WeightsError,
     lambda d: ["segment", SAMPLE, "--weights", d / "bad.safetensors", "--device", "cpu", "--no-eval", "--out", d / "o"]),
    ("no such adapter", lambda d: fidnet.Segmenter(device="gpu", adapter="no-such-adapter-xyz"),
     fidnet.GpuUnavailableError,
     lambda d: ["segment", SAMPLE, "--device", "gpu", "--adapter", "no-such-adapter-xyz", "--no-eval", "--out", d / "o"]),
    ("bad label size", lambda d: fidnet.read_label(d / "bad.label"), fidnet.FormatError,
     lambda d: ["eval", "--gt", d / "bad.label", "--pred", d / "bad.label"]),
    ("evaluate missing", lambda d: fidnet.evaluate(d / "missing.label", SAMPLE_LABEL), fidnet.FileError,
     lambda d: ["eval", "--gt", d / "missing.label", "--pred", SAMPLE_LABEL]),
    ("evaluate lengths", lambda d: fidnet.evaluate(d / "short.label", SAMPLE_LABEL), fidnet.FormatError,
     lambda d: ["eval", "--gt", d / "short.label", "--pred", SAMPLE_LABEL]),
]


@pytest.mark.parametrize("name,call,exc,cli_args", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_error_same_as_cli(name, call, exc, cli_args, bad_files, cli):
    with pytest.raises(exc) as info:
        call(bad_files)
    assert isinstance(info.value, fidnet.Error)
    expected = cli_error(cli(*cli_args(bad_files), check=False))
    assert str(info.value) == expected


# Values the CLI's argument parser (clap) rejects before fidnet sees them raise the library's
# SettingError with the library's message.
PY_CASES = [
    ("unknown format", lambda s: fidnet.read_scan(SAMPLE, format="xyz"), fidnet.SettingError,
     "invalid setting: unknown scan format 'xyz' (known: bin, nuscenes, pcd, ply)"),
    ("unknown sensor", lambda s: fidnet.Segmenter(sensor="foo"), fidnet.SettingError,
     "invalid setting: unknown sensor 'foo' (known: hdl64, hdl32e, vlp32c, os1-64)"),
    ("unknown post", lambda s: fidnet.Segmenter(post="foo"), fidnet.SettingError,
     "invalid setting: unknown post-processing 'foo' (expected nla, knn or none)"),
    ("points 1-D", lambda s: s.segment(np.zeros(12, np.float32)), fidnet.ShapeError,
     "points: expected an (N, 3), (N, 4) or (N, 5) array, found (12,)"),
    ("points 2 columns", lambda s: s.segment(np.zeros((7, 2), np.float32)), fidnet.ShapeError,
     "points: expected an (N, 3), (N, 4) or (N, 5) array, found (7, 2)"),
    ("points not numbers", lambda s: s.segment([["a", "b", "c"]]), fidnet.ShapeError, None),
    ("no points", lambda s: s.segment(np.zeros((0, 4), np.float32)), fidnet.ScanError,
     "points: the scan contains no points"),
    ("all at the origin", lambda s: s.segment(np.zeros((5, 4), np.float32)), fidnet.ScanError, None),
    ("bad ring", lambda s: s.segment(np.array([[1, 2, 3, 0, 1.5]], np.float32)), fidnet.FormatError,
     "points: point 0: ring value 1.5 is not an integer in 0..=65535"),
    ("device", lambda s: fidnet.Segmenter(device="tpu"), fidnet.SettingError,
     "invalid setting: unknown device 'tpu' (known: auto, gpu, cpu)"),
    ("precision", lambda s: fidnet.Segmenter(precision="f64"), fidnet.SettingError,
     "invalid setting: unknown precision 'f64' (known: f32, f16)"),
    ("projection", lambda s: fidnet.Segmenter(projection="cube"), fidnet.SettingError,
     "invalid setting: unknown projection 'cube' (known: auto, spherical, ring)"),
    ("learning class > 19", lambda s: fidnet.to_original(np.array([0, 20], np.uint32)), fidnet.SettingError,
     "invalid setting: point 1: learning class 20 is out of range 0..19"),
    ("negative labels", lambda s: fidnet.write_label("/tmp/x.label", np.array([-1])), fidnet.FormatError,
     "labels: label value -1 is not in 0..=4294967295 (a .label value is a uint32)"),
    ("float labels", lambda s: fidnet.write_label("/tmp/x.label", np.array([1.5])), fidnet.ShapeError,
     "labels: expected an integer array, found dtype float64"),
    ("array lengths", lambda s: fidnet.evaluate(np.zeros(3, np.uint32), np.zeros(4, np.uint32)),
     fidnet.SettingError, "invalid setting: ground truth has 3 labels but the prediction has 4"),
    ("write into a file", lambda s: fidnet.write_label(SAMPLE / "x.label", np.zeros(3, np.uint32)),
     fidnet.FileError, None),
]


@pytest.mark.parametrize("name,call,exc,message", PY_CASES, ids=[c[0] for c in PY_CASES])
def test_error_python_only(name, call, exc, message):
    seg = fidnet.Segmenter(device="cpu", width=64)
    with pytest.raises(exc) as info:
        call(seg)
    if message is not None:
        assert str(info.value) == message
    assert isinstance(info.value, fidnet.Error)


def test_error_hierarchy():
    assert issubclass(fidnet.FileError, OSError)
    for cls in (fidnet.FormatError, fidnet.ScanError, fidnet.WeightsError, fidnet.SettingError,
                fidnet.ShapeError, fidnet.LimitError):
        assert issubclass(cls, ValueError) and issubclass(cls, fidnet.Error)
    assert issubclass(fidnet.GpuUnavailableError, fidnet.GpuError)
    assert issubclass(fidnet.GpuError, RuntimeError) and issubclass(fidnet.InternalError, RuntimeError)


def test_docstrings_and_stubs():
    public = [getattr(fidnet, n) for n in fidnet.__all__ if callable(getattr(fidnet, n))]
    missing = [f.__name__ for f in public if not (f.__doc__ or "").strip()]
    assert not missing, f"no docstring: {missing}"
    for name in ("segment", "segment_file", "logits", "project"):
        assert getattr(fidnet.Segmenter, name).__doc__.strip()
    pkg = Path(fidnet.__file__).parent
    assert (pkg / "__init__.pyi").is_file() and (pkg / "py.typed").is_file()
    stub = ast.parse((pkg / "__init__.pyi").read_text())
    declared = set()
    for node in stub.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            declared.add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            declared.add(node.target.id)
        elif isinstance(node, ast.Assign):
            declared.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.ImportFrom):
            declared.update(a.asname for a in node.names if a.asname)
    missing = [n for n in fidnet.__all__ if n not in declared]
    assert not missing, f"not declared in __init__.pyi: {missing}"
