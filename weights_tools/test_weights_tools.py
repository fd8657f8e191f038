"""Tests of `convert.py` (NumPy only) and, where torch is installed, of `fidnet_torch.py` and the
committed fixtures. Run from the repository root:

    python3 -m unittest discover -s weights_tools -p 'test_*.py'
"""
import collections
import contextlib
import io
import json
import os
import pickle
import pickletools
import sys
import tempfile
import unittest
import zipfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import convert  # noqa: E402

FIXTURES = os.path.join(os.path.dirname(HERE), "tests", "fixtures")
GOLDEN_CKPT = os.path.join(FIXTURES, "golden_torch", "25")
GOLDEN_ST = os.path.join(FIXTURES, "golden_w8.safetensors")
TINY_WRAPPED = os.path.join(FIXTURES, "tiny_wrapped.pth")
TINY_LEGACY = os.path.join(FIXTURES, "tiny_legacy.pth")
TINY_ST = os.path.join(FIXTURES, "tiny_reference.safetensors")

try:
    import torch
    HAVE_TORCH = True
except Exception:  # not installed, or a broken install: the torch tests are skipped
    HAVE_TORCH = False
try:
    import safetensors.numpy as st_numpy
except Exception:
    st_numpy = None


def read_safetensors(path):
    """(OrderedDict name -> array in file order, dtypes, metadata), read with NumPy only."""
    with open(path, "rb") as f:
        data = f.read()
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + n])
    meta = header.pop("__metadata__", {})
    base = 8 + n
    items = sorted(header.items(), key=lambda kv: kv[1]["data_offsets"][0])
    out, dtypes, end = collections.OrderedDict(), {}, 0
    for name, h in items:
        a, b = h["data_offsets"]
        assert a == end, f"{name}: data not contiguous"
        end = b
        dt = {"F32": "<f4", "F16": "<f2"}[h["dtype"]]
        out[name] = np.frombuffer(data[base + a:base + b], dtype=dt).reshape(h["shape"])
        dtypes[name] = h["dtype"]
    assert base + end == len(data), "trailing bytes"
    return out, dtypes, meta


def rewrite_pickle_strings(pkl, fn):
    """`pkl` with every BINUNICODE string s replaced by fn(s) (memo indices are unaffected)."""
    out, last = [], 0
    ops = list(pickletools.genops(pkl))
    for i, (op, arg, pos) in enumerate(ops):
        if op.name == "BINUNICODE":
            new = fn(arg)
            if new != arg:
                end = ops[i + 1][2]
                enc = new.encode("utf-8")
                out += [pkl[last:pos], b"X", len(enc).to_bytes(4, "little"), enc]
                last = end
    out.append(pkl[last:])
    return b"".join(out)


def rewrite_zip(src, dst, fn=None, top=None, drop=()):
    """Copies a torch zip checkpoint, rewriting data.pkl's strings with `fn`, renaming the top
    folder to `top`, and leaving out entries whose name (after the folder) is in `drop`."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_STORED) as zout:
        for info in zin.infolist():
            folder, rest = info.filename.split("/", 1)
            if rest in drop:
                continue
            data = zin.read(info.filename)
            if rest == "data.pkl" and fn is not None:
                data = rewrite_pickle_strings(data, fn)
            zout.writestr(f"{top or folder}/{rest}", data)


def run_main(argv):
    """(exit code, stdout, stderr) of convert.main(argv)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = convert.main(argv)
    return code, out.getvalue(), err.getvalue()


class Tmp(unittest.TestCase):
    def setUp(self):
        self._tmp = tempfile.TemporaryDirectory()
        self.tmp = self._tmp.name

    def tearDown(self):
        self._tmp.cleanup()

    def path(self, name):
        return os.path.join(self.tmp, name)

    def convert_ok(self, src, dtype="f32"):
        dst = self.path("out.safetensors")
        code, out, err = run_main([src, dst, "--dtype", dtype])
        self.assertEqual(code, 0, err)
        tensors, dtypes, meta = read_safetensors(dst)
        if st_numpy is not None:  # the reference reader agrees with ours
            ref = st_numpy.load_file(dst)
            self.assertEqual(set(ref), set(tensors))
            for k in ref:
                np.testing.assert_array_equal(ref[k], tensors[k])
        return tensors, dtypes, meta, out

    def assert_refused(self, src, *fragments):
        dst = self.path("refused.safetensors")
        code, out, err = run_main([src, dst])
        self.assertEqual(code, 1, f"accepted {src}: {out}")
        self.assertIn(src, err)
        for f in fragments:
            self.assertIn(f, err)
        self.assertFalse(os.path.exists(dst), "an output file was left")
        self.assertEqual([n for n in os.listdir(self.tmp) if n.endswith(".tmp")], [])
        return err


class ConvertFixtures(Tmp):
    def test_golden_checkpoint_gives_the_fixture_tensors(self):
        tensors, dtypes, meta, out = self.convert_ok(GOLDEN_CKPT)
        ref, _, _ = read_safetensors(GOLDEN_ST)
        self.assertEqual(set(tensors), set(ref))
        for k in ref:
            np.testing.assert_array_equal(tensors[k], ref[k], err_msg=k)
        self.assertEqual(set(dtypes.values()), {"F32"})
        # The state_dict's module order, no num_batches_tracked, the architecture reported.
        arch = convert.infer_architecture({k: v.shape for k, v in tensors.items()})
        self.assertEqual(list(tensors), list(convert.expected_shapes(arch)))
        self.assertEqual(arch, {"in_channels": 8, "stem": [8, 16, 32, 64], "widths": [16] * 4,
                                "blocks": [3, 4, 6, 3], "head": [64, 16], "classes": 20})
        self.assertEqual(len(tensors), 218)
        self.assertIn("dropped 42 num_batches_tracked", out)
        self.assertIn("96,492 parameters", out)
        self.assertIn("top folder '25'", out)
        self.assertEqual(meta["source"], "25")

    def test_wrapped_module_prefixed_dict(self):
        tensors, _, _, out = self.convert_ok(TINY_WRAPPED)
        ref, _, _ = read_safetensors(TINY_ST)
        self.assertEqual(list(tensors), list(convert.expected_shapes(
            convert.infer_architecture({k: v.shape for k, v in ref.items()}))))
        for k in ref:
            np.testing.assert_array_equal(tensors[k], ref[k], err_msg=k)
        self.assertIn("under 'state_dict'", out)
        self.assertIn("stripped the 'module.' prefix from 260 keys", out)
        self.assertIn("5 input channels", out)

    def test_legacy_format(self):
        tensors, _, _, out = self.convert_ok(TINY_LEGACY)
        ref, _, _ = read_safetensors(TINY_ST)
        self.assertEqual(set(tensors), set(ref))
        for k in ref:
            np.testing.assert_array_equal(tensors[k], ref[k], err_msg=k)
        self.assertIn("legacy", out)

    def test_module_prefix_on_a_bare_state_dict(self):
        src = self.path("prefixed")
        rewrite_zip(GOLDEN_CKPT, src, lambda s: "module." + s
                    if s.startswith(("backend.", "semantic_head.")) else s)
        tensors, _, _, out = self.convert_ok(src)
        self.assertIn("stripped the 'module.' prefix from 260 keys", out)
        ref, _, _ = read_safetensors(GOLDEN_ST)
        for k in ref:
            np.testing.assert_array_equal(tensors[k], ref[k], err_msg=k)

    def test_cuda_locations_and_another_top_folder(self):
        src = self.path("cuda_ckpt")
        rewrite_zip(GOLDEN_CKPT, src, lambda s: "cuda:0" if s == "cpu" else s, top="archive")
        tensors, _, _, out = self.convert_ok(src)
        self.assertIn("storages on cuda:0", out)
        self.assertIn("top folder 'archive'", out)
        ref, _, _ = read_safetensors(GOLDEN_ST)
        for k in ref:
            np.testing.assert_array_equal(tensors[k], ref[k], err_msg=k)

    def test_f16_output(self):
        tensors, dtypes, _, out = self.convert_ok(GOLDEN_CKPT, "f16")
        ref, _, _ = read_safetensors(GOLDEN_ST)
        self.assertEqual(set(dtypes.values()), {"F16"})
        for k in ref:
            np.testing.assert_array_equal(tensors[k], ref[k].astype(np.float16), err_msg=k)
        self.assertIn("(F16)", out)

    def test_existing_output_is_replaced_whole(self):
        dst = self.path("out.safetensors")
        with open(dst, "wb") as f:
            f.write(b"old")
        code, _, err = run_main([TINY_LEGACY, dst])
        self.assertEqual(code, 0, err)
        self.assertEqual(len(read_safetensors(dst)[0]), 218)
        self.assertEqual(sorted(os.listdir(self.tmp)), ["out.safetensors"])

    def test_command_line(self):
        import subprocess
        dst = self.path("cli.safetensors")
        p = subprocess.run([sys.executable, os.path.join(HERE, "convert.py"), TINY_WRAPPED, dst],
                           capture_output=True, text=True)
        self.assertEqual(p.returncode, 0, p.stderr)
        self.assertIn("218 tensors (F32)", p.stdout)
        p = subprocess.run([sys.executable, os.path.join(HERE, "convert.py"), GOLDEN_ST, dst],
                           capture_output=True, text=True)
        self.assertEqual(p.returncode, 1)
        self.assertIn(f"error: {GOLDEN_ST}: neither a zip archive nor a pickle", p.stderr)


class Refusals(Tmp):
    def write(self, name, data):
        p = self.path(name)
        with open(p, "wb") as f:
            f.write(data)
        return p

    def zip_with(self, name, entries):
        p = self.path(name)
        with zipfile.ZipFile(p, "w") as z:
            for n, d in entries.items():
                z.writestr(n, d)
        return p

    def os_system_pickle(self, marker):
        cmd = f"touch {marker}".encode()
        return (b"\x80\x02cos\nsystem\nq\x00X" + len(cmd).to_bytes(4, "little") + cmd
                + b"q\x01\x85q\x02Rq\x03.")

    def test_random_bytes(self):
        rng = np.random.default_rng(1)
        self.assert_refused(self.write("noise", rng.bytes(4096)), "neither a zip archive nor a pickle")
        self.assert_refused(self.write("noise2", b"\x80\x02" + rng.bytes(4096)), "not a")
        self.assert_refused(self.write("empty", b""), "neither a zip archive nor a pickle")

    def test_pickle_of_a_list(self):
        err = self.assert_refused(self.write("list.pkl", pickle.dumps([1, 2, 3], protocol=2)),
                                  "a pickle of a list, not a torch.save checkpoint")
        self.assertNotIn("Traceback", err)

    def test_zip_without_data_pkl(self):
        src = self.zip_with("nodata.zip", {"archive/version": b"3\n", "archive/data/0": b"\0" * 8})
        self.assert_refused(src, "without a <folder>/data.pkl")

    def test_zip_holding_a_list(self):
        src = self.zip_with("list.zip", {"archive/data.pkl": pickle.dumps([1.0, "x"], protocol=2)})
        self.assert_refused(src, "holds a list, not a state_dict")

    def test_os_system_is_refused_and_not_run(self):
        marker = self.path("PWNED")
        raw = self.write("evil.pkl", self.os_system_pickle(marker))
        self.assert_refused(raw, "not a plain state_dict checkpoint: it references os.system")
        self.assertFalse(os.path.exists(marker))
        in_zip = self.zip_with("evil.zip", {"x/data.pkl": self.os_system_pickle(marker)})
        self.assert_refused(in_zip, "it references os.system")
        self.assertFalse(os.path.exists(marker))

    def test_load_from_bytes_is_refused(self):
        pkl = b"\x80\x02ctorch.storage\n_load_from_bytes\nq\x00."
        self.assert_refused(self.zip_with("lfb.zip", {"a/data.pkl": pkl}),
                            "torch.storage._load_from_bytes")

    def test_a_pickled_module_is_refused(self):
        pkl = b"\x80\x02cnetwork.ResNet\nFinal_Model\nq\x00)\x81q\x01."
        self.assert_refused(self.zip_with("model.zip", {"a/data.pkl": pkl}),
                            "it references network.ResNet.Final_Model", "state_dict() instead")

    def test_other_state_dicts_are_refused(self):
        renamed = self.path("renamed")
        rewrite_zip(GOLDEN_CKPT, renamed,
                    lambda s: "backend.convX.weight" if s == "backend.conv1.weight" else s)
        self.assert_refused(renamed, "missing tensor 'backend.conv1.weight'")
        extra = self.path("extra")
        rewrite_zip(GOLDEN_CKPT, extra,
                    lambda s: "semantic_head.bn3.bias" if s == "semantic_head.bn2.bias" else s)
        self.assert_refused(extra, "does not match ResNet34_point + SemanticHead",
                            "missing tensor 'semantic_head.bn2.bias'",
                            "unexpected tensor 'semantic_head.bn3.bias'")

    def test_damaged_archives(self):
        with open(GOLDEN_CKPT, "rb") as f:
            data = f.read()
        self.assert_refused(self.write("truncated", data[: len(data) // 2]), "not a")
        missing = self.path("missing_storage")
        rewrite_zip(GOLDEN_CKPT, missing, drop=("data/0",))
        self.assert_refused(missing, "storage '0' is referenced but")

    def test_existing_output_survives_a_refusal(self):
        dst = self.path("keep.safetensors")
        with open(dst, "wb") as f:
            f.write(b"precious")
        code, _, _ = run_main([self.write("list.pkl", pickle.dumps([1], protocol=2)), dst])
        self.assertEqual(code, 1)
        with open(dst, "rb") as f:
            self.assertEqual(f.read(), b"precious")

    def test_missing_file(self):
        code, _, err = run_main([self.path("nope"), self.path("o.safetensors")])
        self.assertEqual(code, 1)
        self.assertIn("nope: no such file", err)

    def test_out_of_bounds_strides_are_refused(self):
        s = convert.Storage("0", convert.StorageType("FloatStorage"), 4)
        s.data = np.arange(4, dtype="<f4").tobytes()
        ok, _ = convert.TensorRef(s, 1, (3,), (1,)).materialize("t", False)
        np.testing.assert_array_equal(ok, [1, 2, 3])
        with self.assertRaisesRegex(convert.CheckpointError, "past the end of its storage"):
            convert.TensorRef(s, 1, (2, 2), (2, 1)).materialize("t", False)
        with self.assertRaisesRegex(convert.CheckpointError, "malformed"):
            convert.TensorRef(s, -1, (1,), (1,)).materialize("t", False)

    def test_plain_values_beside_the_state_dict_are_allowed(self):
        obj = {"epoch": 3, "b": b"\x00\xff", "s": {1, 2}, "f": frozenset([3]), "c": 1 + 2j,
               "np": np.float64(0.5), "i": np.int64(7), "t": (None, True, "x", [1.5])}
        back = convert._unpickle(io.BytesIO(pickle.dumps(obj, protocol=2)), None)
        self.assertEqual(back, obj)


@unittest.skipUnless(HAVE_TORCH, "torch is not installed: the PyTorch twin and torch.load checks "
                                 "are skipped")
class WithTorch(Tmp):
    def test_released_twin_has_the_specs_parameters_keys_and_shapes(self):
        import fidnet_torch
        m = fidnet_torch.FIDNet()
        sd = m.state_dict()
        self.assertEqual(fidnet_torch.trainable_parameters(m), 6_054_612)
        self.assertEqual(len(sd), 260)
        self.assertEqual(sum(k.endswith("num_batches_tracked") for k in sd), 42)
        floats = [(k, tuple(v.shape)) for k, v in sd.items()
                  if not k.endswith("num_batches_tracked")]
        arch = {"in_channels": 8, "stem": [64, 128, 256, 512], "widths": [128] * 4,
                "blocks": [3, 4, 6, 3], "head": [512, 128], "classes": 20}
        self.assertEqual(floats, list(convert.expected_shapes(arch).items()))
        # A few shapes straight from docs/reference.md section 4.2.
        self.assertEqual(tuple(sd["backend.layer1.0.conv1.weight"].shape), (128, 512, 3, 3))
        self.assertEqual(tuple(sd["backend.layer1.0.downsample.0.weight"].shape), (128, 512, 1, 1))
        self.assertEqual(tuple(sd["semantic_head.conv_1.weight"].shape), (512, 1024, 1, 1))
        self.assertEqual(tuple(sd["backend.bn_2.running_var"].shape), (512,))
        self.assertNotIn("backend.layer2.1.downsample.0.weight", sd)
        self.assertEqual(fidnet_torch.trainable_parameters(fidnet_torch.FIDNet(in_channels=5)),
                         6_054_420)

    def test_twin_strides_and_fid_sizes(self):
        import fidnet_torch
        m = fidnet_torch.FIDNet(width_div=16).eval()
        x = torch.randn(1, 8, 15, 33)
        sizes = {}
        for name in ("layer1", "layer2", "layer3", "layer4"):
            getattr(m.backend, name).register_forward_hook(
                lambda mod, inp, out, name=name: sizes.__setitem__(name, tuple(out.shape[2:])))
        with torch.no_grad():
            self.assertEqual(tuple(m(x).shape), (1, 20, 15, 33))
        self.assertEqual(sizes, {"layer1": (15, 33), "layer2": (8, 17), "layer3": (4, 9),
                                 "layer4": (2, 5)})

    def test_released_model_converts(self):
        import fidnet_torch
        src = self.path("25")
        torch.save(fidnet_torch.FIDNet().state_dict(), src)
        tensors, _, _, out = self.convert_ok(src)
        self.assertEqual(len(tensors), 218)
        self.assertIn("6,054,612 parameters", out)
        self.assertIn("8 input channels, stem [64, 128, 256, 512], layer widths [128, 128, 128, "
                      "128], blocks [3, 4, 6, 3], head [512, 128], 20 classes", out)

    def test_converter_agrees_with_torch_load(self):
        for path in (GOLDEN_CKPT, TINY_WRAPPED, TINY_LEGACY):
            # torch >= 2.6 refuses the legacy (pre-zip) format under weights_only; the fixture is ours.
            obj = torch.load(path, map_location="cpu", weights_only=path != TINY_LEGACY)
            sd = obj["state_dict"] if "state_dict" in obj else obj
            mine, kinds, _ = convert.load_state_dict(path)
            self.assertEqual(list(mine), [k.removeprefix("module.") for k in sd])
            for k, v in sd.items():
                np.testing.assert_array_equal(mine[k.removeprefix("module.")], v.numpy(),
                                              err_msg=f"{path}: {k}")

    def test_rewritten_cuda_checkpoint_still_loads_in_torch(self):
        src = self.path("cuda_ckpt")
        rewrite_zip(GOLDEN_CKPT, src, lambda s: "cuda:0" if s == "cpu" else s, top="archive")
        sd = torch.load(src, map_location="cpu", weights_only=True)
        mine, _, info = convert.load_state_dict(src)
        self.assertEqual(info["locations"], ["cuda:0"])
        for k, v in sd.items():
            np.testing.assert_array_equal(mine[k], v.numpy())

    def test_views_strides_and_dtypes(self):
        big = torch.arange(40, dtype=torch.float32).reshape(5, 8)
        obj = collections.OrderedDict([
            ("t", big.t()), ("slice", big[1:3, 2:7]), ("step", big.reshape(-1)[3::4]),
            ("scalar", torch.tensor(2.5)), ("empty", torch.zeros(0, 3)),
            ("h", torch.randn(3, 4).half()), ("d", torch.randn(2, 3).double()),
            ("bf", torch.randn(6).bfloat16()), ("i", torch.arange(5)),
            ("b", torch.tensor([True, False])),
        ])
        for legacy in (False, True):
            src = self.path(f"views{legacy}")
            torch.save(obj, src, _use_new_zipfile_serialization=not legacy)
            mine, kinds, _ = convert.load_state_dict(src)
            for k, v in obj.items():
                got = mine[k]
                if kinds[k] == "bfloat16":
                    np.testing.assert_array_equal(convert.to_float(got, "bfloat16"),
                                                  v.float().numpy())
                else:
                    np.testing.assert_array_equal(got, v.numpy(), err_msg=k)
                    self.assertEqual(got.dtype, v.numpy().dtype)
                self.assertEqual(tuple(got.shape), tuple(v.shape))

    def test_golden_logits_are_the_twins_output(self):
        import fidnet_torch
        ref, _, _ = read_safetensors(GOLDEN_ST)
        m = fidnet_torch.FIDNet(width_div=8)
        missing, unexpected = m.load_state_dict(
            {k: torch.from_numpy(v.copy()) for k, v in ref.items()}, strict=False)
        self.assertEqual(unexpected, [])
        self.assertTrue(all(k.endswith("num_batches_tracked") for k in missing))
        x = torch.from_numpy(np.load(os.path.join(FIXTURES, "golden_input.npy")))[None]
        with torch.no_grad():
            got = m.eval()(x)[0].numpy()
        want = np.load(os.path.join(FIXTURES, "golden_logits.npy"))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)


if __name__ == "__main__":
    unittest.main()
