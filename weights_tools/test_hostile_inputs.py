"""Hostile inputs for `convert.py` (issue 13): tiny files that used to make it allocate gigabytes or
end in a traceback. Each test builds its file by hand (pickle opcodes, zip records; no torch), runs
`convert.main` in a child process under an address-space limit of 1 GiB, and checks that the
child refuses the file by name with the reason, without a traceback, within seconds and with a
small peak memory. Run from the repository root:

    python3 -m unittest discover -s weights_tools -p 'test_*.py'
"""
import os
import pickle
import struct
import subprocess
import sys
import tempfile
import textwrap
import time
import unittest
import zipfile
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import convert  # noqa: E402

GIB = 1 << 30
# The child's peak resident memory must stay under this (it imports numpy: about 40 MB).
MAX_CHILD_RSS = 300 << 20
MAX_CHILD_SECONDS = 20

# --------------------------------------------------------------------------------------------------
# Pickle opcodes, written by hand (protocol 2 and a few of 4/5).


def p_global(module, name):
    return b"c" + module.encode() + b"\n" + name.encode() + b"\n"


def p_str(s):
    e = s.encode("utf-8")
    return b"X" + struct.pack("<I", len(e)) + e


def p_int(i):
    if 0 <= i < 256:
        return b"K" + bytes([i])
    if -2**31 <= i < 2**31:
        return b"J" + struct.pack("<i", i)
    n = (i.bit_length() + 8) // 8
    return b"\x8a" + bytes([n]) + i.to_bytes(n, "little", signed=True)


def p_tuple(*items):
    return b"(" + b"".join(items) + b"t"


def p_od():
    return p_global("collections", "OrderedDict") + b")R"


def p_tensor(key, numel, offset, size, stride, stype="FloatStorage", legacy=False):
    """`torch._utils._rebuild_tensor_v2(storage(key, numel), offset, size, stride, False, {})`."""
    pid = [p_str("storage"), p_global("torch", stype), p_str(key), p_str("cpu"), p_int(numel)]
    if legacy:
        pid.append(b"N")
    args = p_tuple(p_tuple(*pid) + b"Q", p_int(offset), p_tuple(*map(p_int, size)),
                   p_tuple(*map(p_int, stride)), b"\x89", p_od())
    return p_global("torch._utils", "_rebuild_tensor_v2") + args + b"R"


def p_state_dict(entries):
    """A protocol-2 pickle of an OrderedDict name -> pickled value (bytes)."""
    body = b"".join(p_str(k) + v for k, v in entries)
    return b"\x80\x02" + p_od() + b"(" + body + b"u."


# --------------------------------------------------------------------------------------------------
# Zip archives written record by record (so that headers can lie and members can be pre-deflated).


def zip_raw(path, members):
    """members: (name, method, stored bytes, crc, file_size) each; writes a plain zip."""
    out, central = bytearray(), bytearray()
    for name, method, data, crc, size in members:
        n = name.encode()
        off = len(out)
        out += struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, method, 0, 0x21, crc, len(data),
                           size, len(n), 0) + n + data
        central += struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, method, 0, 0x21, crc,
                               len(data), size, len(n), 0, 0, 0, 0, 0, off) + n
    cd_off = len(out)
    out += central + struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members),
                                 len(central), cd_off, 0)
    with open(path, "wb") as f:
        f.write(out)


def stored(name, data):
    return (name, zipfile.ZIP_STORED, data, zlib.crc32(data), len(data))


def deflated_zeros(name, mib, claimed_size=None):
    """A member inflating to `mib` MiB of zeros (about 1 KB per MiB on disk), its header claiming
    `claimed_size` bytes (the true size by default)."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = c.compress(b"\0" * (1 << 20)) + c.flush(zlib.Z_FULL_FLUSH)  # the same for every MiB
    stream = block * mib + c.flush(zlib.Z_FINISH)
    size = mib << 20 if claimed_size is None else claimed_size
    crc, zero = 0, b"\0" * (1 << 20)
    for _ in range(size >> 20):
        crc = zlib.crc32(zero, crc)
    crc = zlib.crc32(b"\0" * (size & ((1 << 20) - 1)), crc)
    return (name, zipfile.ZIP_DEFLATED, stream, crc, size)


def legacy_file(path, main_pickle, keys, storages):
    """A legacy torch.save file: magic, protocol, system info, `main_pickle`, the key list, then
    for each storage its 8-byte element count and its bytes."""
    with open(path, "wb") as f:
        f.write(pickle.dumps(convert.LEGACY_MAGIC, protocol=2))
        f.write(pickle.dumps(convert.LEGACY_PROTOCOL, protocol=2))
        f.write(pickle.dumps({"protocol_version": 1001, "little_endian": True,
                              "type_sizes": {"short": 2, "int": 4, "long": 4}}, protocol=2))
        f.write(main_pickle)
        f.write(pickle.dumps(keys, protocol=2))
        for numel, data in storages:
            f.write(struct.pack("<q", numel) + data)


# --------------------------------------------------------------------------------------------------

CHILD = textwrap.dedent("""
    import resource, sys, time
    resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
    sys.path.insert(0, {here!r})
    import convert
    t = time.time()
    code = convert.main(sys.argv[1:])
    # VmHWM: this process's peak resident memory (ru_maxrss would carry the forking parent's).
    with open("/proc/self/status") as f:
        hwm = [int(l.split()[1]) * 1024 for l in f if l.startswith("VmHWM:")][0]
    print("CHILD", code, time.time() - t, hwm, file=sys.stderr)
    sys.exit(code)
""")


def run_child(argv, limit=GIB, module_dir=HERE):
    """(exit code, stderr, peak RSS bytes, seconds) of `convert.main(argv)` run in a child process
    under RLIMIT_AS = `limit`."""
    t = time.time()
    p = subprocess.run([sys.executable, "-c", CHILD.format(limit=limit, here=module_dir)] + argv,
                       capture_output=True, text=True, timeout=120)
    seconds = time.time() - t
    rss = None
    for line in p.stderr.splitlines():
        if line.startswith("CHILD "):
            rss = int(line.split()[3])
    return p.returncode, p.stderr, rss, seconds


class Hostile(unittest.TestCase):
    def setUp(self):
        self._tmp = tempfile.TemporaryDirectory()
        self.tmp = self._tmp.name

    def tearDown(self):
        self._tmp.cleanup()

    def path(self, name):
        return os.path.join(self.tmp, name)

    def zip_ckpt(self, name, pkl, storages=(), extra=()):
        p = self.path(name)
        zip_raw(p, [stored("archive/data.pkl", pkl)]
                + [stored(f"archive/data/{k}", d) for k, d in storages] + list(extra))
        return p

    def assert_refused(self, src, *fragments):
        """Runs the converter on `src` in a bounded child; checks it refused `src` for a reason
        containing every fragment, quickly and with a small peak memory. Returns stderr."""
        dst = self.path("out.safetensors")
        code, err, rss, seconds = run_child([src, dst])
        self.assertEqual(code, 1, f"not refused (exit {code}): {err[-2000:]}")
        self.assertNotIn("Traceback", err)
        self.assertIn(f"convert.py: error: {src}: ", err)
        for f in fragments:
            self.assertIn(f, err)
        self.assertIsNotNone(rss, err)
        self.assertLess(rss, MAX_CHILD_RSS, f"peak RSS {rss >> 20} MiB")
        self.assertLess(seconds, MAX_CHILD_SECONDS)
        self.assertFalse(os.path.exists(dst))
        return err

    def test_help_states_the_limits(self):
        p = subprocess.run([sys.executable, os.path.join(HERE, "convert.py"), "--help"],
                           capture_output=True, text=True)
        self.assertEqual(p.returncode, 0)
        for f in ("512 MiB", "128 Mi elements", "100,000 entries", "64 MiB", "500,000 opcodes",
                  "128 MiB of objects"):
            self.assertIn(f, " ".join(p.stdout.split()))

    # (1) A stride-0 view: 4 bytes of storage seen as a 20000 x 20000 tensor (1.6 GB as f32).
    def test_stride_zero_view_is_refused(self):
        pkl = p_state_dict([("backend.conv1.weight",
                             p_tensor("0", 1, 0, (20000, 20000), (0, 0)))])
        src = self.zip_ckpt("stride0", pkl, [("0", b"\0" * 4)])
        self.assert_refused(src, "tensor 'backend.conv1.weight'", "400,000,000 elements",
                            "more than the limit")

    def test_many_views_of_one_storage_add_up(self):
        # 200 tensors of 1 Mi elements, each a stride-0 view of one element: 800 MiB in total.
        entries = [(f"t{i}", p_tensor("0", 1, 0, (1024, 1024), (0, 0))) for i in range(200)]
        src = self.zip_ckpt("views", p_state_dict(entries), [("0", b"\0" * 4)])
        self.assert_refused(src, "the tensors hold", "more than the limit")

    def test_small_stride_zero_views_still_convert_as_before(self):
        s = convert.Storage("0", convert.StorageType("FloatStorage"), 3)
        s.data = b"\0\0\x80?\0\0\0@\0\0@@"  # 1, 2, 3
        arr, kind = convert.TensorRef(s, 1, (3, 2), (0, 1)).materialize("t", False)
        self.assertEqual(arr.tolist(), [[2.0, 3.0]] * 3)
        self.assertEqual(kind, "float")

    def test_malformed_sizes_and_strides(self):
        for size, stride, frags in (((2,), (-1,), ("tensor 't'", "malformed")),
                                    ((2**70,), (0,), ("tensor 't'", "malformed")),
                                    ((1,) * 40, (1,) * 40, ("size has 40 entries, more than 32",))):
            pkl = p_state_dict([("t", p_tensor("0", 1, 0, size, stride))])
            src = self.zip_ckpt(f"bad{len(size)}{stride[0]}", pkl, [("0", b"\0" * 4)])
            self.assert_refused(src, *frags)

    # (2) Zip bombs.
    def test_zip_bomb_storage_is_refused_before_inflating(self):
        pkl = p_state_dict([("t", p_tensor("0", 1, 0, (1,), (1,)))])
        src = self.path("bomb")
        zip_raw(src, [stored("archive/data.pkl", pkl), deflated_zeros("archive/data/0", 1500)])
        self.assertLess(os.path.getsize(src), 2 << 20)
        self.assert_refused(src, "archive/data/0", "inflates to 1,572,864,000 bytes",
                            "more than the limit")

    def test_zip_bomb_with_a_lying_header_stops_at_the_header_size(self):
        # The header says 4 bytes; the deflate stream holds 1500 MiB. Only 4 bytes are inflated.
        pkl = p_state_dict([("t", p_tensor("0", 1, 0, (1,), (1,)))])
        src = self.path("liar")
        zip_raw(src, [stored("archive/data.pkl", pkl),
                      deflated_zeros("archive/data/0", 1500, claimed_size=4)])
        self.assert_refused(src, "not a FIDNet")  # 4 bytes read fine, then not FIDNet

    def test_zip_bomb_data_pkl_is_refused(self):
        src = self.path("pklbomb")
        zip_raw(src, [deflated_zeros("archive/data.pkl", 1500)])
        self.assert_refused(src, "archive/data.pkl", "inflates to 1,572,864,000 bytes")

    def test_other_compression_methods_are_refused(self):
        src = self.path("bz2")
        with zipfile.ZipFile(src, "w", zipfile.ZIP_BZIP2) as z:
            z.writestr("archive/data.pkl", p_state_dict([]))
        self.assert_refused(src, "archive/data.pkl", "compression method 12")

    def test_too_many_zip_entries_are_refused(self):
        pkl = p_state_dict([])
        src = self.path("entries")
        with zipfile.ZipFile(src, "w") as z:  # zip64: more than 65,535 entries
            z.writestr("archive/data.pkl", pkl)
            for i in range(convert.MAX_ZIP_ENTRIES):
                z.writestr(f"archive/x{i}", b"")
        self.assert_refused(src, f"{convert.MAX_ZIP_ENTRIES + 1:,} entries")

    # (3) Big objects built by the pickle stream.
    def test_pickled_bytearray_of_a_size_is_refused(self):
        pkl = b"\x80\x02" + p_global("builtins", "bytearray") + p_int(1_500_000_000) + b"\x85R."
        self.assert_refused(self.zip_ckpt("bytearray", pkl), "bytearray")
        legacy = self.path("bytearray_legacy")
        with open(legacy, "wb") as f:
            f.write(pkl)
        self.assert_refused(legacy, "bytearray")

    def test_length_prefix_past_the_end_is_refused(self):
        # BINBYTES8 / BYTEARRAY8 / BINUNICODE8 claiming 1.5 GB (the C unpickler allocates first).
        for op in (b"\x8e", b"\x96", b"\x8d"):
            pkl = b"\x80\x05" + op + struct.pack("<Q", 1_500_000_000) + b"abc."
            err = self.assert_refused(self.zip_ckpt(f"len{op[0]}", pkl), "pickle")
            self.assertTrue("truncated" in err or "ends inside" in err, err)

    def test_many_small_objects_are_refused(self):
        # 7 million EMPTY_SET opcodes (7 MB, a few KB deflated) would build 1.5 GB of sets.
        pkl = b"\x80\x04" + b"\x8f" * 7_000_000 + b"."
        src = self.path("sets")
        c = zlib.compressobj(9, zlib.DEFLATED, -15)
        z = c.compress(pkl) + c.flush()
        zip_raw(src, [("archive/data.pkl", zipfile.ZIP_DEFLATED, z, zlib.crc32(pkl), len(pkl))])
        self.assert_refused(src, "opcodes")

    def test_big_pickle_is_refused(self):
        pkl = b"\x80\x02" + (b"\x8e" + struct.pack("<Q", 1 << 20) + b"\0" * (1 << 20) + b"0") * 70
        self.assert_refused(self.zip_ckpt("bigpkl", pkl + b"N."), "data.pkl", "more than the limit")

    def test_copies_through_the_memo_are_bounded(self):
        # One 1 MiB string, then 2000 calls of _codecs.encode on it (memo references): 2 GB.
        body = p_str("x" * (1 << 20)) + b"q\x00" + b"(" + (
            p_global("_codecs", "encode") + b"h\x00" + p_str("latin1") + b"\x86R") * 2000 + b"l"
        pkl = b"\x80\x02" + body + b"."
        self.assert_refused(self.zip_ckpt("memo", pkl), "more than")

    def test_huge_memo_index_is_refused(self):
        pkl = b"\x80\x02N" + b"r" + struct.pack("<I", 0xFFFFFFF0) + b"."
        self.assert_refused(self.zip_ckpt("memoidx", pkl), "memo")

    def test_colliding_dict_keys_are_refused(self):
        # Keys k * (2**61 - 1) all hash alike: inserting n of them costs n**2 comparisons.
        items = b"".join(p_int(k * (2**61 - 1)) + b"N" for k in range(1, 50_000))
        pkl = b"\x80\x02}(" + items + b"u."
        self.assert_refused(self.zip_ckpt("collide", pkl), "dict key")

    def test_deep_nesting_is_refused(self):
        pkl = b"\x80\x02" + b"]" * 200_000 + b"a" * 199_999 + b"."
        self.assert_refused(self.zip_ckpt("deep", pkl), "not a state_dict")

    def test_huge_strings_are_not_echoed(self):
        key = "k" * (8 << 20)
        pkl = p_state_dict([(key, b"N")])
        err = self.assert_refused(self.zip_ckpt("longkey", pkl), "not a state_dict")
        self.assertLess(len(err), 4000)

    # (4) Legacy checkpoints whose storage sizes lie.
    def test_legacy_lying_storage_sizes(self):
        for numel in (2**61, 2**40, 400_000_000):
            main = p_state_dict([("t", p_tensor("0", numel, 0, (1,), (1,), legacy=True))])
            src = self.path(f"legacy{numel}")
            legacy_file(src, main, ["0"], [(numel, b"\0" * 16)])
            self.assert_refused(src, "storage '0'", f"{numel:,} elements", "remain in the file")

    def test_legacy_storages_beyond_the_limit(self):
        main = p_state_dict([("t", p_tensor("0", 200 << 20, 0, (1,), (1,), legacy=True))])
        src = self.path("legacy_big")
        with open(src, "wb"):
            pass
        legacy_file(src, main, ["0"], [])
        with open(src, "ab") as f:  # a sparse file: 800 MiB of storage that take no disk space
            f.write(struct.pack("<q", 200 << 20))
            f.truncate(f.tell() + (800 << 20))
        self.assert_refused(src, "storage '0'", "more than the limit")

    def test_legacy_truncated_and_garbled(self):
        main = p_state_dict([("t", p_tensor("0", 4, 0, (1,), (1,), legacy=True))])
        src = self.path("legacy_ok")
        legacy_file(src, main, ["0"], [(4, b"\0" * 16)])
        with open(src, "rb") as f:
            data = f.read()
        for cut in range(20, len(data), 7):
            p = self.path(f"cut{cut}")
            with open(p, "wb") as f:
                f.write(data[:cut])
            code, err = run_main_inproc([p, self.path("o.safetensors")])
            self.assertEqual(code, 1, f"cut at {cut}: {err}")
            self.assertIn(p, err)


def run_main_inproc(argv):
    import contextlib
    import io
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = convert.main(argv)
    return code, err.getvalue()


if __name__ == "__main__":
    unittest.main()
