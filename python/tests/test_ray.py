"""fidnet.ray on a local Ray cluster started here, inside a network namespace that has only `lo`.

Run as `unshare -n sh -c 'ip link set lo up; python -m pytest python/tests/test_ray.py'` (root). Outside
such a namespace these tests are skipped (or fail with FIDNET_REQUIRE_RAY=1) and Ray is never started:
Ray binds to the machine's primary address by default, and a test here may only talk to 127.0.0.0/8.
"""

from __future__ import annotations

import ipaddress
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import fidnet
from conftest import SAMPLE, SEQ_WIDTH, cli_error, make_sequence

ray = pytest.importorskip("ray")
import fidnet.ray  # noqa: E402  (after the importorskip)


def interfaces() -> list:
    with open("/proc/net/dev") as f:
        return [line.split(":")[0].strip() for line in f.readlines()[2:]]


def loopback_only_namespace() -> bool:
    return interfaces() == ["lo"]


if not loopback_only_namespace():
    msg = (
        f"Ray tests run only in a network namespace with just `lo` (found {interfaces()}); "
        "use: unshare -n sh -c 'ip link set lo up; python -m pytest python/tests/test_ray.py'"
    )
    if os.environ.get("FIDNET_REQUIRE_RAY") == "1":
        raise RuntimeError(msg)
    pytest.skip(msg, allow_module_level=True)


# ------------------------------------------------------------------------------------------------
# Sockets


def _hex_addr(h: str):
    """An address of /proc/net/tcp{,6} (hex, little-endian per 32-bit word)."""
    raw = bytes.fromhex(h)
    if len(raw) == 4:
        return ipaddress.IPv4Address(raw[::-1])
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
    a = ipaddress.IPv6Address(words)
    return a.ipv4_mapped or a


def listening_sockets():
    """(address, port, inode) of every listening TCP socket and bound UDP socket in this namespace."""
    out = []
    for name, listening in (("tcp", "0A"), ("tcp6", "0A"), ("udp", "07"), ("udp6", "07")):
        path = f"/proc/net/{name}"
        if not os.path.exists(path):
            continue
        with open(path) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if cols[3] != listening:
                    continue
                addr, port = cols[1].split(":")
                out.append((name, _hex_addr(addr), int(port, 16), int(cols[9])))
    return out


def descendants(pid: int) -> set:
    children = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(ppid, []).append(int(d))
    seen, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for c in children.get(p, []):
            if c not in seen:
                seen.add(c)
                todo.append(c)
    return seen


def socket_inodes(pid: int) -> set:
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(int(link[8:-1]))
    except OSError:
        pass
    return inodes


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


# ------------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def cluster():
    assert loopback_only_namespace()
    ray.init(num_cpus=4, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    return make_sequence(tmp_path_factory.mktemp("seq"))


@pytest.fixture(scope="module")
def cli_out(sequence, cli, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli")
    t = time.perf_counter()
    cli("segment", sequence, "--device", "cpu", "--width", SEQ_WIDTH, "--out", out, "--no-eval")
    print(f"\nfidnet segment: {len(os.listdir(sequence / 'velodyne'))} scans in {time.perf_counter() - t:.1f} s")
    return out


def tree(root: Path) -> dict:
    """Relative path → bytes of every file under root (hidden temporaries included)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------------------------
# Tests


def test_cluster_is_loopback_only(cluster):
    assert ray.util.get_node_ip_address() == "127.0.0.1"
    ours = descendants(os.getpid()) | {os.getpid()}
    inodes = set().union(*(socket_inodes(p) for p in ours))
    socks = listening_sockets()
    mine = [s for s in socks if s[3] in inodes]
    assert len(mine) >= 3, f"found only {mine} of {socks}: the check would be vacuous"
    bad = [s for s in socks if not s[1].is_loopback]
    assert not bad, f"sockets on a non-loopback address: {bad}"
    print(f"\n{len(mine)} listening sockets of Ray processes, all on loopback: "
          + ", ".join(sorted({f'{a}:{p}' for _, a, p, _ in mine})))


def test_label_dataset_equals_cli(cluster, sequence, cli_out, tmp_path):
    n = len(os.listdir(sequence / "velodyne"))
    assert n >= 20
    out = tmp_path / "ray"
    s = fidnet.ray.label_dataset(sequence, out, num_actors=2, batch_size=2, device="cpu", width=SEQ_WIDTH)
    print(f"\nRay: {s}")
    assert s.scans == n and s.labelled == n and not s.failures and s.actors == 2
    assert s.points == sum(os.path.getsize(p) // 16 for p in (sequence / "velodyne").iterdir())
    assert len(s.actor_pids) == 2
    assert tree(out) == tree(cli_out), "label_dataset output differs from fidnet segment"
    check_after(s, out, cli_out)


def check_after(s, out, cli_out):
    files = sorted(p.name for p in (out / "sequences" / "00" / "predictions").iterdir())
    assert files == sorted(p.name for p in (cli_out / "sequences" / "00" / "predictions").iterdir())
    assert not [f for f in files if not f.endswith(".label")], files


def map_workers() -> list:
    return sorted(p for p in descendants(os.getpid()) if "MapWorker" in cmdline(p) and "_LabelActor" in cmdline(p))


def test_killed_actor_output_complete(cluster, sequence, cli_out, tmp_path):
    n = len(os.listdir(sequence / "velodyne"))
    out = tmp_path / "ray_killed"
    preds = out / "sequences" / "00" / "predictions"
    killed = {}

    def killer():
        deadline = time.time() + 300
        while time.time() < deadline:
            done = list(preds.glob("*.label")) if preds.is_dir() else []
            workers = map_workers()
            if len(done) >= 2 and len(workers) >= 2:
                victim = workers[0]
                os.kill(victim, signal.SIGKILL)
                killed["pid"] = victim
                killed["after"] = len(done)
                return
            time.sleep(0.02)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    s = fidnet.ray.label_dataset(sequence, out, num_actors=2, batch_size=2, device="cpu", width=SEQ_WIDTH)
    t.join(timeout=5)
    print(f"\nkilled actor process {killed.get('pid')} after {killed.get('after')} labels; Ray: {s}; "
          f"actor pids {s.actor_pids}, temporaries removed {s.removed_temporaries}")
    assert "pid" in killed, "the run ended before an actor could be killed"
    assert s.scans == n and s.labelled == n and not s.failures
    assert tree(out) == tree(cli_out), "after a killed actor the output differs from fidnet segment"
    check_after(s, out, cli_out)


def test_failed_scan_is_recorded(cluster, tmp_path, cli):
    d = tmp_path / "mixed"
    d.mkdir()
    pts = fidnet.read_scan(SAMPLE)
    pts[::3].tofile(d / "a.bin")
    (d / "b.bin").write_bytes(SAMPLE.read_bytes()[:100])
    (d / "c.bin").write_bytes(b"")
    pts[1::3].tofile(d / "d.bin")
    out = tmp_path / "out"
    s = fidnet.ray.label_dataset(d, out, num_actors=1, device="cpu", width=SEQ_WIDTH)
    assert s.scans == 4 and s.labelled == 2
    by_name = {Path(f.path).name: f for f in s.failures}
    assert sorted(by_name) == ["b.bin", "c.bin"]
    assert by_name["b.bin"].error == "FormatError" and by_name["c.bin"].error == "ScanError"
    for name, f in by_name.items():
        assert f.message == cli_error(cli("project", d / name, check=False))
    assert sorted(p.name for p in out.iterdir()) == ["a.label", "d.label"]
    for name in ("a", "d"):
        ref = tmp_path / f"ref_{name}"
        cli("segment", d / f"{name}.bin", "--device", "cpu", "--width", SEQ_WIDTH, "--out", ref, "--no-eval")
        assert (out / f"{name}.label").read_bytes() == (ref / f"{name}.label").read_bytes()


def test_outputs_planned_before_actors(cluster, tmp_path, cli):
    d = tmp_path / "sample"
    d.mkdir()
    for f in ("000000.bin", "000000.label"):
        (d / f).write_bytes((SAMPLE.parent / f).read_bytes())
    with pytest.raises(fidnet.OutputError) as info:
        fidnet.ray.label_dataset(d, d, device="cpu", width=SEQ_WIDTH)
    assert str(info.value) == cli_error(cli("segment", d, "--out", d, "--device", "cpu", check=False))
    assert (d / "000000.label").read_bytes() == (SAMPLE.parent / "000000.label").read_bytes()


def test_settings_checked_before_actors(cluster, tmp_path):
    with pytest.raises(fidnet.SettingError, match="unknown sensor 'nope'"):
        fidnet.ray.label_dataset(SAMPLE, tmp_path, sensor="nope")
    with pytest.raises(fidnet.FileError):
        fidnet.ray.label_dataset(tmp_path / "missing", tmp_path)


def test_module_cli(cluster, sequence, cli_out, tmp_path):
    scans = sorted((sequence / "velodyne").iterdir())[:3]
    out = tmp_path / "m"
    gcs = ray.get_runtime_context().gcs_address
    p = subprocess.run(
        [sys.executable, "-m", "fidnet.ray", *map(str, scans), str(out), "--address", gcs,
         "--num-actors", "1", "--device", "cpu", "--width", str(SEQ_WIDTH), "--json", str(tmp_path / "s.json")],
        capture_output=True, text=True, timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert "3/3 scans labelled" in p.stdout
    for scan in scans:
        name = scan.name.replace(".bin", ".label")
        assert (out / "sequences" / "00" / "predictions" / name).read_bytes() == \
            (cli_out / "sequences" / "00" / "predictions" / name).read_bytes()


def test_uris(cluster, sequence, cli_out, tmp_path):
    """URIs go through pyarrow's file systems (file:// here; s3://, gs://… the same way)."""
    out = tmp_path / "uri"
    s = fidnet.ray.label_dataset(sequence.as_uri(), out, num_actors=2, device="cpu", width=SEQ_WIDTH)
    n = len(os.listdir(sequence / "velodyne"))
    assert s.scans == n and s.labelled == n and not s.failures
    assert tree(out) == tree(cli_out)
    with pytest.raises(fidnet.FileError, match="missing.bin: No such file or directory"):
        fidnet.ray.label_dataset([(sequence / "velodyne" / "missing.bin").as_uri()], out, device="cpu")
