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
from ._fidnet import (
    CLASS_NAMES,
    LEARNING_MAP_INV,
    SCAN_FORMATS,
    SENSOR_PRESETS,
    Segmenter,
    __version__,
    gt_label_for,
    label_path,
    list_scans,
    parse_scan,
    read_label,
    read_scan,
    to_learning,
    to_original,
    write_label,
)
from . import _fidnet

PathLike = Union[str, "_os.PathLike[str]"]


def evaluate(gt: Any, pred: Any, scans: Optional[PathLike] = None) -> Dict[str, Any]:
    """Scores predictions against ground truth with the semantic-kitti-api protocol, as ``fidnet eval``.

    ``gt`` and ``pred`` are either two ``.label`` files or folders in the same layout (label folders,
    sequence folders ``…/sequences/08`` or dataset roots: exactly what ``fidnet eval --gt --pred``
    takes), or two integer arrays of ``.label`` values (one scan). ``scans`` (paths only) adds IoU by
    distance, like ``fidnet eval --scans``.

    Returns the report ``fidnet eval --json`` writes, as a dict: for paths ``{"scans", "overall",
    "distance_bins", "unbinned_points", "unmatched_predictions"}``, where ``overall`` (and, for arrays,
    the dict itself) holds ``miou``, ``miou_present``, ``present_classes``, ``accuracy``,
    ``labelled_points``, ``iou`` (class name → IoU), ``tp``/``fp``/``fn`` and ``confusion``; plus
    ``"table"``, the text ``fidnet eval`` prints.
    """
    if isinstance(gt, (str, _os.PathLike)) and isinstance(pred, (str, _os.PathLike)):
        js, table = _fidnet._evaluate_paths(_os.fspath(gt), _os.fspath(pred), None if scans is None else _os.fspath(scans))
    else:
        if scans is not None:
            raise SettingError("invalid setting: scans= needs ground truth and predictions given as paths")
        js, table = _fidnet._evaluate_arrays(gt, pred)
    report = _json.loads(js)
    report["table"] = table
    return report


def class_counts(labels: Any, *, learning: bool = False) -> Dict[str, int]:
    """Points per class name, for classes that occur, most frequent first.

    ``labels`` are ``.label`` values / SemanticKITTI ids (what :meth:`Segmenter.segment` returns), or
    learning classes 0–19 with ``learning=True``.
    """
    classes = _np.asarray(labels) if learning else to_learning(labels)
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
