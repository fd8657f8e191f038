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
nothing in the file can run code. The stream is checked opcode by opcode before it is unpickled (by
Python's pure-Python unpickler, with the opcodes that could amplify memory or time guarded), within
the limits below. The output is written atomically (temporary file, then rename).

Limits (a hostile file is refused, by name, before it can make this tool allocate more; the released
model has 6,054,612 parameters, about 24 MB in f32, far inside them):
  - tensor data: the storages read from the file and the tensors materialised from them each add up
    to at most 512 MiB, and the tensors to at most 128 Mi elements (512 MiB of f32 output); every
    tensor's size, stride and offset must lie within its storage (strides >= 0, at most 32 dims);
  - zip archives: at most 100,000 entries; a member's declared inflated size is checked before it
    is read, it is read in chunks that stop at the limit, and only stored or deflated members are
    read (a pickle member: at most 64 MiB);
  - pickles (data.pkl, or each pickle of a legacy file): at most 64 MiB and 500,000 opcodes, every
    length prefix within the stream, memo indices no larger than the opcode count, and at most
    128 MiB of objects built by all of a checkpoint's pickles (each opcode counted as 256 bytes
    plus its payload, strings 4x, plus what the allowed calls and BUILD copy); dict keys and set elements must be str, bytes, bool, None,
    ints below 2**31 or tuples of those (so that colliding hashes cannot make loading quadratic);
  - legacy files: each storage's byte count is checked against the bytes left in the file.

Exit status: 0 written, 1 refused (the message names the file), 2 bad command line.
"""
import _compat_pickle
import argparse
import collections
import io
import json
import math
import os
import pickle
import pickletools
import reprlib
import struct
import sys
import tempfile
import zipfile
import zlib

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

# Limits on what a checkpoint may make this tool allocate (see the module docstring). The released
# model: 6,054,612 parameters (24 MB of f32), a data.pkl of about 35 KB and 9,000 opcodes.
MIB = 1 << 20
MAX_DATA_BYTES = 512 * MIB          # storages read, and tensors materialised, each in total
MAX_TENSOR_ELEMENTS = MAX_DATA_BYTES // 4  # 128 Mi elements: 512 MiB of f32 output
MAX_DIMS = 32
MAX_ZIP_ENTRIES = 100_000
MAX_SMALL_MEMBER = 4096             # a zip's `byteorder` record
MAX_PICKLE_BYTES = 64 * MIB         # data.pkl, or one pickle of a legacy file
MAX_PICKLE_OPS = 500_000
MAX_PICKLE_MEMORY = 128 * MIB       # estimated size of the objects one checkpoint's pickles build
OP_COST = 256                       # bytes counted per opcode (an empty set is 216)
READ_CHUNK = MIB


class CheckpointError(Exception):
    """The file is not a checkpoint this tool converts; the message says why."""


def _limit(nbytes):
    return f"{nbytes // MIB:,} MiB" if nbytes % MIB == 0 else f"{nbytes:,} bytes"


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlevel = 3


def _short(obj):
    """A short repr of an untrusted object (bounded whatever its size or depth)."""
    try:
        return _REPR.repr(obj)
    except Exception:  # e.g. a huge int's repr
        return f"<{type(obj).__name__}>"


def _name(s):
    """An untrusted string (a tensor or storage name) cut for a message."""
    return s if len(s) <= 120 else s[:120] + f"... ({len(s):,} characters)"


# --------------------------------------------------------------------------------------------------
# Stand-ins for the torch objects a state_dict pickle refers to.

class _Sealed:
    """A stand-in object that a pickle's BUILD opcode must not modify."""

    def __setstate__(self, state):
        raise CheckpointError(f"the pickle tries to set the state of a {type(self).__name__}")


class StorageType(_Sealed):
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


class Storage(_Sealed):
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


class TensorRef(_Sealed):
    """A tensor as the pickle describes it (storage, offset, size, stride); `materialize` copies
    it out once the storages are read."""

    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride

    def check(self, name):
        """Validates size, stride and offset against the storage; returns the element count."""
        s = self.storage
        ok = (isinstance(s, Storage) and type(self.offset) is int and 0 <= self.offset < 2**62
              and isinstance(self.size, tuple) and isinstance(self.stride, tuple)
              and len(self.size) == len(self.stride)
              and all(type(v) is int and 0 <= v < 2**62 for v in self.size + self.stride))
        if not ok:
            raise CheckpointError(f"tensor '{_name(name)}' has a malformed size/stride/offset")
        if len(self.size) > MAX_DIMS:
            raise CheckpointError(f"tensor '{_name(name)}' has {len(self.size)} dimensions, more "
                                  f"than {MAX_DIMS}")
        count = math.prod(self.size)
        if count > MAX_TENSOR_ELEMENTS:
            raise CheckpointError(
                f"tensor '{_name(name)}' (size {list(self.size)}, stride {list(self.stride)}) has "
                f"{count:,} elements, more than the limit of {MAX_TENSOR_ELEMENTS:,}")
        if count == 0:
            return 0
        last = self.offset + sum((n - 1) * st for n, st in zip(self.size, self.stride))
        if last >= s.numel:
            raise CheckpointError(
                f"tensor '{_name(name)}' (size {list(self.size)}, stride {list(self.stride)}, "
                f"offset {self.offset}) reaches past the end of its storage of {s.numel} elements")
        return count

    def materialize(self, name, big_endian):
        count = self.check(name)
        s = self.storage
        if count == 0:
            return np.zeros(self.size, dtype=s.stype.dtype), s.stype.kind
        flat = s.array(big_endian)
        item = flat.dtype.itemsize
        view = np.lib.stride_tricks.as_strided(
            flat[self.offset:], shape=self.size, strides=[st * item for st in self.stride],
            writeable=False)
        # np.array copies the strided view into a fresh little-endian C-order array.
        return np.array(view, dtype=s.stype.dtype.newbyteorder("<")), s.stype.kind


class _TorchClass(_Sealed):
    """Stands for `torch.Tensor` / `torch.nn.Parameter` when they appear as plain arguments."""

    def __init__(self, name):
        self.name = name


def _sequence(v, what):
    if not isinstance(v, (tuple, list)):
        raise CheckpointError(f"a tensor's {what} is {_describe(v)}, not a tuple")
    if len(v) > MAX_DIMS:
        raise CheckpointError(f"a tensor's {what} has {len(v):,} entries, more than {MAX_DIMS}")
    return tuple(v)


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False,
                       backward_hooks=None, metadata=None):
    return TensorRef(storage, storage_offset, _sequence(size, "size"), _sequence(stride, "stride"))


def _rebuild_tensor(storage, storage_offset, size, stride):
    return TensorRef(storage, storage_offset, _sequence(size, "size"), _sequence(stride, "stride"))


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None, state=None):
    return data


_REBUILDERS = (_rebuild_tensor_v2, _rebuild_tensor, _rebuild_parameter)


def _rebuild_from_type_v2(func, new_type, args, state):
    if func not in _REBUILDERS or not isinstance(args, tuple):
        raise CheckpointError("a tensor subclass is rebuilt with an unexpected function")
    return func(*args)


_NP_KINDS = "biufc"


def _np_dtype(spec, align=False, copy=False):
    if not isinstance(spec, str) or len(spec) > 8:
        raise CheckpointError("a numpy dtype in the checkpoint is not a plain type name")
    dt = np.dtype(spec)
    if dt.kind not in _NP_KINDS or dt.fields is not None or dt.subdtype is not None:
        raise CheckpointError(f"the checkpoint holds a numpy dtype of kind '{dt.kind}'")
    return dt


def _np_scalar(dtype, data=None):
    if (not isinstance(dtype, np.dtype) or dtype.kind not in _NP_KINDS or dtype.fields is not None
            or dtype.itemsize > 16 or not isinstance(data, bytes)):
        raise CheckpointError("the checkpoint holds a numpy scalar of an unsupported kind")
    return np.frombuffer(data, dtype=dtype, count=1)[0]


def _torch_device(*args):
    if not (1 <= len(args) <= 2 and isinstance(args[0], str) and len(args[0]) <= 64
            and all(type(a) is int and 0 <= a < 2**31 for a in args[1:])):
        raise CheckpointError("a torch.device in the checkpoint has unexpected arguments")
    return ":".join(str(a) for a in args)


def _key_ok(k, depth=0):
    """Whether `k` may be a dict key or set element: types whose hashes a file cannot make collide
    in bulk (str and bytes hashes are randomised; small ints hash to themselves)."""
    t = type(k)
    if t is str or t is bytes or t is bool or k is None:
        return True
    if t is int:
        return -2**31 < k < 2**31
    if t is tuple:
        return depth < 4 and len(k) <= 64 and all(_key_ok(x, depth + 1) for x in k)
    return False


def _check_keys(keys):
    for k in keys:
        if not _key_ok(k):
            raise CheckpointError(
                f"the pickle uses {_short(k)} ({type(k).__name__}) as a dict key or set element "
                "(only str, bytes, bool, None, ints below 2**31 and tuples of them are accepted)")


class RestrictedUnpickler(pickle._Unpickler):
    """Unpickles a state_dict checkpoint: only the globals in `SAFE_GLOBALS` and `torch.*Storage`
    resolve; storages come from `load_storage(pid)`.

    It is Python's own pure-Python unpickler with the opcodes that could amplify memory or time
    checked: calls and BUILD are charged to `budget` (a `_Budget`) for what they copy, dict keys
    and set elements are restricted (`_key_ok`), REDUCE/NEWOBJ need tuple arguments, APPEND(S) need
    a list and SETITEM(S) a dict. The stream itself was checked by `_scan_pickle` first."""

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, file, load_storage, budget=None):
        super().__init__(file, encoding="utf-8")
        self._load_storage = load_storage
        self.budget = budget if budget is not None else _Budget()

    # -- the allowed callables (what SAFE_GLOBALS names resolve to) --------------------------------

    def _charge(self, nbytes, what):
        self.budget.charge(nbytes, what)

    def _ordered_dict(self, *args):
        if args:
            raise CheckpointError("collections.OrderedDict is called with arguments")
        return collections.OrderedDict()

    def _set(self, items=()):
        return self._set_like(set, items)

    def _frozenset(self, items=()):
        return self._set_like(frozenset, items)

    def _set_like(self, cls, items):
        if not isinstance(items, (list, tuple)):
            raise CheckpointError(f"builtins.{cls.__name__} is called with {_describe(items)}")
        self._charge(64 * len(items), cls.__name__)
        _check_keys(items)
        return cls(items)

    def _bytearray(self, data=b"", encoding=None):
        # Protocol 2 pickles bytearray(str, 'latin-1'), protocol 3-4 bytearray(bytes). Never a size.
        if isinstance(data, (bytes, bytearray)) and encoding is None:
            self._charge(len(data), "bytearray")
            return bytearray(data)
        if isinstance(data, str) and encoding in ("latin-1", "latin1", "utf-8", "utf8"):
            self._charge(4 * len(data), "bytearray")
            return bytearray(data, encoding)
        raise CheckpointError(f"builtins.bytearray is called with {_describe(data)} (only bytes "
                              "or a str and its encoding are accepted)")

    def _complex(self, real=0.0, imag=0.0):
        if type(real) not in (int, float) or type(imag) not in (int, float):
            raise CheckpointError("builtins.complex is called with non-numbers")
        return complex(real, imag)

    def _slice(self, *args):
        if not 1 <= len(args) <= 3 or any(a is not None and type(a) is not int for a in args):
            raise CheckpointError("builtins.slice is called with unexpected arguments")
        return slice(*args)

    def _codecs_encode(self, text, encoding="utf-8"):
        # Protocol-2 pickles store bytes as _codecs.encode(str, 'latin1').
        if not isinstance(text, str) or encoding not in ("latin1", "latin-1", "utf-8", "utf8"):
            raise CheckpointError("the checkpoint encodes bytes in an unexpected way")
        self._charge(4 * len(text), "_codecs.encode")
        return text.encode(encoding)

    def _safe_globals(self):
        return {
            "collections.OrderedDict": self._ordered_dict,
            "builtins.set": self._set, "builtins.frozenset": self._frozenset,
            "builtins.bytearray": self._bytearray, "builtins.complex": self._complex,
            "builtins.slice": self._slice, "_codecs.encode": self._codecs_encode,
            **SAFE_GLOBALS,
        }

    def find_class(self, module, name):
        # Protocol-2 pickles name Python 2 modules (`__builtin__.set`); map them as pickle does.
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        full = f"{module}.{name}"
        safe = self._safe_globals()
        if full in safe:
            return safe[full]
        if module == "torch" and name in StorageType.TYPES:
            return StorageType(name)
        full = _name(full)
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
        self._charge(OP_COST, "storages")
        return self._load_storage(pid)

    # -- opcodes ---------------------------------------------------------------------------------

    def _op_reduce(self):
        args = self.stack.pop()
        if not isinstance(args, tuple):
            raise CheckpointError("REDUCE with arguments that are not a tuple")
        func = self.stack[-1]
        self.stack[-1] = func(*args)

    def _op_newobj(self):
        args = self.stack.pop()
        cls = self.stack.pop()
        if not isinstance(args, tuple):
            raise CheckpointError("NEWOBJ with arguments that are not a tuple")
        if not isinstance(cls, type):
            raise CheckpointError(f"NEWOBJ of {_short(cls)}, not a class")
        self.append(cls.__new__(cls, *args))

    def _op_newobj_ex(self):
        raise CheckpointError("the pickle uses NEWOBJ_EX (not in a state_dict checkpoint)")

    def _op_build(self):
        stack = self.stack
        state = stack.pop()
        inst = stack[-1]
        if isinstance(inst, np.dtype):
            # A plain dtype's state: (version, byte order, None, None, None, -1, -1, flags).
            if not (isinstance(state, tuple) and len(state) in (8, 9)
                    and all(v is None for v in state[2:5])):
                raise CheckpointError("a numpy dtype with an unexpected state")
            if state[1] in ("<", ">"):
                stack[-1] = inst.newbyteorder(state[1])  # a copy: the cached dtype stays as it is
            return
        if not isinstance(inst, dict):
            raise CheckpointError(f"the pickle sets the state of {_describe(inst)}")
        slotstate = None
        if isinstance(state, tuple) and len(state) == 2:
            state, slotstate = state
        for part in (state, slotstate):
            if part is None:
                continue
            if not isinstance(part, dict):
                raise CheckpointError(f"the state of a dict is {_describe(part)}")
            self._charge(128 * len(part), "BUILD")
        if state:
            inst.__dict__.update({(sys.intern(k) if type(k) is str else k): v
                                  for k, v in state.items()})
        if slotstate:
            raise CheckpointError("the pickle sets slot attributes on a dict")

    def _op_setitem(self):
        stack = self.stack
        value = stack.pop()
        key = stack.pop()
        self._set_items(stack[-1], [key, value])

    def _op_setitems(self):
        items = self.pop_mark()
        self._set_items(self.stack[-1], items)

    def _set_items(self, d, items):
        if not isinstance(d, dict):
            raise CheckpointError(f"SETITEM on {_describe(d)}, not a dict")
        keys = items[0::2]
        _check_keys(keys)
        for i in range(0, len(items), 2):
            d[items[i]] = items[i + 1]

    def _op_dict(self):
        items = self.pop_mark()
        _check_keys(items[0::2])
        self.append({items[i]: items[i + 1] for i in range(0, len(items), 2)})

    def _op_additems(self):
        items = self.pop_mark()
        s = self.stack[-1]
        if not isinstance(s, set):
            raise CheckpointError(f"ADDITEMS on {_describe(s)}, not a set")
        _check_keys(items)
        s.update(items)

    def _op_frozenset(self):
        items = self.pop_mark()
        _check_keys(items)
        self.append(frozenset(items))

    def _op_append(self):
        value = self.stack.pop()
        lst = self.stack[-1]
        if type(lst) is not list:
            raise CheckpointError(f"APPEND on {_describe(lst)}, not a list")
        lst.append(value)

    def _op_appends(self):
        items = self.pop_mark()
        lst = self.stack[-1]
        if type(lst) is not list:
            raise CheckpointError(f"APPENDS on {_describe(lst)}, not a list")
        lst.extend(items)

    def _op_refused(self):
        raise CheckpointError("the pickle uses an opcode a state_dict checkpoint has no use for "
                              "(extension codes, out-of-band buffers)")

    for _code, _method in (
            (pickle.REDUCE, _op_reduce), (pickle.NEWOBJ, _op_newobj),
            (pickle.NEWOBJ_EX, _op_newobj_ex), (pickle.BUILD, _op_build),
            (pickle.SETITEM, _op_setitem), (pickle.SETITEMS, _op_setitems),
            (pickle.DICT, _op_dict), (pickle.ADDITEMS, _op_additems),
            (pickle.FROZENSET, _op_frozenset), (pickle.APPEND, _op_append),
            (pickle.APPENDS, _op_appends), (pickle.EXT1, _op_refused),
            (pickle.EXT2, _op_refused), (pickle.EXT4, _op_refused),
            (pickle.NEXT_BUFFER, _op_refused), (pickle.READONLY_BUFFER, _op_refused)):
        dispatch[_code[0]] = _method
    del _code, _method


SAFE_GLOBALS = {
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
}  # and, bound to the unpickler (they charge its budget): see RestrictedUnpickler._safe_globals


# --------------------------------------------------------------------------------------------------
# Checking a pickle stream before unpickling it.

class _Budget:
    """Bytes of objects the pickles of one checkpoint may still build."""

    def __init__(self, nbytes=MAX_PICKLE_MEMORY):
        self.left = nbytes

    def charge(self, nbytes, what):
        self.left -= nbytes
        if self.left < 0:
            raise CheckpointError(f"the pickle builds more than {_limit(MAX_PICKLE_MEMORY)} of "
                                  f"objects (the limit; reached by {what})")


class _Truncated(Exception):
    """The pickle goes on past the bytes scanned so far; args[0]: the offset it needs to reach."""


_OPCODES = {op.code.encode("latin-1")[0]: op for op in pickletools.opcodes}
_LENGTH_WIDTH = {pickletools.TAKEN_FROM_ARGUMENT1: (1, False),
                 pickletools.TAKEN_FROM_ARGUMENT4: (4, True),
                 pickletools.TAKEN_FROM_ARGUMENT4U: (4, False),
                 pickletools.TAKEN_FROM_ARGUMENT8U: (8, False)}
_TEXT_ARGS = {"unicodestring1", "unicodestring4", "unicodestring8", "unicodestringnl",
              "string1", "string4", "stringnl", "stringnl_noescape", "stringnl_noescape_pair"}
_PUTS = {"PUT", "BINPUT", "LONG_BINPUT"}


def _scan_pickle(buf, allowance):
    """Walks the opcodes of the pickle at the start of `buf` without building anything; returns
    (its length through STOP, estimated bytes of objects it builds). Raises `_Truncated` when `buf`
    ends first, and CheckpointError for an unknown opcode, more than MAX_PICKLE_OPS opcodes, a memo
    index beyond the opcode count, or an estimate over `allowance`."""
    n, pos, ops, cost = len(buf), 0, 0, 0
    while True:
        if pos >= n:
            raise _Truncated(pos + 1)
        op = _OPCODES.get(buf[pos])
        if op is None:
            raise CheckpointError(f"not a readable pickle (unknown opcode 0x{buf[pos]:02x} at "
                                  f"byte {pos:,})")
        pos += 1
        ops += 1
        if ops > MAX_PICKLE_OPS:
            raise CheckpointError(f"the pickle has more than {MAX_PICKLE_OPS:,} opcodes "
                                  "(the limit)")
        cost += OP_COST
        arg = op.arg
        if arg is not None:
            k = arg.n
            factor = 4 if arg.name in _TEXT_ARGS else 1
            if k >= 0:
                if pos + k > n:
                    raise _Truncated(pos + k)
                if op.name in _PUTS and int.from_bytes(buf[pos:pos + k], "little") > ops:
                    raise CheckpointError(
                        f"the pickle stores into memo index "
                        f"{int.from_bytes(buf[pos:pos + k], 'little'):,} after {ops:,} opcodes "
                        "(a memo larger than the opcode count is refused)")
                pos += k
            elif k == pickletools.UP_TO_NEWLINE:
                for _ in range(2 if arg.name == "stringnl_noescape_pair" else 1):
                    end = buf.find(b"\n", pos)
                    if end < 0:
                        raise _Truncated(n + 1)
                    line = buf[pos:end]
                    pos = end + 1
                    cost += factor * len(line)
                if op.name == "PUT" and not (line.isdigit() and len(line) <= 12
                                             and int(line) <= ops):
                    raise CheckpointError("the pickle stores into an unexpected memo index "
                                          "(a memo larger than the opcode count is refused)")
            else:
                width, signed = _LENGTH_WIDTH[k]
                if pos + width > n:
                    raise _Truncated(pos + width)
                length = int.from_bytes(buf[pos:pos + width], "little", signed=signed)
                pos += width
                if length < 0:
                    raise CheckpointError(f"not a readable pickle (negative length at byte "
                                          f"{pos:,})")
                if pos + length > n:
                    raise _Truncated(pos + length)
                pos += length
                cost += factor * length
        if cost > allowance:
            raise CheckpointError(
                f"the pickle builds more than {_limit(MAX_PICKLE_MEMORY)} of objects (the limit; "
                f"reached after {ops:,} opcodes)")
        if op.name == "STOP":
            return pos, cost


def _read_pickle(f, what, budget):
    """The bytes of the pickle at `f`'s position, checked by `_scan_pickle` (at most
    MAX_PICKLE_BYTES; its estimate charged to `budget`); leaves `f` just after it."""
    start = f.tell()
    f.seek(0, os.SEEK_END)
    available = f.tell() - start
    f.seek(start)
    cap = min(available, MAX_PICKLE_BYTES)
    buf = b""
    # In memory (a zip member): all at once, without copies. From a file: growing reads.
    want = cap if isinstance(f, io.BytesIO) else min(cap, 1 << 16)
    while True:
        buf += f.read(want - len(buf))
        try:
            end, cost = _scan_pickle(buf, budget.left)
            break
        except _Truncated as t:
            needed = t.args[0]
        if needed > available:
            raise CheckpointError(
                f"not a readable pickle ({what} is truncated: it needs {needed:,} bytes, the data "
                f"ends after {available:,})")
        if needed > MAX_PICKLE_BYTES:
            raise CheckpointError(f"{what} is larger than {_limit(MAX_PICKLE_BYTES)} (the limit)")
        want = min(cap, max(2 * len(buf), needed))
    budget.charge(cost, what)
    f.seek(start + end)
    return buf[:end]


def _unpickle(fileobj, load_storage, budget=None, what="the pickle"):
    """Checks then unpickles the pickle at `fileobj`'s position (left just after it)."""
    budget = budget if budget is not None else _Budget()
    data = _read_pickle(fileobj, what, budget)
    try:
        return RestrictedUnpickler(io.BytesIO(data), load_storage, budget).load()
    except CheckpointError:
        raise
    except RecursionError:
        raise CheckpointError("not a readable pickle (nested too deeply)") from None
    except Exception as e:  # a damaged or foreign pickle: any error the unpickler raises
        raise CheckpointError(
            f"not a readable pickle ({type(e).__name__}: {str(e)[:200]})") from None


def _storage_pid(pid, legacy):
    n = 6 if legacy else 5
    if not (isinstance(pid, tuple) and len(pid) == n and pid[0] in ("storage", b"storage")):
        raise CheckpointError(f"unexpected persistent id {_short(pid)} (not a torch storage)")
    _, stype, key, location, numel = pid[:5]
    if not isinstance(key, str) or len(key) > 256 or type(numel) is not int or numel < 0 \
            or not isinstance(location, str) or len(location) > 64:
        raise CheckpointError(f"malformed storage reference {_short(pid)}")
    if not isinstance(stype, StorageType):
        raise CheckpointError(f"storage '{key}' has an unsupported type {_short(stype)}")
    return stype, key, location, numel


# --------------------------------------------------------------------------------------------------
# Reading the two container formats.

def _zip_member(zf, name, limit):
    """The bytes of member `name`, refused before reading when its declared size is over `limit`
    and read in chunks that stop at `limit` whatever the deflate stream holds."""
    info = zf.getinfo(name)
    if info.flag_bits & 0x1:
        raise CheckpointError(f"{_name(name)} is encrypted")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise CheckpointError(f"{_name(name)} uses compression method {info.compress_type} (only "
                              "stored or deflated members are read)")
    if info.file_size > limit:
        raise CheckpointError(f"{_name(name)} inflates to {info.file_size:,} bytes, more than the "
                              f"limit of {_limit(limit)}")
    chunks, total = [], 0
    with zf.open(info) as f:
        while True:
            chunk = f.read(min(READ_CHUNK, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise CheckpointError(f"{_name(name)} inflates to more than {_limit(limit)} (the "
                                      "limit)")
    return b"".join(chunks)


def _check_zip_directory(f):
    """Refuses a zip whose central directory lists more than MAX_ZIP_ENTRIES entries, before
    zipfile builds an object for each."""
    end_rec = getattr(zipfile, "_EndRecData", None)
    if end_rec is None:
        return
    rec = end_rec(f)
    if rec is None:
        return
    entries = rec[zipfile._ECD_ENTRIES_TOTAL]
    if entries > MAX_ZIP_ENTRIES or rec[zipfile._ECD_SIZE] > 64 * MIB:
        raise CheckpointError(f"a zip archive of {entries:,} entries (more than the limit of "
                              f"{MAX_ZIP_ENTRIES:,})")


def _read_zip(path, zf):
    pkls = [n for n in zf.namelist() if n.count("/") == 1 and n.endswith("/data.pkl")]
    if not pkls:
        raise CheckpointError("a zip archive without a <folder>/data.pkl: not a PyTorch checkpoint")
    if len(pkls) > 1:
        raise CheckpointError(f"a zip archive with several data.pkl "
                              f"({_short(', '.join(pkls))})")
    prefix = pkls[0][: -len("data.pkl")]
    names = set(zf.namelist())
    big_endian = False
    if prefix + "byteorder" in names:
        order = _zip_member(zf, prefix + "byteorder", MAX_SMALL_MEMBER)
        order = order.decode("ascii", "replace").strip()
        if order not in ("little", "big"):
            raise CheckpointError(f"unknown byte order record '{order[:40]}'")
        big_endian = order == "big"
    storages, locations = {}, set()
    data_left = [MAX_DATA_BYTES]

    def load_storage(pid):
        stype, key, location, numel = _storage_pid(pid, legacy=False)
        locations.add(location)
        if key in storages:
            return storages[key]
        entry = f"{prefix}data/{key}"
        if entry not in names:
            raise CheckpointError(f"storage '{key}' is referenced but {entry} is not in the archive")
        need = numel * stype.dtype.itemsize
        size = zf.getinfo(entry).file_size
        if size < need:
            raise CheckpointError(
                f"{entry} holds {size:,} bytes, fewer than {numel:,} elements of {stype!r}")
        if size > data_left[0]:
            raise CheckpointError(
                f"{entry} inflates to {size:,} bytes: with the storages before it, more than the "
                f"limit of {_limit(MAX_DATA_BYTES)} of tensor data")
        data = _zip_member(zf, entry, data_left[0])
        data_left[0] -= len(data)
        if len(data) < need:
            raise CheckpointError(
                f"{entry} holds {len(data):,} bytes, fewer than {numel:,} elements of {stype!r}")
        s = Storage(key, stype, numel)
        s.data = data
        storages[key] = s
        return s

    data = _zip_member(zf, pkls[0], MAX_PICKLE_BYTES)
    obj = _unpickle(io.BytesIO(data), load_storage, what=pkls[0])
    fmt = f"zip checkpoint (top folder '{_name(prefix.rstrip('/'))}')"
    return obj, big_endian, fmt, locations


def _read_legacy(path, f):
    head = f.read(2)
    f.seek(0)
    if len(head) < 2 or head[0] != 0x80:
        raise CheckpointError("neither a zip archive nor a pickle: not a PyTorch checkpoint")
    f.seek(0, os.SEEK_END)
    file_size = f.tell()
    f.seek(0)
    budget = _Budget()

    def no_storage(pid):
        raise CheckpointError("unexpected persistent id before the checkpoint's data")

    magic = _unpickle(f, no_storage, budget)
    if magic != LEGACY_MAGIC:
        raise CheckpointError(
            f"a pickle of {_describe(magic)}, not a torch.save checkpoint (no magic number)")
    protocol = _unpickle(f, no_storage, budget)
    if protocol != LEGACY_PROTOCOL:
        raise CheckpointError(f"unsupported legacy protocol version {_short(protocol)}")
    sys_info = _unpickle(f, no_storage, budget)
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
        if not (isinstance(view, tuple) and len(view) == 3 and isinstance(view[0], str)
                and all(type(v) is int and v >= 0 for v in view[1:])
                and view[1] + view[2] <= root.numel):
            raise CheckpointError(f"malformed storage view {_short(view)}")
        return Storage(view[0], stype, view[2], root=root, elem_offset=view[1])

    obj = _unpickle(f, load_storage, budget)
    keys = _unpickle(f, no_storage, budget)
    if not isinstance(keys, list):
        raise CheckpointError("malformed legacy checkpoint (no storage key list)")
    order = ">" if big_endian else "<"
    data_left = MAX_DATA_BYTES
    for key in keys:
        if not isinstance(key, str) or key not in storages:
            raise CheckpointError(f"storage {_short(key)} is listed but never referenced")
        s = storages[key]
        size = f.read(8)
        if len(size) != 8:
            raise CheckpointError(f"the file ends before storage '{key}'")
        numel = int(np.frombuffer(size, dtype=order + "i8")[0])
        if numel != s.numel:
            raise CheckpointError(f"storage '{key}' holds {numel:,} elements, expected "
                                  f"{s.numel:,}")
        nbytes = numel * s.stype.dtype.itemsize
        remain = file_size - f.tell()
        if nbytes > remain:
            raise CheckpointError(f"storage '{key}' claims {numel:,} elements ({nbytes:,} bytes) "
                                  f"but only {remain:,} bytes remain in the file")
        if nbytes > data_left:
            raise CheckpointError(f"storage '{key}' has {nbytes:,} bytes: with the storages before "
                                  f"it, more than the limit of {_limit(MAX_DATA_BYTES)} of tensor "
                                  "data")
        data_left -= nbytes
        s.data = f.read(nbytes)
        if len(s.data) != nbytes:
            raise CheckpointError(f"the file ends inside storage '{key}'")
    return obj, big_endian, "legacy (non-zip) checkpoint", locations


def _describe(obj):
    if isinstance(obj, dict):
        keys = [_short(k) for k in list(obj)[:6]]
        return (f"a {type(obj).__name__} with keys [{', '.join(keys)}]"
                f"{' ...' if len(obj) > 6 else ''}")
    t = type(obj).__name__
    return f"{'an' if t[:1] in 'aeiou' else 'a'} {t}"


# What a damaged or hostile file can make the readers raise; turned into a refusal at the boundary.
INPUT_ERRORS = (MemoryError, OverflowError, ValueError, TypeError, KeyError, IndexError,
                AttributeError, EOFError, RecursionError, UnicodeError, struct.error, zlib.error,
                zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError,
                pickle.UnpicklingError)


def _refusal(e):
    if isinstance(e, MemoryError):
        return CheckpointError("cannot be read: out of memory")
    return CheckpointError(f"cannot be read ({type(e).__name__}: {str(e)[:200]})")


def read_checkpoint(path):
    """Reads a torch.save file. Returns (object, big_endian, format description, locations), where
    tensors are still `TensorRef`s."""
    try:
        if zipfile.is_zipfile(path):
            with open(path, "rb") as f:
                _check_zip_directory(f)
            with zipfile.ZipFile(path) as zf:
                if len(zf.infolist()) > MAX_ZIP_ENTRIES:
                    raise CheckpointError(f"a zip archive of {len(zf.infolist()):,} entries (more "
                                          f"than the limit of {MAX_ZIP_ENTRIES:,})")
                return _read_zip(path, zf)
        with open(path, "rb") as f:
            return _read_legacy(path, f)
    except zipfile.BadZipFile as e:
        raise CheckpointError(f"a damaged zip archive ({str(e)[:200]})") from None
    except INPUT_ERRORS as e:
        raise _refusal(e) from None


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
    refs = collections.OrderedDict()
    stripped = total = total_bytes = 0
    for name, value in sd.items():
        if not isinstance(name, str):
            raise CheckpointError(f"a state_dict key is {_describe(name)}, not a string")
        if not isinstance(value, TensorRef):
            raise CheckpointError(f"state_dict entry '{_name(name)}' is {_describe(value)}, not a "
                                  "tensor")
        key = name
        if key.startswith("module."):
            key = key[len("module."):]
            stripped += 1
        if key in refs:
            raise CheckpointError(f"tensor '{_name(key)}' appears twice (with and without "
                                  "'module.')")
        count = value.check(name)  # before anything is allocated
        total += count
        total_bytes += count * value.storage.stype.dtype.itemsize
        if total > MAX_TENSOR_ELEMENTS or total_bytes > MAX_DATA_BYTES:
            raise CheckpointError(
                f"the tensors hold more than the limit of {MAX_TENSOR_ELEMENTS:,} elements or "
                f"{_limit(MAX_DATA_BYTES)} (reached at tensor '{_name(name)}', {len(refs) + 1:,} "
                "tensors in)")
        refs[key] = (name, value)
    tensors, kinds = collections.OrderedDict(), {}
    for key, (name, value) in refs.items():
        try:
            tensors[key], kinds[key] = value.materialize(name, big_endian)
        except INPUT_ERRORS as e:
            raise CheckpointError(f"tensor '{_name(name)}' cannot be read ({type(e).__name__}: "
                                  f"{str(e)[:200]})") from None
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
    limits = __doc__[__doc__.index("Limits"):__doc__.index("Exit status")]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog=limits + "exit status: 0 written, 1 refused, 2 bad "
                                 "command line",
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
    except (MemoryError, RecursionError) as e:  # a last resort: no traceback for a hostile file
        print(f"convert.py: error: {args.checkpoint}: {_refusal(e)}", file=sys.stderr)
        return 1
    print(describe_report(args.checkpoint, args.out, report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
