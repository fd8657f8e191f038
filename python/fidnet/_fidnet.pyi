"""The native module (PyO3); use the re-exports in :mod:`fidnet` (see ``fidnet/__init__.pyi``)."""

import os
from pathlib import Path
from typing import Any, List, Optional, Tuple, Union

from . import Segmenter

def _label_one(
    segmenter: Segmenter, scan: Union[str, os.PathLike[str]], out: Union[str, os.PathLike[str]], data: Optional[bytes] = None
) -> Tuple[Path, int]:
    """Reads (or parses ``data``), segments and writes the ``.label`` of one scan as ``fidnet segment
    --out OUT`` does; returns (label path, points)."""

def _plan(scans: List[str], out: str, weights: Optional[str] = None) -> List[Path]: ...
def _remove_stale_temps(dirs: List[str], inputs: List[str] = ...) -> int: ...
def _evaluate_paths(gt: str, pred: str, scans: Optional[str] = None, unknown_ids: str = "error") -> Tuple[str, str]: ...
def _evaluate_arrays(gt: Any, pred: Any, unknown_ids: str = "error") -> Tuple[str, str]: ...
def __getattr__(name: str) -> Any: ...
