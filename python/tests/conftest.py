"""Shared fixtures: the repository, the CLI binary, the sample, and a ≥ 20-scan sequence."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "000000.bin"
SAMPLE_LABEL = REPO / "data" / "sample" / "000000.label"
SAMPLE_POINTS = 124_668

#: Width of the sequence used by the Ray tests (64×512 keeps the CPU time low).
SEQ_WIDTH = 512
#: Perturbed copies of the sample in that sequence (real KITTI scans from tests/data are added).
SEQ_COPIES = 22


def fidnet_bin() -> Path:
    """The `fidnet` CLI: $FIDNET_BIN, else the release build of this checkout."""
    if os.environ.get("FIDNET_BIN"):
        return Path(os.environ["FIDNET_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "release" / "fidnet"


@pytest.fixture(scope="session")
def cli():
    """Runs the CLI; returns the CompletedProcess (text)."""
    exe = fidnet_bin()
    if not exe.exists():
        pytest.fail(f"{exe} not found: build it with `cargo build --release` (or set FIDNET_BIN)")

    def run(*args, check=True):
        p = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, cwd=REPO)
        if check and p.returncode != 0:
            raise AssertionError(f"fidnet {' '.join(map(str, args))} failed:\n{p.stdout}\n{p.stderr}")
        return p

    return run


def cli_error(proc) -> str:
    """The message the CLI printed after `error: `."""
    assert proc.returncode != 0, proc.stdout
    lines = [l for l in proc.stderr.splitlines() if l.startswith("error: ")]
    assert lines, proc.stderr
    return lines[-1][len("error: "):]


def rotate(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = points.copy()
    out[:, 0] = c * points[:, 0] - s * points[:, 1]
    out[:, 1] = s * points[:, 0] + c * points[:, 1]
    return out


def real_kitti_scans():
    """KITTI-format real scans the repository carries besides the sample (tests/data/*.bin)."""
    d = REPO / "tests" / "data"
    if not d.is_dir():
        return []
    return sorted(
        p for p in d.glob("*.bin")
        if not p.name.endswith(".pcd.bin") and p.stat().st_size % 16 == 0 and p.stat().st_size > 0
    )


def make_sequence(root: Path) -> Path:
    """`root/sequences/00/velodyne/NNNNNN.bin`: the sample as is, perturbed copies of it (rotated about
    z, thinned, jittered by a few mm; seeded), and the real scans of tests/data; ≥ 20 scans."""
    velodyne = root / "sequences" / "00" / "velodyne"
    velodyne.mkdir(parents=True)
    pts = np.fromfile(SAMPLE, dtype=np.float32).reshape(-1, 4)
    rng = np.random.default_rng(14)
    i = 0
    shutil.copyfile(SAMPLE, velodyne / f"{i:06d}.bin")
    i += 1
    for k in range(SEQ_COPIES):
        p = rotate(pts, 2 * np.pi * (k + 1) / (SEQ_COPIES + 1))
        p = p[rng.random(len(p)) >= 0.05 * (k % 4)]
        p[:, :3] += rng.normal(0, 0.005, (len(p), 3)).astype(np.float32)
        p.astype(np.float32).tofile(velodyne / f"{i:06d}.bin")
        i += 1
    for real in real_kitti_scans():
        shutil.copyfile(real, velodyne / f"{i:06d}.bin")
        i += 1
    return root / "sequences" / "00"
