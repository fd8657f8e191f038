"""fidnet: FIDNet LiDAR semantic segmentation (Rust + WGSL on wgpu, with a pure-Rust CPU reference).

Type stubs of the public API. Every function releases the GIL while fidnet works; every error is a
:class:`Error` whose message is what the ``fidnet`` CLI prints after ``error:`` for the same problem.
"""

import os
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple, Union, overload

import numpy as np
import numpy.typing as npt

from . import _fidnet as _fidnet
from ._errors import (
    Error as Error,
    FileError as FileError,
    FormatError as FormatError,
    GpuError as GpuError,
    GpuUnavailableError as GpuUnavailableError,
    InternalError as InternalError,
    LimitError as LimitError,
    NonFiniteError as NonFiniteError,
    OutputError as OutputError,
    ScanError as ScanError,
    SettingError as SettingError,
    ShapeError as ShapeError,
    WeightsError as WeightsError,
)

__version__: str

PathLike = Union[str, os.PathLike[str]]
Points = npt.ArrayLike
"""An ``(N, 3)``, ``(N, 4)`` or ``(N, 5)`` array of x, y, z (metres)[, intensity as stored[, ring]];
float32 is used as is, other dtypes are converted."""
Labels = npt.NDArray[np.uint32]

#: Names of the 20 learning classes, index = class (0 = unlabeled).
CLASS_NAMES: List[str]
#: SemanticKITTI id of each learning class (the learning-map inverse).
LEARNING_MAP_INV: List[int]
#: Sensor presets: hdl64 (SemanticKITTI, the default), hdl32e, vlp32c, os1-64.
SENSOR_PRESETS: List[str]
#: Scan formats for ``format=``: bin, nuscenes, pcd, ply.
SCAN_FORMATS: List[str]

class Segmenter:
    """One model on one device, set up once and reused for every scan (thread-safe).

    Parameters (the CLI's ``fidnet segment`` flags, same defaults):

    - ``weights``: a safetensors weight file, ``"random"`` (released shapes, seeded by ``seed``), or
      ``None`` for the bundled demo model.
    - ``device``: ``"auto"`` (a real GPU when there is one, else the CPU's fast executor; a CPU rasteriser
      such as lavapipe only when asked for), ``"gpu"`` or ``"cpu"``. ``adapter``: GPU whose name
      contains this.
    - ``precision``: GPU activation storage, ``"f32"`` or ``"f16"``.
    - ``sensor``: preset name; ``height``, ``width``, ``fov_up``, ``fov_down`` (degrees),
      ``remission_scale`` override it; ``projection``: ``"auto"``, ``"spherical"`` or ``"ring"``.
    - ``post``: ``"nla"``, ``"knn"`` (``knn_k``, ``knn_search``, ``knn_sigma``, ``knn_cutoff``) or
      ``"none"``.
    - ``format``: scan format for :meth:`segment_file` instead of guessing from the extension.
    - ``capacity``: points a GPU segmenter is sized for (grown automatically for larger scans).
    - ``tune_cache``: the tune cache file (``fidnet tune`` writes it; ``None``:
      ``$XDG_CACHE_HOME/fidnet/tune.tsv``) whose kernel choices for the adapter a GPU segmenter
      follows; a damaged one gives a ``UserWarning`` and the default kernels.

    Raises :class:`SettingError` (bad setting), :class:`FileError` / :class:`WeightsError` (weights),
    :class:`GpuUnavailableError` (``device="gpu"`` without a usable adapter), :class:`GpuError`.
    """

    def __init__(
        self,
        weights: Optional[PathLike] = None,
        device: Literal["auto", "gpu", "cpu"] = "auto",
        precision: Literal["f32", "f16"] = "f32",
        sensor: str = "hdl64",
        post: Literal["nla", "knn", "none"] = "nla",
        *,
        height: Optional[int] = None,
        width: Optional[int] = None,
        fov_up: Optional[float] = None,
        fov_down: Optional[float] = None,
        remission_scale: Optional[float] = None,
        projection: Literal["auto", "spherical", "ring"] = "auto",
        format: Optional[str] = None,
        knn_k: int = 5,
        knn_search: int = 5,
        knn_sigma: float = 1.0,
        knn_cutoff: float = 1.0,
        adapter: Optional[str] = None,
        capacity: int = 200_000,
        seed: int = 0,
        tune_cache: Optional[PathLike] = None,
    ) -> None: ...
    @overload
    def segment(self, points: Points, *, return_learning: Literal[False] = False) -> Labels:
        """Labels one scan: an ``(N,)`` uint32 array of SemanticKITTI ids (the values ``fidnet segment``
        writes to the ``.label`` file, byte for byte), or ``(ids, learning_classes)`` (0–19) with
        ``return_learning=True``. Points left out of the image (NaN, at the origin) get 0.

        Raises :class:`ShapeError` (not ``(N, 3|4|5)``), :class:`FormatError` (bad ring value),
        :class:`ScanError` (no usable point), :class:`GpuError`."""
    @overload
    def segment(self, points: Points, *, return_learning: Literal[True]) -> Tuple[Labels, Labels]: ...
    @overload
    def segment_file(self, path: PathLike, *, format: Optional[str] = None, return_learning: Literal[False] = False) -> Labels:
        """Reads and labels a scan file (``.bin``, ``.pcd.bin``, ``.pcd``, ``.ply``); as :meth:`segment`.
        Raises :class:`FileError`, :class:`FormatError`, :class:`ScanError` as :func:`read_scan`."""
    @overload
    def segment_file(self, path: PathLike, *, format: Optional[str] = None, return_learning: Literal[True]) -> Tuple[Labels, Labels]: ...
    def logits(self, points: Points) -> npt.NDArray[np.float32]:
        """The network's logits, a ``(classes, H, W)`` float32 array (what ``--save-logits`` writes)."""
    def project(self, points: Points) -> npt.NDArray[np.float32]:
        """The network's input (CPU reference): ``(8, H, W)`` float32 (x/50, y/50, z/3, remission,
        range/80, normals), or ``(5, H, W)`` for a model without normals; what ``fidnet project
        --save-input`` writes."""
    @property
    def device(self) -> str:
        """``"CPU (fast executor)"`` or ``"GPU: <adapter> (<type>, <backend>, <driver>)"``."""
    @property
    def kernels(self) -> List[Tuple[str, str, str, bool]]:
        """``(layer, shape, kernel variant, tuned)`` for every GPU layer: the tune cache's choice for
        this adapter and layer shape (the cache's second column), else the default (``tuned`` False).
        Empty on the CPU."""
    @property
    def is_gpu(self) -> bool: ...
    @property
    def weights(self) -> str:
        """``"demo"``, ``"random"`` or the weight file given."""
    @property
    def sensor(self) -> str: ...
    @property
    def image_size(self) -> Tuple[int, int]:
        """``(height, width)`` of the range image."""
    @property
    def post(self) -> str: ...
    @property
    def parameters(self) -> int:
        """Trainable parameters of the model."""
    @property
    def num_classes(self) -> int: ...

def read_scan(path: PathLike, format: Optional[str] = None) -> npt.NDArray[np.float32]:
    """Reads a scan: ``(N, 4)`` float32 (x, y, z, intensity exactly as stored), or ``(N, 5)`` with the
    ring index as fifth column when the file carries one (nuScenes, PCD/PLY with a ring field), so that
    ``Segmenter.segment(read_scan(p))`` equals ``Segmenter.segment_file(p)``.

    Raises :class:`FileError` (missing/unreadable), :class:`FormatError` (not the format, unknown
    extension), :class:`ScanError` (no points), :class:`SettingError` (unknown ``format``)."""

def parse_scan(data: bytes, name: PathLike, format: Optional[str] = None) -> npt.NDArray[np.float32]:
    """:func:`read_scan` of bytes held in memory; ``name`` gives the format and names it in errors."""

def read_label(path: PathLike) -> Labels:
    """Reads a ``.label`` file: ``(N,)`` uint32 (``instance << 16 | semantic id``).
    Raises :class:`FileError`, :class:`FormatError` (size not a multiple of 4)."""

def write_label(path: PathLike, labels: npt.ArrayLike, *, learning: bool = False) -> None:
    """Writes a ``.label`` file atomically (temporary file + rename), creating its folder. ``labels``:
    ``.label`` values (e.g. :meth:`Segmenter.segment`'s ids), or learning classes 0–19 with
    ``learning=True`` (mapped with the learning-map inverse, as ``fidnet segment`` does).
    A name ending in ``.bin``, ``.pcd``, ``.ply``, ``.mcap`` or ``.safetensors`` is refused.
    Raises :class:`FileError`, :class:`ShapeError` (not 1-D integers), :class:`FormatError` (a value
    below 0 or above 2**32 - 1), :class:`SettingError` (class > 19, a refused name)."""

def evaluate(gt: Any, pred: Any, scans: Optional[PathLike] = None, *, unknown_ids: str = "error") -> Dict[str, Any]:
    """The semantic-kitti-api evaluation, as ``fidnet eval``: ``gt``/``pred`` two ``.label`` files or
    folders (label folder, sequence folder, dataset root), or two label arrays (one scan); ``scans``
    adds IoU by distance. ``unknown_ids``: ids that are not SemanticKITTI classes raise
    :class:`FormatError` (``"error"``) or are scored as class 0 and counted (``"warn"``). Returns the dict ``fidnet eval --json`` writes (for arrays: its
    ``"overall"`` part), plus ``"table"`` (the text it prints).
    Raises :class:`FileError`, :class:`FormatError` (sizes differ, bad file), :class:`SettingError`."""

def class_counts(labels: npt.ArrayLike, *, learning: bool = False) -> Dict[str, int]:
    """Points per class name, most frequent first (``labels``: ids, or learning classes)."""

def list_scans(path: PathLike) -> List[Path]:
    """The scans a path names (file, folder, sequence folder, dataset root) in ``fidnet segment``'s order.
    Raises :class:`FileError` (missing), :class:`FormatError` (a folder with no scans)."""

def label_path(scan: PathLike, out: PathLike) -> Path:
    """Where ``fidnet segment --out OUT`` writes the ``.label`` of ``scan``."""

def gt_label_for(scan: PathLike) -> Optional[Path]:
    """Ground truth beside a scan (``NAME.label``, or ``../labels/NAME.label`` in a sequence)."""

def to_learning(labels: npt.ArrayLike) -> Labels:
    """Learning class 0–19 of each ``.label`` value (``learning_map[value & 0xFFFF]``)."""

def to_original(learning: npt.ArrayLike) -> Labels:
    """SemanticKITTI id of each learning class; :class:`SettingError` for a class above 19."""
