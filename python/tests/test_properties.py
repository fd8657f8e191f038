"""Property-based tests of the Python API (Hypothesis with its NumPy strategies) over array shapes,
dtypes, memory layouts and values. The expectation is independent of how the native code reads
memory: the labels of the same values as a C-ordered float32 copy made by NumPy, or one documented
error class for inputs fidnet refuses. Run counts are printed (pytest -s / -rP)."""

from __future__ import annotations

import os

import numpy as np
import pytest

try:
    import hypothesis  # noqa: F401
except ImportError:
    # python/run_tests.sh installs it (pinned); under FIDNET_REQUIRE_PYTHON=1 (.ci/run) its absence
    # fails the run instead of skipping these tests.
    if os.environ.get("FIDNET_REQUIRE_PYTHON") == "1":
        pytest.fail(
            "FIDNET_REQUIRE_PYTHON=1 but Hypothesis is not installed (python/run_tests.sh pins it)",
            pytrace=False,
        )
    pytest.skip("Hypothesis is not installed", allow_module_level=True)
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

import fidnet  # noqa: E402

EXAMPLES = 400
COUNTS = {"points": {}, "labels": {}}


@pytest.fixture(scope="module")
def seg():
    return fidnet.Segmenter(device="cpu", width=64)


POINT_DTYPES = st.sampled_from(["<f4", ">f4", "<f8", ">f8", "<f2", "<i2", "<i4", ">i8", "u1", "?"])
LAYOUTS = st.sampled_from(["C", "F", "reversed", "every-other-row", "column-slice", "transposed-copy"])


def lay_out(a: np.ndarray, layout: str) -> np.ndarray:
    """The same values as `a` in another memory layout (a view where NumPy makes one)."""
    if layout == "F":
        return np.asfortranarray(a)
    if layout == "reversed":
        return np.ascontiguousarray(a[::-1])[::-1]
    if layout == "every-other-row":
        return np.repeat(a, 2, axis=0)[::2]
    if layout == "column-slice":
        wide = np.concatenate([np.zeros((len(a), 1), a.dtype), a, np.zeros((len(a), 2), a.dtype)], axis=1)
        return wide[:, 1:1 + a.shape[1]]
    if layout == "transposed-copy":
        return np.ascontiguousarray(a.T).T
    return np.ascontiguousarray(a)


@st.composite
def point_arrays(draw):
    n = draw(st.integers(0, 200))
    cols = draw(st.sampled_from([3, 4, 4, 5, 5, 3, 1, 2, 6]))
    dtype = np.dtype(draw(POINT_DTYPES))
    if dtype.kind == "f":
        finite = st.floats(-90, 90, width=min(32, dtype.itemsize * 8), allow_nan=False)
        elems = finite | finite | finite | st.sampled_from([np.nan, np.inf, -np.inf, 0.0])
    elif dtype.kind == "b":
        elems = st.booleans()
    else:
        info = np.iinfo(dtype)
        elems = st.integers(max(info.min, -90), min(info.max, 90))
    a = draw(hnp.arrays(dtype, (n, cols), elements=elems))
    if cols == 5 and draw(st.integers(0, 3)) > 0:
        top = draw(st.sampled_from([63, 63, 63, 70]))  # 70: some rings past hdl64's 64 rows
        a[:, 4] = draw(hnp.arrays(np.int64, (n,), elements=st.integers(0, top))).astype(dtype)
    return a, draw(LAYOUTS)


def outcome(call):
    """(labels, None) or (None, (error class, message))."""
    try:
        return call(), None
    except fidnet.Error as e:
        return None, (type(e), str(e))


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(point_arrays())
def test_any_layout_gives_the_labels_of_the_c_ordered_copy(seg, case):
    a, layout = case
    view = lay_out(a, layout)
    if a.dtype.kind == "f":
        assert np.array_equal(view, a, equal_nan=True)
    else:
        assert np.array_equal(view, a)
    expected_input = np.ascontiguousarray(a, dtype=np.float32)
    got, got_err = outcome(lambda: seg.segment(view))
    want, want_err = outcome(lambda: seg.segment(expected_input))
    kind = want_err[0].__name__ if want_err else "labels"
    COUNTS["points"][kind] = COUNTS["points"].get(kind, 0) + 1
    if want_err is None:
        assert got_err is None, f"{layout} {a.dtype} {a.shape}: {got_err}"
        assert np.array_equal(got, want), f"{layout} {a.dtype} {a.shape}: labels differ"
    else:
        # The documented refusals: shape (not 3–5 columns), no usable point, a bad ring.
        assert want_err[0] in (fidnet.ShapeError, fidnet.ScanError, fidnet.FormatError), want_err
        assert got_err == want_err, f"{layout} {a.dtype} {a.shape}: {got_err} vs {want_err}"


LABEL_DTYPES = st.sampled_from(["<u4", ">u4", "<i8", ">i4", "<u8", "<i2", "u1", "<u2"])


@st.composite
def label_arrays(draw):
    dtype = np.dtype(draw(LABEL_DTYPES))
    info = np.iinfo(dtype)
    values = st.integers(max(info.min, -2**40), min(info.max, 2**40)) | st.integers(0, min(info.max, 260))
    a = draw(hnp.arrays(dtype, (draw(st.integers(0, 100)),), elements=values))
    return a, draw(st.sampled_from(["C", "reversed", "every-other"]))


@settings(max_examples=EXAMPLES, deadline=None)
@given(label_arrays())
def test_write_label_writes_the_values_or_refuses_them(tmp_path_factory, case):
    a, layout = case
    view = {"C": a, "reversed": np.ascontiguousarray(a[::-1])[::-1], "every-other": np.repeat(a, 2)[::2]}[layout]
    path = tmp_path_factory.mktemp("w") / "x.label"
    values = [int(v) for v in a]
    ok = all(0 <= v <= 0xFFFFFFFF for v in values)
    COUNTS["labels"]["written" if ok else "refused"] = COUNTS["labels"].get("written" if ok else "refused", 0) + 1
    if ok:
        fidnet.write_label(path, view)
        expected = b"".join(v.to_bytes(4, "little") for v in values)
        assert path.read_bytes() == expected
        learning = fidnet.to_learning(view)
        assert learning.dtype == np.uint32 and len(learning) == len(values)
    else:
        with pytest.raises(fidnet.FormatError, match="is not in 0..=4294967295"):
            fidnet.write_label(path, view)
        assert not path.exists()


def test_print_run_counts():
    """Prints how many examples of each kind the property tests ran (after them, by name order)."""
    print(f"\nproperty runs: points {COUNTS['points']}, labels {COUNTS['labels']}")
