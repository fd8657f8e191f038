"""fidnet: FIDNet LiDAR semantic segmentation (Rust + WGSL on wgpu, with a pure-Rust CPU reference).

Quick start::

    import fidnet
    labels = fidnet.Segmenter().segment(fidnet.read_scan("data/sample/000000.bin"))
    print(fidnet.class_counts(labels))

:class:`Segmenter` holds one model on one device and labels scans given as NumPy arrays or files;
:func:`read_scan`, :func:`read_label` and :func:`write_label` read and write the SemanticKITTI formats;
:func:`evaluate` scores predictions exactly like ``fidnet eval``. :mod:`fidnet.ray` labels whole
datasets on a Ray cluster. Every error is a :class:`fidnet.Error` (see :mod:`fidnet._errors`).
"""

from __future__ import annotations

import contextlib as _contextlib
import functools as _functools
import json as _json
import os as _os
from typing import Any, Dict, Optional, Union

import numpy as _np

from ._errors import (
    Error,
    FileError,
    FormatError,
    GpuError,
    GpuUnavailableError,
    InternalError,
    LimitError,
    NonFiniteError,
    OutputError,
    ScanError,
    SettingError,
    ShapeError,
    WeightsError,
)
from . import _fidnet
from ._fidnet import (
    CLASS_NAMES,
    LEARNING_MAP_INV,
    SCAN_FORMATS,
    SENSOR_PRESETS,
    __version__,
)


@_contextlib.contextmanager
def _arguments(name: str):
    """Turns what Python raises for an argument the native code cannot take (a negative or
    too-large integer, a wrong type, an unknown keyword) into a :class:`SettingError`, so that every
    error a caller can cause is a :class:`fidnet.Error`."""
    try:
        yield
    except Error:
        raise
    except (TypeError, ValueError, OverflowError) as e:
        raise SettingError(f"invalid setting: {name}: {e}") from e


def _guarded(f, name: str):
    @_functools.wraps(f)
    def call(*args, **kwargs):
        with _arguments(name):
            return f(*args, **kwargs)

    return call


class Segmenter(_fidnet.Segmenter):
    __doc__ = _fidnet.Segmenter.__doc__
    __module__ = "fidnet"

    def __new__(cls, *args, **kwargs):
        with _arguments("Segmenter"):
            return super().__new__(cls, *args, **kwargs)

    def segment(self, *args, **kwargs):
        with _arguments("Segmenter.segment"):
            return super().segment(*args, **kwargs)

    def segment_file(self, *args, **kwargs):
        with _arguments("Segmenter.segment_file"):
            return super().segment_file(*args, **kwargs)

    def logits(self, *args, **kwargs):
        with _arguments("Segmenter.logits"):
            return super().logits(*args, **kwargs)

    def project(self, *args, **kwargs):
        with _arguments("Segmenter.project"):
            return super().project(*args, **kwargs)

    segment.__doc__ = _fidnet.Segmenter.segment.__doc__
    segment_file.__doc__ = _fidnet.Segmenter.segment_file.__doc__
    logits.__doc__ = _fidnet.Segmenter.logits.__doc__
    project.__doc__ = _fidnet.Segmenter.project.__doc__


gt_label_for = _guarded(_fidnet.gt_label_for, "gt_label_for")
label_path = _guarded(_fidnet.label_path, "label_path")
list_scans = _guarded(_fidnet.list_scans, "list_scans")
parse_scan = _guarded(_fidnet.parse_scan, "parse_scan")
read_label = _guarded(_fidnet.read_label, "read_label")
read_scan = _guarded(_fidnet.read_scan, "read_scan")
to_learning = _guarded(_fidnet.to_learning, "to_learning")
to_original = _guarded(_fidnet.to_original, "to_original")
write_label = _guarded(_fidnet.write_label, "write_label")

PathLike = Union[str, "_os.PathLike[str]"]


def evaluate(gt: Any, pred: Any, scans: Optional[PathLike] = None, *, unknown_ids: str = "error") -> Dict[str, Any]:
    """Scores predictions against ground truth with the semantic-kitti-api protocol, as ``fidnet eval``.

    ``gt`` and ``pred`` are either two ``.label`` files or folders in the same layout (label folders,
    sequence folders ``…/sequences/08`` or dataset roots: exactly what ``fidnet eval --gt --pred``
    takes), or two integer arrays of ``.label`` values (one scan). ``scans`` (paths only) adds IoU by
    distance, like ``fidnet eval --scans``. ``unknown_ids`` (``fidnet eval --unknown-ids``): ids that
    are not SemanticKITTI classes (e.g. 999) raise :class:`FormatError` with ``"error"``; with
    ``"warn"`` they are scored as class 0 (unlabeled), as the API does, and counted in
    ``report["unknown_ids"]`` (paths).

    Returns the report ``fidnet eval --json`` writes, as a dict: for paths ``{"scans", "overall",
    "distance_bins", "unbinned_points", "unmatched_predictions", "unknown_ids"}``, where ``overall``
    (and, for arrays, the dict itself) holds ``miou``, ``miou_present``, ``present_classes``,
    ``accuracy``, ``labelled_points``, ``iou`` (class name → IoU), ``tp``/``fp``/``fn`` and
    ``confusion``; plus ``"table"``, the text ``fidnet eval`` prints.
    """
    with _arguments("evaluate"):
        if isinstance(gt, (str, _os.PathLike)) and isinstance(pred, (str, _os.PathLike)):
            js, table = _fidnet._evaluate_paths(
                _os.fspath(gt), _os.fspath(pred), None if scans is None else _os.fspath(scans), unknown_ids
            )
        else:
            if scans is not None:
                raise SettingError("invalid setting: scans= needs ground truth and predictions given as paths")
            js, table = _fidnet._evaluate_arrays(gt, pred, unknown_ids)
    report = _json.loads(js)
    report["table"] = table
    return report


def class_counts(labels: Any, *, learning: bool = False) -> Dict[str, int]:
    """Points per class name, for classes that occur, most frequent first.

    ``labels`` are ``.label`` values / SemanticKITTI ids (what :meth:`Segmenter.segment` returns), or
    learning classes 0–19 with ``learning=True``.
    """
    with _arguments("class_counts"):
        classes = to_original(labels) if learning else labels
        classes = to_learning(classes)
        counts = _np.bincount(_np.asarray(classes, dtype=_np.int64), minlength=len(CLASS_NAMES))
    order = sorted((int(n), c) for c, n in enumerate(counts) if n > 0 and c < len(CLASS_NAMES))
    return {CLASS_NAMES[c]: n for n, c in sorted(order, key=lambda t: (-t[0], t[1]))}


__all__ = [
    "Segmenter",
    "read_scan",
    "parse_scan",
    "read_label",
    "write_label",
    "evaluate",
    "class_counts",
    "list_scans",
    "label_path",
    "gt_label_for",
    "to_learning",
    "to_original",
    "CLASS_NAMES",
    "LEARNING_MAP_INV",
    "SENSOR_PRESETS",
    "SCAN_FORMATS",
    "Error",
    "FileError",
    "FormatError",
    "ScanError",
    "WeightsError",
    "SettingError",
    "ShapeError",
    "LimitError",
    "NonFiniteError",
    "OutputError",
    "GpuError",
    "GpuUnavailableError",
    "InternalError",
    "__version__",
]
