"""Dataset-scale labelling on Ray Data: one :class:`fidnet.Segmenter` per actor, ``.label`` files out.

Example::

    import ray, fidnet.ray
    ray.init()                                    # or ray.init(address="auto") on a cluster
    summary = fidnet.ray.label_dataset("dataset/sequences", "out", num_actors=2, device="cpu")
    print(summary)        # scans, points, failures, seconds, scans/s

or from a shell: ``python -m fidnet.ray dataset/sequences out --num-actors 2 --device cpu``.

The scans are listed on the driver exactly as ``fidnet segment`` lists them (a file, a folder of scans,
a SemanticKITTI sequence folder ``…/sequences/08`` or a dataset root holding ``sequences/``; or a list
of those, or URIs such as ``s3://bucket/sequences/08/`` read through pyarrow's file systems, as Ray
Data reads them); each row of the Ray dataset is one scan, read by the actor that labels it.
``map_batches`` runs an actor pool (``num_actors`` actors, each with ``num_gpus_per_actor`` GPUs and
``num_cpus_per_actor`` CPUs); every actor builds its Segmenter once in
``__init__``, then reads, segments and writes each scan of its batches without holding the GIL. The
``.label`` files are written atomically (temporary file + rename) in the layout of ``fidnet segment
--out``: ``OUT/NAME.label``, or ``OUT/sequences/SS/predictions/NAME.label`` for scans of a sequence;
their bytes are those ``fidnet segment`` writes with the same settings.

A scan that fails (unreadable, malformed, no usable point) is recorded in the summary's ``failures``
and does not stop the run. An actor that dies (killed, out of memory, node lost) is restarted by Ray
and the batches it had not finished are run again (``max_restarts=-1``, ``max_task_retries=-1``);
since every write is atomic no partial ``.label`` can appear, and the temporary files a killed actor
may leave behind are removed before :func:`label_dataset` returns.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from typing import Any, Dict, Iterable, List, Optional, Sequence, Union

import numpy as np

import fidnet

PathOrUri = Union[str, "os.PathLike[str]"]

@dataclasses.dataclass
class Failure:
    """A scan that could not be labelled."""

    path: str
    error: str
    """The exception's class name, e.g. ``FormatError``."""
    message: str
    """The message, as the CLI would print it after ``error:``."""


@dataclasses.dataclass
class Summary:
    """What :func:`label_dataset` did."""

    scans: int
    """Scans listed."""
    labelled: int
    """Scans whose ``.label`` was written."""
    points: int
    """Points of the labelled scans."""
    failures: List[Failure]
    seconds: float
    """Wall-clock time of the Ray run (listing, actors' start and all scans)."""
    actors: int
    output: str
    labels: Dict[str, str]
    """Scan path → ``.label`` path, for every labelled scan."""
    actor_pids: List[int]
    """Process ids of the actors that labelled scans (a restarted actor shows up with a new one)."""
    removed_temporaries: int = 0
    """Temporary files of interrupted writes (e.g. by a killed actor) found and removed."""

    @property
    def scans_per_second(self) -> float:
        return self.labelled / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        d["scans_per_second"] = self.scans_per_second
        return d

    def __str__(self) -> str:
        s = (
            f"{self.labelled}/{self.scans} scans labelled ({self.points} points) by {self.actors} "
            f"actor(s) in {self.seconds:.1f} s, {self.scans_per_second:.2f} scans/s → {self.output}"
        )
        if self.failures:
            s += f"; {len(self.failures)} failed (first: {self.failures[0].path}: {self.failures[0].message})"
        return s


def _is_uri(p: str) -> bool:
    return "://" in p


#: Extensions of scan files (as ``fidnet segment`` recognises them in folders).
_SCAN_EXTENSIONS = (".pcd.bin", ".bin", ".pcd", ".ply")


def _remote_scans(uri: str) -> List[str]:
    """A URI's scans: the file itself, or the scan files below a folder (recursively, sorted), read
    with pyarrow's file systems (``s3://``, ``gs://``, ``hdfs://``, ``file://``…, as Ray Data does)."""
    import pyarrow.fs as pafs

    fs, path = pafs.FileSystem.from_uri(uri)
    scheme = uri[: uri.index("://") + 3]
    info = fs.get_file_info(path)
    if info.type == pafs.FileType.NotFound:
        raise fidnet.FileError(f"{uri}: No such file or directory")
    if info.type == pafs.FileType.File:
        return [uri]
    found = fs.get_file_info(pafs.FileSelector(path, recursive=True))
    scans = sorted(
        i.path
        for i in found
        if i.type == pafs.FileType.File
        and not i.base_name.startswith(".")
        and i.base_name.lower().endswith(_SCAN_EXTENSIONS)
    )
    if not scans:
        raise fidnet.FormatError(f"{uri}: no scans found (looked for .bin, .pcd.bin, .pcd and .ply files)")
    return [scheme + p if scheme != "file://" or p.startswith("/") else scheme + "/" + p for p in scans]


def _read_remote(uri: str) -> bytes:
    import pyarrow.fs as pafs

    fs, path = pafs.FileSystem.from_uri(uri)
    with fs.open_input_stream(path) as f:
        return f.read()


def list_inputs(inputs: Union[PathOrUri, Iterable[PathOrUri]]) -> List[str]:
    """The scans named by ``inputs`` in processing order: local paths expanded as ``fidnet segment``
    expands them (file, folder, sequence folder, dataset root), URIs as :func:`_remote_scans` does."""
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    scans: List[str] = []
    for item in inputs:
        p = os.fspath(item)
        if _is_uri(p):
            scans.extend(_remote_scans(p))
        else:
            scans.extend(os.fspath(s) for s in fidnet.list_scans(p))
    return scans


class _LabelActor:
    """One Ray Data actor: a Segmenter made once, then ``.label`` files for every batch of scans."""

    def __init__(self, output: str, weights: Optional[str], options: Dict[str, Any], threads: Optional[int]):
        # The CPU executor parallelises with rayon; its global pool is sized when first used, so the
        # share of the node's cores this actor may use is set before anything runs.
        if threads:
            os.environ["RAYON_NUM_THREADS"] = str(threads)
        self.output = output
        self.segmenter = fidnet.Segmenter(weights, **options)
        self.pid = os.getpid()

    def __call__(self, batch: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        rows: Dict[str, list] = {k: [] for k in ("path", "label", "points", "error", "message", "seconds", "pid")}
        for path in batch["path"]:
            path = str(path)
            t = time.perf_counter()
            label, points, error, message = "", 0, "", ""
            try:
                # Local files are read by fidnet itself; URIs through pyarrow, then parsed by fidnet.
                data = _read_remote(path) if _is_uri(path) else None
                label_path, points = fidnet._fidnet._label_one(self.segmenter, path, self.output, data)
                label = os.fspath(label_path)
            except fidnet.Error as e:
                error, message = type(e).__name__, str(e)
            except OSError as e:  # reading a URI
                error, message = "FileError", f"{path}: {e}"
            rows["path"].append(path)
            rows["label"].append(label)
            rows["points"].append(points)
            rows["error"].append(error)
            rows["message"].append(message)
            rows["seconds"].append(time.perf_counter() - t)
            rows["pid"].append(self.pid)
        return {
            "path": np.array(rows["path"], dtype=object),
            "label": np.array(rows["label"], dtype=object),
            "points": np.array(rows["points"], dtype=np.int64),
            "error": np.array(rows["error"], dtype=object),
            "message": np.array(rows["message"], dtype=object),
            "seconds": np.array(rows["seconds"], dtype=np.float64),
            "pid": np.array(rows["pid"], dtype=np.int64),
        }


def label_dataset(
    inputs: Union[PathOrUri, Iterable[PathOrUri]],
    output: PathOrUri,
    *,
    weights: Optional[PathOrUri] = None,
    num_actors: Optional[int] = None,
    num_gpus_per_actor: float = 0,
    num_cpus_per_actor: Optional[float] = None,
    batch_size: int = 4,
    threads_per_actor: Optional[int] = None,
    progress: bool = False,
    ray_remote_args: Optional[Dict[str, Any]] = None,
    **segmenter_options: Any,
) -> Summary:
    """Labels every scan of ``inputs`` on Ray Data and writes ``.label`` files under ``output``.

    ``inputs``: a path (file, folder of scans, SemanticKITTI sequence folder or dataset root), a URI, or a
    list of them. ``output``: a local (or shared) folder, laid out like ``fidnet segment --out``.
    ``weights``: a safetensors file (``None``: the bundled demo model). ``num_actors``: actors in the
    pool (default: the cluster's GPUs / ``num_gpus_per_actor`` when GPUs are asked for, else its CPUs /
    ``num_cpus_per_actor``, never more than the scans). ``num_cpus_per_actor`` defaults to the cluster's
    CPUs shared evenly among the actors (at least 1); ``threads_per_actor`` (default: the same number)
    sizes each actor's CPU thread pool. ``batch_size``: scans per ``map_batches`` call.
    ``segmenter_options``: passed to :class:`fidnet.Segmenter` (``device``, ``precision``, ``sensor``,
    ``post``, ``width``, …; ``device`` defaults to ``"gpu"`` when ``num_gpus_per_actor > 0``, else
    ``"auto"``). ``ray_remote_args``: extra Ray options for the actors.

    Uses the running Ray cluster (``ray.init`` is called with no arguments when none is). Settings are
    checked on the driver first, so a bad sensor or weight file raises its :class:`fidnet.Error` before
    any actor starts, and the outputs are planned as ``fidnet segment`` plans them (:class:`fidnet.OutputError`
when one would replace an input or two scans would write the same file). Returns a :class:`Summary`;
failed scans are in ``Summary.failures``.
    """
    import ray

    output = os.path.abspath(os.fspath(output))
    weights = None if weights is None else os.fspath(weights)
    if num_gpus_per_actor and "device" not in segmenter_options:
        segmenter_options["device"] = "gpu"
    if batch_size < 1:
        raise fidnet.SettingError(f"invalid setting: batch_size must be at least 1, not {batch_size}")
    # Check the settings once, cheaply (the CPU reference needs no device), before starting actors.
    fidnet.Segmenter(weights, **{**segmenter_options, "device": "cpu"})

    t0 = time.perf_counter()
    scans = list_inputs(inputs)
    # As `fidnet segment`: every output planned before any work (no output over an input, no two
    # scans writing one file), and temporaries of interrupted runs removed.
    label_dirs = sorted({os.path.dirname(os.fspath(p)) for p in fidnet._fidnet._plan(scans, output, weights)})
    inputs = [os.fspath(p) for p in scans] + ([weights] if weights not in (None, "random", "demo") else [])
    removed = fidnet._fidnet._remove_stale_temps(label_dirs, inputs)
    if not ray.is_initialized():
        ray.init()
    resources = ray.cluster_resources()
    if num_actors is None:
        if num_gpus_per_actor:
            num_actors = max(1, int(resources.get("GPU", 0) // num_gpus_per_actor))
        else:
            per = num_cpus_per_actor or 1
            num_actors = max(1, int(resources.get("CPU", 1) // per))
    num_actors = max(1, min(int(num_actors), len(scans)))
    if num_cpus_per_actor is None:
        num_cpus_per_actor = max(1, int(resources.get("CPU", 1) // num_actors))
    if threads_per_actor is None:
        threads_per_actor = max(1, int(num_cpus_per_actor))

    ctx = ray.data.DataContext.get_current()
    ctx.enable_progress_bars = progress
    # One row per scan, one block per scan: the actors read the files themselves (no scan bytes
    # travel through the object store), and any actor can take any scan.
    ds = ray.data.from_items([{"path": s} for s in scans], override_num_blocks=len(scans))
    # Ray Data restarts a dead actor and reruns its unfinished batches by default (max_restarts=-1,
    # max_task_retries=-1); ray_remote_args may override that.
    labelled = ds.map_batches(
        _LabelActor,
        fn_constructor_args=(output, weights, dict(segmenter_options), threads_per_actor),
        batch_size=batch_size,
        batch_format="numpy",
        compute=ray.data.ActorPoolStrategy(size=num_actors),
        num_cpus=num_cpus_per_actor,
        num_gpus=num_gpus_per_actor,
        **(ray_remote_args or {}),
    )
    rows = labelled.take_all()
    seconds = time.perf_counter() - t0

    failures, labels, points, pids = [], {}, 0, []
    for r in rows:
        if r["error"]:
            failures.append(Failure(str(r["path"]), str(r["error"]), str(r["message"])))
        else:
            labels[str(r["path"])] = str(r["label"])
            points += int(r["points"])
        pid = int(r["pid"])
        if pid not in pids:
            pids.append(pid)
    # A killed actor may have left the temporary file of the write it was in.
    removed += fidnet._fidnet._remove_stale_temps(label_dirs, inputs)
    return Summary(
        scans=len(scans),
        labelled=len(labels),
        points=points,
        failures=failures,
        seconds=seconds,
        actors=num_actors,
        output=output,
        labels=labels,
        actor_pids=pids,
        removed_temporaries=removed,
    )


def _main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m fidnet.ray",
        description="Label scans on Ray Data, one fidnet Segmenter per actor; writes .label files like "
        "`fidnet segment --out OUT`.",
    )
    p.add_argument("inputs", nargs="+", help="scans, folders, sequence folders, dataset roots or URIs")
    p.add_argument("output", help="output folder")
    p.add_argument("--address", help="Ray cluster address (default: the running one, else a local cluster)")
    p.add_argument("--weights", help="safetensors weight file (default: the bundled demo model)")
    p.add_argument("--num-actors", type=int)
    p.add_argument("--num-gpus-per-actor", type=float, default=0)
    p.add_argument("--num-cpus-per-actor", type=float)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--device", choices=["auto", "gpu", "cpu"])
    p.add_argument("--precision", choices=["f32", "f16"])
    p.add_argument("--post", choices=["nla", "knn", "none"])
    p.add_argument("--sensor")
    p.add_argument("--height", type=int)
    p.add_argument("--width", type=int)
    p.add_argument("--fov-up", type=float)
    p.add_argument("--fov-down", type=float)
    p.add_argument("--remission-scale", type=float)
    p.add_argument("--projection", choices=["auto", "spherical", "ring"])
    p.add_argument("--format")
    p.add_argument("--json", help="also write the summary as JSON to this file")
    p.add_argument("--progress", action="store_true", help="show Ray Data's progress bars")
    a = p.parse_args(argv)
    options = {
        k: v
        for k, v in {
            "device": a.device,
            "precision": a.precision,
            "post": a.post,
            "sensor": a.sensor,
            "height": a.height,
            "width": a.width,
            "fov_up": a.fov_up,
            "fov_down": a.fov_down,
            "remission_scale": a.remission_scale,
            "projection": a.projection,
            "format": a.format,
        }.items()
        if v is not None
    }
    import ray

    try:
        if a.address:
            ray.init(address=a.address)
        summary = label_dataset(
            a.inputs,
            a.output,
            weights=a.weights,
            num_actors=a.num_actors,
            num_gpus_per_actor=a.num_gpus_per_actor,
            num_cpus_per_actor=a.num_cpus_per_actor,
            batch_size=a.batch_size,
            progress=a.progress,
            **options,
        )
    except fidnet.Error as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(summary)
    for f in summary.failures:
        print(f"failed: {f.path}: {f.error}: {f.message}", file=sys.stderr)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(summary.to_dict(), fh, indent=2)
    return 0 if not summary.failures else 2


if __name__ == "__main__":
    sys.exit(_main())
