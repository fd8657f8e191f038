"""Convert the FIDNet authors' PyTorch checkpoint to safetensors, without PyTorch.

    python3 weights_tools/convert.py CHECKPOINT OUT.safetensors [--dtype f32|f16]

CHECKPOINT is what `torch.save(model.state_dict(), path)` wrote (the released file is called `25`,
saved by PyTorch 1.7.1, probably holding CUDA tensors): the zip format of PyTorch >= 1.6 (whatever the
archive's top folder is called) or the legacy format (magic number, protocol, system info, the pickle,
then the raw storages). A dict wrapping the state_dict under `state_dict`, `model`, `net`,
`model_state_dict` or `state` is accepted too, and a DataParallel `module.` prefix is stripped.

The output has the state_dict's key names (`docs/reference.md` section 4.2) in f32 (or f16), in the
state_dict's order. The 42 `num_batches_tracked` counters (int64, unused at inference) are dropped.
The keys and shapes are checked against `ResNet34_point` + `SemanticHead` (input channels, widths,
block counts and classes are read from the shapes), so that a wrong file is refused here, by name.

Only NumPy is needed. The checkpoint is read by a restricted unpickler that resolves the handful of
globals a state_dict pickle uses (`collections.OrderedDict`, `torch._utils._rebuild_tensor_v2`, the
`torch.*Storage` types, a few plain builtins) to local stand-ins and refuses every other global, so
nothing in the file can run code. The output is written atomically (temporary file, then rename).

Exit status: 0 written, 1 refused (the message names the file), 2 bad command line.
"""
import _compat_pickle
import argparse
import collections
import json
import math
import os
import pickle
import sys
import tempfile
import zipfile

import numpy as np

# The first pickle of a legacy (non-zip) torch.save file is this integer; the second is 1001.
LEGACY_MAGIC = 0x1950A86A20F9469CFC6C
LEGACY_PROTOCOL = 1001

# Where a wrapper dict keeps the state_dict (CENet and most training scripts: `state_dict`).
WRAPPER_KEYS = ("state_dict", "model", "net", "model_state_dict", "state")

# state_dict keys of the stem convolutions and their BatchNorms (the authors' names).
STEM = (("backend.conv1", "backend.bn_0"), ("backend.conv2", "backend.bn"),
        ("backend.conv3", "backend.bn_1"), ("backend.conv4", "backend.bn_2"))
BN_PARAMS = ("weight", "bias", "running_mean", "running_var")


class CheckpointError(Exception):
    """The file is not a checkpoint this tool converts; the message says why."""


# --------------------------------------------------------------------------------------------------
# Stand-ins for the torch objects a state_dict pickle refers to.

class StorageType:
    """A `torch.FloatStorage`-like class token: the element type of a storage."""

    # name -> (numpy dtype, kind). BFloat16 has no numpy dtype: it is read as uint16 bit patterns.
    TYPES = {
        "FloatStorage": ("<f4", "float"), "HalfStorage": ("<f2", "float"),
        "DoubleStorage": ("<f8", "float"), "BFloat16Storage": ("<u2", "bfloat16"),
        "LongStorage": ("<i8", "int"), "IntStorage": ("<i4", "int"),
        "ShortStorage": ("<i2", "int"), "CharStorage": ("i1", "int"),
        "ByteStorage": ("u1", "int"), "BoolStorage": ("?", "bool"),
    }

    def __init__(self, name):
        self.name = name
        self.dtype = np.dtype(self.TYPES[name][0])
        self.kind = self.TYPES[name][1]

    def __repr__(self):
        return f"torch.{self.name}"


class Storage:
    """A storage referenced by the pickle: `numel` elements of `stype`, starting `elem_offset`
    elements into the raw bytes of `root` (itself for all but legacy storage views)."""

    def __init__(self, key, stype, numel, root=None, elem_offset=0):
        self.key, self.stype, self.numel = key, stype, numel
        self.root = root if root is not None else self
        self.elem_offset = elem_offset
        self.data = None  # bytes of a root storage, set when read

    def array(self, big_endian):
        raw = self.root.data
        if raw is None:
            raise CheckpointError(f"storage '{self.root.key}' is referenced but its data is missing")
        dtype = self.stype.dtype.newbyteorder(">") if big_endian else self.stype.dtype
        flat = np.frombuffer(raw, dtype=dtype, count=self.root.numel)
        return flat[self.elem_offset:self.elem_offset + self.numel]


class TensorRef:
    """A tensor as the pickle describes it (storage, offset, size, stride); `materialize` copies
    it out once the storages are read."""

    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride

    def materialize(self, name, big_endian):
        s = self.storage
        ok = (isinstance(s, Storage) and isinstance(self.offset, int) and self.offset >= 0
              and isinstance(self.size, tuple) and isinstance(self.stride, tuple)
              and len(self.size) == len(self.stride)
              and all(isinstance(v, int) and v >= 0 for v in self.size + self.stride))
        if not ok:
            raise CheckpointError(f"tensor '{name}' has a malformed size/stride/offset")
        count = math.prod(self.size)
        if count == 0:
            return np.zeros(self.size, dtype=s.stype.dtype), s.stype.kind
        last = self.offset + sum((n - 1) * st for n, st in zip(self.size, self.stride))
        if last >= s.numel:
            raise CheckpointError(
                f"tensor '{name}' (size {list(self.size)}, stride {list(self.stride)}, offset "
                f"{self.offset}) reaches past the end of its storage of {s.numel} elements")
        flat = s.array(big_endian)
        item = flat.dtype.itemsize
        view = np.lib.stride_tricks.as_strided(
            flat[self.offset:], shape=self.size, strides=[st * item for st in self.stride],
            writeable=False)
        # np.array copies the strided view into a fresh little-endian C-order array.
        return np.array(view, dtype=s.stype.dtype.newbyteorder("<")), s.stype.kind


class _TorchClass:
    """Stands for `torch.Tensor` / `torch.nn.Parameter` when they appear as plain arguments."""

    def __init__(self, name):
        self.name = name


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False,
                       backward_hooks=None, metadata=None):
    return TensorRef(storage, storage_offset, tuple(size), tuple(stride))


def _rebuild_tensor(storage, storage_offset, size, stride):
    return TensorRef(storage, storage_offset, tuple(size), tuple(stride))


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None, state=None):
    return data


_REBUILDERS = (_rebuild_tensor_v2, _rebuild_tensor, _rebuild_parameter)


def _rebuild_from_type_v2(func, new_type, args, state):
    if func not in _REBUILDERS or not isinstance(args, tuple):
        raise CheckpointError("a tensor subclass is rebuilt with an unexpected function")
    return func(*args)


def _np_dtype(spec, align=False, copy=False):
    if not isinstance(spec, str):
        raise CheckpointError("a numpy dtype in the checkpoint is not a plain type name")
    dt = np.dtype(spec)
    if dt.hasobject:
        raise CheckpointError("the checkpoint holds a numpy object dtype")
    return dt


def _np_scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype) or dtype.hasobject or not isinstance(data, bytes):
        raise CheckpointError("the checkpoint holds a numpy scalar of an unsupported kind")
    return np.frombuffer(data, dtype=dtype, count=1)[0]


def _codecs_encode(text, encoding="utf-8"):
    # Protocol-2 pickles store bytes as _codecs.encode(str, 'latin1').
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1", "utf-8", "utf8"):
        raise CheckpointError("the checkpoint encodes bytes in an unexpected way")
    return text.encode(encoding)


def _torch_device(*args):
    return ":".join(str(a) for a in args)


SAFE_GLOBALS = {
    "collections.OrderedDict": collections.OrderedDict,
    "builtins.set": set, "builtins.frozenset": frozenset, "builtins.bytearray": bytearray,
    "builtins.complex": complex, "builtins.slice": slice,
    "_codecs.encode": _codecs_encode,
    "torch._utils._rebuild_tensor_v2": _rebuild_tensor_v2,
    "torch._utils._rebuild_tensor": _rebuild_tensor,
    "torch._utils._rebuild_parameter": _rebuild_parameter,
    "torch._utils._rebuild_parameter_with_state": _rebuild_parameter,
    "torch._tensor._rebuild_from_type_v2": _rebuild_from_type_v2,
    "torch.Tensor": _TorchClass("torch.Tensor"),
    "torch.nn.parameter.Parameter": _TorchClass("torch.nn.parameter.Parameter"),
    "torch.device": _torch_device,
    "numpy.dtype": _np_dtype,
    "numpy.core.multiarray.scalar": _np_scalar,
    "numpy._core.multiarray.scalar": _np_scalar,
}


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickles a state_dict checkpoint: only `SAFE_GLOBALS` and `torch.*Storage` resolve; storages
    come from `load_storage(pid)`."""

    def __init__(self, file, load_storage):
        super().__init__(file, encoding="utf-8")
        self._load_storage = load_storage

    def find_class(self, module, name):
        # Protocol-2 pickles name Python 2 modules (`__builtin__.set`); map them as pickle does.
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        full = f"{module}.{name}"
        if full in SAFE_GLOBALS:
            return SAFE_GLOBALS[full]
        if module == "torch" and name in StorageType.TYPES:
            return StorageType(name)
        if full == "torch.storage._load_from_bytes":
            raise CheckpointError(
                "not a plain state_dict checkpoint: it references torch.storage._load_from_bytes "
                "(storages saved through pickle's own protocol, which only torch can read); load it "
                "with torch and save model.state_dict() again")
        hint = ""
        if module.startswith("__torch__"):
            hint = " (a TorchScript archive, not a state_dict)"
        elif module not in ("builtins", "os", "posix", "nt", "subprocess", "sys") \
                and not module.startswith(("torch", "numpy", "collections")):
            hint = " (a whole pickled model or another object? save model.state_dict() instead)"
        raise CheckpointError(f"not a plain state_dict checkpoint: it references {full}{hint}")

    def persistent_load(self, pid):
        return self._load_storage(pid)


# --------------------------------------------------------------------------------------------------
# Reading the two container formats.

def _unpickle(fileobj, load_storage):
    try:
        return RestrictedUnpickler(fileobj, load_storage).load()
    except CheckpointError:
        raise
    except Exception as e:  # a damaged or foreign pickle: any error the unpickler raises
        raise CheckpointError(f"not a readable pickle ({type(e).__name__}: {e})") from None


def _storage_pid(pid, legacy):
    n = 6 if legacy else 5
    if not (isinstance(pid, tuple) and len(pid) == n and pid[0] in ("storage", b"storage")):
        raise CheckpointError(f"unexpected persistent id {str(pid)[:80]} (not a torch storage)")
    _, stype, key, location, numel = pid[:5]
    if not isinstance(stype, StorageType):
        raise CheckpointError(f"storage '{key}' has an unsupported type {stype!r}")
    if not isinstance(key, str) or not isinstance(numel, int) or numel < 0:
        raise CheckpointError(f"malformed storage reference {str(pid)[:80]}")
    return stype, key, str(location), numel


def _read_zip(path, zf):
    pkls = [n for n in zf.namelist() if n.count("/") == 1 and n.endswith("/data.pkl")]
    if not pkls:
        raise CheckpointError("a zip archive without a <folder>/data.pkl: not a PyTorch checkpoint")
    if len(pkls) > 1:
        raise CheckpointError(f"a zip archive with several data.pkl ({', '.join(pkls)})")
    prefix = pkls[0][: -len("data.pkl")]
    names = set(zf.namelist())
    big_endian = False
    if prefix + "byteorder" in names:
        order = zf.read(prefix + "byteorder").decode("ascii", "replace").strip()
        if order not in ("little", "big"):
            raise CheckpointError(f"unknown byte order record '{order}'")
        big_endian = order == "big"
    storages, locations = {}, set()

    def load_storage(pid):
        stype, key, location, numel = _storage_pid(pid, legacy=False)
        locations.add(location)
        if key in storages:
            return storages[key]
        entry = f"{prefix}data/{key}"
        if entry not in names:
            raise CheckpointError(f"storage '{key}' is referenced but {entry} is not in the archive")
        data = zf.read(entry)
        if len(data) < numel * stype.dtype.itemsize:
            raise CheckpointError(
                f"{entry} holds {len(data)} bytes, fewer than {numel} elements of {stype!r}")
        s = Storage(key, stype, numel)
        s.data = data
        storages[key] = s
        return s

    with zf.open(pkls[0]) as f:
        obj = _unpickle(f, load_storage)
    fmt = f"zip checkpoint (top folder '{prefix.rstrip('/')}')"
    return obj, big_endian, fmt, locations


def _read_legacy(path, f):
    head = f.read(2)
    f.seek(0)
    if len(head) < 2 or head[0] != 0x80:
        raise CheckpointError("neither a zip archive nor a pickle: not a PyTorch checkpoint")

    def no_storage(pid):
        raise CheckpointError("unexpected persistent id before the checkpoint's data")

    magic = _unpickle(f, no_storage)
    if magic != LEGACY_MAGIC:
        raise CheckpointError(
            f"a pickle of {_describe(magic)}, not a torch.save checkpoint (no magic number)")
    protocol = _unpickle(f, no_storage)
    if protocol != LEGACY_PROTOCOL:
        raise CheckpointError(f"unsupported legacy protocol version {protocol!r}")
    sys_info = _unpickle(f, no_storage)
    if not isinstance(sys_info, dict):
        raise CheckpointError("malformed legacy header (system info is not a dict)")
    big_endian = not sys_info.get("little_endian", True)
    storages, locations = {}, set()

    def load_storage(pid):
        stype, key, location, numel = _storage_pid(pid, legacy=True)
        locations.add(location)
        view = pid[5]
        if key not in storages:
            storages[key] = Storage(key, stype, numel)
        root = storages[key]
        if view is None:
            return root
        if not (isinstance(view, tuple) and len(view) == 3 and all(
                isinstance(v, int) for v in view[1:]) and view[1] >= 0
                and view[1] + view[2] <= root.numel):
            raise CheckpointError(f"malformed storage view {str(view)[:80]}")
        return Storage(view[0], stype, view[2], root=root, elem_offset=view[1])

    obj = _unpickle(f, load_storage)
    keys = _unpickle(f, no_storage)
    if not isinstance(keys, list):
        raise CheckpointError("malformed legacy checkpoint (no storage key list)")
    order = ">" if big_endian else "<"
    for key in keys:
        if key not in storages:
            raise CheckpointError(f"storage '{key}' is listed but never referenced")
        s = storages[key]
        size = f.read(8)
        if len(size) != 8:
            raise CheckpointError(f"the file ends before storage '{key}'")
        numel = int(np.frombuffer(size, dtype=order + "i8")[0])
        if numel != s.numel:
            raise CheckpointError(f"storage '{key}' holds {numel} elements, expected {s.numel}")
        nbytes = numel * s.stype.dtype.itemsize
        s.data = f.read(nbytes)
        if len(s.data) != nbytes:
            raise CheckpointError(f"the file ends inside storage '{key}'")
    return obj, big_endian, "legacy (non-zip) checkpoint", locations


def _describe(obj):
    if isinstance(obj, dict):
        keys = list(obj)[:6]
        return f"a {type(obj).__name__} with keys {keys}{' ...' if len(obj) > 6 else ''}"
    return f"a {type(obj).__name__}"


def read_checkpoint(path):
    """Reads a torch.save file. Returns (object, big_endian, format description, locations), where
    tensors are still `TensorRef`s."""
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as zf:
                return _read_zip(path, zf)
        with open(path, "rb") as f:
            return _read_legacy(path, f)
    except zipfile.BadZipFile as e:
        raise CheckpointError(f"a damaged zip archive ({e})") from None


# --------------------------------------------------------------------------------------------------
# From the unpickled object to checked float tensors.

def find_state_dict(obj):
    """The state_dict inside `obj` and where it was found ('' = top level)."""
    def is_sd(d):
        return isinstance(d, dict) and any(isinstance(v, TensorRef) for v in d.values())

    if is_sd(obj):
        return obj, ""
    if isinstance(obj, dict):
        for k in WRAPPER_KEYS:
            if is_sd(obj.get(k)):
                return obj[k], k
    raise CheckpointError(f"the checkpoint holds {_describe(obj)}, not a state_dict of tensors")


def load_state_dict(path):
    """Reads `path` and returns (OrderedDict name -> numpy array with every tensor of the state_dict,
    names without `module.`; kinds name -> 'float'/'bfloat16'/'int'/'bool'; info dict)."""
    obj, big_endian, fmt, locations = read_checkpoint(path)
    sd, where = find_state_dict(obj)
    tensors, kinds = collections.OrderedDict(), {}
    stripped = 0
    for name, value in sd.items():
        if not isinstance(name, str):
            raise CheckpointError(f"a state_dict key is {_describe(name)}, not a string")
        if not isinstance(value, TensorRef):
            raise CheckpointError(f"state_dict entry '{name}' is {_describe(value)}, not a tensor")
        key = name
        if key.startswith("module."):
            key = key[len("module."):]
            stripped += 1
        if key in tensors:
            raise CheckpointError(f"tensor '{key}' appears twice (with and without 'module.')")
        try:
            tensors[key], kinds[key] = value.materialize(name, big_endian)
        except (MemoryError, ValueError) as e:
            raise CheckpointError(f"tensor '{name}' cannot be read ({type(e).__name__}: {e})") \
                from None
    info = {"format": fmt, "wrapper_key": where, "stripped_prefix": stripped,
            "locations": sorted(locations)}
    return tensors, kinds, info


def infer_architecture(shapes):
    """Input channels, widths, block counts and classes of a ResNet34_point + SemanticHead
    state_dict from its shapes (`shapes`: name -> shape tuple)."""
    def out_of(conv):
        s = shapes.get(conv + ".weight")
        if s is None:
            raise CheckpointError(f"missing tensor '{conv}.weight': not a FIDNet ResNet34_point "
                                  "+ SemanticHead checkpoint")
        if len(s) != 4:
            raise CheckpointError(f"tensor '{conv}.weight' has shape {list(s)}, expected 4-D")
        return s[0]

    out_of("backend.conv1")
    arch = {"in_channels": shapes["backend.conv1.weight"][1],
            "stem": [out_of(c) for c, _ in STEM], "widths": [], "blocks": []}
    for layer in range(1, 5):
        n = 0
        while f"backend.layer{layer}.{n}.conv1.weight" in shapes:
            n += 1
        if n == 0:
            raise CheckpointError(f"missing tensor 'backend.layer{layer}.0.conv1.weight'")
        arch["blocks"].append(n)
        arch["widths"].append(out_of(f"backend.layer{layer}.0.conv1"))
    arch["head"] = [out_of("semantic_head.conv_1"), out_of("semantic_head.conv_2")]
    arch["classes"] = out_of("semantic_head.semantic_output")
    return arch


def expected_shapes(arch):
    """name -> shape of every float tensor of the state_dict for `arch` (no num_batches_tracked),
    in module registration order (as `src/model/random.rs` `Topology::tensor_shapes`)."""
    out = collections.OrderedDict()

    def conv(name, o, i, k, bias):
        out[name + ".weight"] = (o, i, k, k)
        if bias:
            out[name + ".bias"] = (o,)

    def bn(name, c):
        for p in BN_PARAMS:
            out[f"{name}.{p}"] = (c,)

    c = arch["in_channels"]
    for (cname, bname), o in zip(STEM, arch["stem"]):
        conv(cname, o, c, 1, True)
        bn(bname, o)
        c = o
    for layer in range(4):
        w = arch["widths"][layer]
        for j in range(arch["blocks"][layer]):
            p = f"backend.layer{layer + 1}.{j}"
            stride = 2 if layer > 0 and j == 0 else 1
            conv(p + ".conv1", w, c, 3, False)
            bn(p + ".bn1", w)
            conv(p + ".conv2", w, w, 3, False)
            bn(p + ".bn2", w)
            if stride != 1 or c != w:
                conv(p + ".downsample.0", w, c, 1, False)
                bn(p + ".downsample.1", w)
            c = w
    fid = arch["stem"][3] + sum(arch["widths"])
    conv("semantic_head.conv_1", arch["head"][0], fid, 1, True)
    bn("semantic_head.bn1", arch["head"][0])
    conv("semantic_head.conv_2", arch["head"][1], arch["head"][0], 1, True)
    bn("semantic_head.bn2", arch["head"][1])
    conv("semantic_head.semantic_output", arch["classes"], arch["head"][1], 1, True)
    return out


def check_and_select(tensors, kinds):
    """Drops `num_batches_tracked`, checks the rest against the architecture the shapes describe,
    and returns (OrderedDict of float arrays, arch, dropped count)."""
    floats = collections.OrderedDict()
    dropped = 0
    for name, arr in tensors.items():
        if name.endswith("num_batches_tracked"):
            dropped += 1
            continue
        if kinds[name] not in ("float", "bfloat16"):
            raise CheckpointError(f"tensor '{name}' has dtype {arr.dtype} ({kinds[name]}); FIDNet "
                                  "weights are floating point")
        floats[name] = arr
    arch = infer_architecture({k: tuple(v.shape) for k, v in floats.items()})
    want = expected_shapes(arch)
    problems = [f"missing tensor '{k}' (shape {list(s)})" for k, s in want.items() if k not in floats]
    problems += [f"unexpected tensor '{k}' (shape {list(v.shape)})" for k, v in floats.items()
                 if k not in want]
    problems += [f"tensor '{k}' has shape {list(v.shape)}, expected {list(want[k])}"
                 for k, v in floats.items() if k in want and tuple(v.shape) != want[k]]
    if problems:
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        raise CheckpointError("does not match ResNet34_point + SemanticHead: "
                              + "; ".join(problems[:5]) + more)
    return floats, arch, dropped


def to_float(arr, kind):
    """float32 values of a float or bfloat16 (uint16 bit pattern) array."""
    if kind == "bfloat16":
        return (arr.astype(np.uint32) << 16).view(np.float32)
    return arr.astype(np.float32)


# --------------------------------------------------------------------------------------------------
# safetensors output (the format is an 8-byte header length, a JSON header, then the raw data).

def encode_safetensors(tensors, metadata=None):
    """Bytes of a safetensors file holding `tensors` (name -> little-endian f32/f16 array), laid
    out in the given order."""
    header, offset, blobs = {}, 0, []
    if metadata:
        header["__metadata__"] = {str(k): str(v) for k, v in metadata.items()}
    for name, arr in tensors.items():
        dt = {np.dtype("<f4"): "F32", np.dtype("<f2"): "F16"}[arr.dtype]
        raw = np.ascontiguousarray(arr).tobytes()
        header[name] = {"dtype": dt, "shape": list(arr.shape),
                        "data_offsets": [offset, offset + len(raw)]}
        offset += len(raw)
        blobs.append(raw)
    text = json.dumps(header, separators=(",", ":")).encode("utf-8")
    text += b" " * ((8 - (len(text) + 8) % 8) % 8)  # data starts 8-byte aligned
    return len(text).to_bytes(8, "little") + text + b"".join(blobs)


def write_atomic(path, data):
    """Writes `data` to `path` through a temporary sibling file and a rename."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp",
                               dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def convert(src, dst, dtype="f32"):
    """Converts checkpoint `src` to safetensors `dst` (dtype 'f32' or 'f16'); returns a report dict.
    Raises CheckpointError (file left untouched) when `src` is not a FIDNet checkpoint."""
    if dtype not in ("f32", "f16"):
        raise ValueError(f"dtype must be f32 or f16, not {dtype}")
    if os.path.exists(dst) and os.path.exists(src) and os.path.samefile(src, dst):
        raise CheckpointError("the output would overwrite the checkpoint")
    tensors, kinds, info = load_state_dict(src)
    floats, arch, dropped = check_and_select(tensors, kinds)
    out = collections.OrderedDict()
    params = 0
    for name, arr in floats.items():
        v = to_float(arr, kinds[name])
        if not np.all(np.isfinite(v)):
            raise CheckpointError(f"tensor '{name}' has non-finite values")
        if dtype == "f16":
            h = v.astype("<f2")
            if not np.all(np.isfinite(h)):
                raise CheckpointError(f"tensor '{name}' overflows float16 (max |v| = "
                                      f"{np.abs(v).max():.6g}); use --dtype f32")
            v = h
        out[name] = v
        if not name.endswith(("running_mean", "running_var")):
            params += v.size
    meta = {"format": "pt", "source": os.path.basename(src),
            "converted_by": "fidnet weights_tools/convert.py"}
    data = encode_safetensors(out, meta)
    write_atomic(dst, data)
    src_dtypes = sorted({str(tensors[n].dtype) if kinds[n] != "bfloat16" else "bfloat16"
                         for n in floats})
    return {"tensors": len(out), "parameters": params, "dropped": dropped, "arch": arch,
            "dtype": dtype.upper(), "bytes": len(data), "source_dtypes": src_dtypes, **info}


def describe_report(src, dst, r):
    a = r["arch"]
    where = f"under '{r['wrapper_key']}'" if r["wrapper_key"] else "at the top level"
    lines = [
        f"read {src}: {r['format']}, state_dict {where}, storages on "
        f"{', '.join(r['locations']) or 'none'}, source dtypes {', '.join(r['source_dtypes'])}",
    ]
    if r["stripped_prefix"]:
        lines.append(f"stripped the 'module.' prefix from {r['stripped_prefix']} keys")
    lines += [
        f"dropped {r['dropped']} num_batches_tracked entries (int64 counters, unused at inference)",
        f"architecture: ResNet34_point + SemanticHead, {a['in_channels']} input channels, stem "
        f"{a['stem']}, layer widths {a['widths']}, blocks {a['blocks']}, head {a['head']}, "
        f"{a['classes']} classes",
        f"wrote {dst}: {r['tensors']} tensors ({r['dtype']}), {r['parameters']:,} parameters "
        f"(excluding running statistics), {r['bytes']:,} bytes",
    ]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", help="torch.save file (e.g. the released '25')")
    ap.add_argument("out", help="output .safetensors path")
    ap.add_argument("--dtype", choices=("f32", "f16"), default="f32",
                    help="stored precision (default f32)")
    args = ap.parse_args(argv)
    try:
        if not os.path.isfile(args.checkpoint):
            raise CheckpointError("no such file")
        report = convert(args.checkpoint, args.out, args.dtype)
    except CheckpointError as e:
        print(f"convert.py: error: {args.checkpoint}: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"convert.py: error: {e}", file=sys.stderr)
        return 1
    print(describe_report(args.checkpoint, args.out, report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
