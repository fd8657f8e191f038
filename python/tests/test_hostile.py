"""Issue 25 on the Python API: any NumPy layout gives the labels of the C-ordered array (and of the
CLI on the same file), every bad argument raises a `fidnet.Error` subclass, arrays meet the limits
files meet with the same messages, `write_label` never replaces a scan, ring values past the rows and
unknown ids in `evaluate` are errors (or, for ids, counted with unknown_ids="warn"), and the stale-
temporary-file cleanup never removes an input."""

from __future__ import annotations

import os

import numpy as np
import pytest

import fidnet
from conftest import SAMPLE, SAMPLE_POINTS, cli_error


@pytest.fixture(scope="module")
def points():
    return fidnet.read_scan(SAMPLE)


@pytest.fixture(scope="module")
def cpu():
    return fidnet.Segmenter(device="cpu")


@pytest.fixture(scope="module")
def cli_bytes(cli, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    cli("segment", SAMPLE, "--device", "cpu", "--out", out, "--no-eval")
    return (out / "000000.label").read_bytes()


# ------------------------------------------------------------------------------------------------
# Memory layouts


def test_fortran_order_gives_the_cli_labels(cpu, points, cli_bytes):
    f = np.asfortranarray(points)
    assert f.flags.f_contiguous and not f.flags.c_contiguous
    assert cpu.segment(f).tobytes() == cli_bytes
    # float64 in Fortran order, and a non-native byte order.
    assert cpu.segment(np.asfortranarray(points.astype(np.float64))).tobytes() == cli_bytes
    assert cpu.segment(points.astype(">f4")).tobytes() == cli_bytes
    # A read-only array.
    ro = points.copy()
    ro.flags.writeable = False
    assert cpu.segment(ro).tobytes() == cli_bytes


def test_reversed_and_strided_views(cpu, points, cli_bytes):
    # Reversed rows: the labels of the C-ordered copy of the same view.
    rev = points[::-1]
    assert rev.strides[0] < 0
    assert np.array_equal(cpu.segment(rev), cpu.segment(np.ascontiguousarray(rev)))
    # Every second row of a doubled array, in Fortran order: the same points.
    doubled = np.asfortranarray(np.repeat(points, 2, axis=0))
    assert cpu.segment(doubled[::2]).tobytes() == cli_bytes


def test_fortran_five_columns_with_ring():
    seg = fidnet.Segmenter(device="cpu", sensor="hdl32e", width=256)
    rng = np.random.default_rng(3)
    n = 3000
    ring = rng.integers(0, 32, n)
    pts = np.stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), rng.uniform(-2, 2, n),
                    rng.uniform(0, 1, n), ring], axis=1).astype(np.float32)
    assert np.array_equal(seg.segment(np.asfortranarray(pts)), seg.segment(pts))
    assert np.array_equal(seg.project(np.asfortranarray(pts)), seg.project(pts))


# ------------------------------------------------------------------------------------------------
# Every bad argument is a fidnet.Error


BAD_ARGUMENTS = [
    ("width=-5", lambda: fidnet.Segmenter(device="cpu", width=-5), fidnet.SettingError),
    ("width=2**70", lambda: fidnet.Segmenter(device="cpu", width=2**70), fidnet.SettingError),
    ("height='x'", lambda: fidnet.Segmenter(device="cpu", height="x"), fidnet.SettingError),
    ("capacity=-1", lambda: fidnet.Segmenter(device="cpu", capacity=-1), fidnet.SettingError),
    ("knn_k=-1", lambda: fidnet.Segmenter(device="cpu", post="knn", knn_k=-1), fidnet.SettingError),
    ("seed=-1", lambda: fidnet.Segmenter(device="cpu", seed=-1), fidnet.SettingError),
    ("fov_up='a'", lambda: fidnet.Segmenter(device="cpu", fov_up="a"), fidnet.SettingError),
    ("unknown keyword", lambda: fidnet.Segmenter(device="cpu", colour="red"), fidnet.SettingError),
    ("weights=3", lambda: fidnet.Segmenter(3, device="cpu"), fidnet.SettingError),
    ("object array", lambda: SEG.segment(np.array([[1.0, 2.0, 3.0]], dtype=object)), fidnet.ShapeError),
    ("string array", lambda: SEG.segment(np.array([["1", "2", "3"]])), fidnet.ShapeError),
    ("complex array", lambda: SEG.segment(np.ones((4, 3), np.complex64)), fidnet.ShapeError),
    ("ragged list", lambda: SEG.segment([[1, 2, 3], [1, 2]]), fidnet.ShapeError),
    ("None", lambda: SEG.segment(None), fidnet.ShapeError),
    ("3-D array", lambda: SEG.segment(np.zeros((2, 3, 4), np.float32)), fidnet.ShapeError),
    ("return_learning='x'", lambda: SEG.segment(np.ones((3, 4), np.float32), return_learning="x"),
     fidnet.SettingError),
    ("negative id", lambda: fidnet.write_label("/tmp/fidnet-neg.label", np.array([3, -4])), fidnet.FormatError),
    ("id 2**40", lambda: fidnet.write_label("/tmp/fidnet-big.label", np.array([2**40])), fidnet.FormatError),
    ("id list with str", lambda: fidnet.write_label("/tmp/fidnet-s.label", [1, "a"]), fidnet.ShapeError),
    ("2-D labels", lambda: fidnet.to_learning(np.zeros((2, 2), np.uint32)), fidnet.ShapeError),
    ("learning=-1", lambda: fidnet.to_original(np.array([-1])), fidnet.FormatError),
    ("path=5", lambda: fidnet.read_scan(5), fidnet.SettingError),
    ("format=7", lambda: fidnet.read_scan(SAMPLE, format=7), fidnet.SettingError),
    ("parse_scan(str)", lambda: fidnet.parse_scan("abc", "x.bin"), fidnet.SettingError),
    ("evaluate unknown_ids", lambda: fidnet.evaluate(np.zeros(2, np.uint32), np.zeros(2, np.uint32),
                                                     unknown_ids="maybe"), fidnet.SettingError),
    ("class_counts floats", lambda: fidnet.class_counts(np.array([0.5])), fidnet.ShapeError),
]

SEG = None


@pytest.mark.parametrize("name,call,exc", BAD_ARGUMENTS, ids=[c[0] for c in BAD_ARGUMENTS])
def test_every_bad_argument_is_a_fidnet_error(name, call, exc):
    global SEG
    if SEG is None:
        SEG = fidnet.Segmenter(device="cpu", width=64)
    with pytest.raises(fidnet.Error) as info:
        call()
    assert isinstance(info.value, exc), f"{name}: {type(info.value).__name__}: {info.value}"
    assert str(info.value)


# ------------------------------------------------------------------------------------------------
# Limits: arrays as files


def test_array_points_limit_has_the_files_message(cpu, cli, tmp_path):
    n = 4_000_001
    big = np.zeros((n, 4), np.float32)
    big[:, 0] = 10.0
    with pytest.raises(fidnet.LimitError) as info:
        cpu.segment(big)
    path = tmp_path / "big.bin"
    big.tofile(path)
    msg = cli_error(cli("segment", path, "--device", "cpu", "--no-eval", "--out", tmp_path / "o", check=False))
    assert str(info.value) == msg.replace(str(path), "points")
    assert str(info.value) == "points: points in the scan: 4000001 exceeds the limit of 4000000"
    # 10,000,000 points (160 MB as float32) are refused from the shape, before any copy.
    view = np.broadcast_to(np.zeros(4, np.float64), (10_000_000, 4))
    with pytest.raises(fidnet.LimitError, match="10000000 exceeds the limit of 4000000"):
        cpu.segment(view)
    with pytest.raises(fidnet.LimitError, match="labels: labels in the array: 10000000 exceeds the limit of 4000000"):
        fidnet.to_learning(np.broadcast_to(np.uint32(10), (10_000_000,)))


# ------------------------------------------------------------------------------------------------
# Outputs, rings, ids, cleanup


def test_write_label_never_replaces_a_scan(tmp_path, points):
    scan = tmp_path / "000000.bin"
    points.tofile(scan)
    before = scan.read_bytes()
    for name in ("000000.bin", "a.pcd", "b.ply", "n.pcd.bin", "w.safetensors", "x.mcap"):
        with pytest.raises(fidnet.SettingError, match="refusing to write labels"):
            fidnet.write_label(tmp_path / name, np.zeros(SAMPLE_POINTS, np.uint32))
    assert scan.read_bytes() == before
    # A .label file is written (and replaced) as before.
    fidnet.write_label(tmp_path / "000000.label", np.array([10, 40], np.uint32))
    assert (tmp_path / "000000.label").read_bytes() == np.array([10, 40], "<u4").tobytes()


def test_ring_values_past_the_rows_are_an_error():
    seg = fidnet.Segmenter(device="cpu", width=256)  # hdl64: 64 rows
    rng = np.random.default_rng(5)
    n = 1000
    ring = np.arange(n) % 200  # 136 of every 200 are 64..199
    pts = np.stack([rng.uniform(5, 30, n), rng.uniform(5, 30, n), rng.uniform(-2, 2, n), np.zeros(n), ring],
                   axis=1).astype(np.float32)
    for call in (seg.segment, seg.project, seg.logits):
        with pytest.raises(fidnet.FormatError) as info:
            call(pts)
        assert "680 of 1000 points have a ring value of 64 or more (largest 199)" in str(info.value)
    ok = pts.copy()
    ok[:, 4] %= 64
    assert seg.segment(ok).shape == (n,)


def test_evaluate_reports_unknown_ids(tmp_path, cli):
    gt = np.array([10, 999, 40, 0xFFFF, 10], np.uint32)
    pred = np.array([10, 10, 40, 40, 48], np.uint32)
    with pytest.raises(fidnet.FormatError, match="2 of 5 labels have ids that are not SemanticKITTI classes"):
        fidnet.evaluate(gt, pred)
    r = fidnet.evaluate(gt, pred, unknown_ids="warn")
    # By hand: gt classes [1, 0, 9, 0, 1] → 3 labelled points; 2 right, 1 car taken for sidewalk.
    assert r["labelled_points"] == 3
    assert r["accuracy"] == pytest.approx(2 / 3)
    fidnet.write_label(tmp_path / "gt.label", gt)
    fidnet.write_label(tmp_path / "pred.label", pred)
    with pytest.raises(fidnet.FormatError) as info:
        fidnet.evaluate(tmp_path / "gt.label", tmp_path / "pred.label")
    msg = cli_error(cli("eval", "--gt", tmp_path / "gt.label", "--pred", tmp_path / "pred.label", check=False))
    assert str(info.value) == msg
    r = fidnet.evaluate(tmp_path / "gt.label", tmp_path / "pred.label", unknown_ids="warn")
    assert r["unknown_ids"] == {"gt": 2, "pred": 0}


def test_stale_cleanup_never_removes_an_input(tmp_path, points):
    dead = next(p for p in range(4_000_000, 4_194_304) if not os.path.exists(f"/proc/{p}"))
    stale = tmp_path / f".000000.label.fidnet-{dead}-0.tmp"
    stale.write_bytes(b"partial")
    scan = tmp_path / f".000001.label.fidnet-{dead}-1.tmp"
    points.tofile(scan)
    removed = fidnet._fidnet._remove_stale_temps([str(tmp_path)], [str(scan)])
    assert removed == 1 and not stale.exists() and scan.exists()
