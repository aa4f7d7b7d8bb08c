"""``torch.save`` of a state_dict of float arrays, written and read without importing torch.

A run's ``weights`` artifact is the state_dict of its ``ArmNetworks`` as ``torch.save`` writes it (the
service's format "torch-state-dict", which users open with ``torch.load``). Building torch modules to write
it made every process that finishes a training run import torch (about 2.6 s of CPU: the import, and the
meta-device registrations ``skip_init`` loads), once per Ray worker and per pool process. This module writes
the same file from NumPy arrays:

- ``data.pkl``: the pickle ``torch.save`` writes (protocol 2: an ``OrderedDict`` of
  ``torch._utils._rebuild_tensor_v2`` reductions, each tensor's storage a persistent id
  ``('storage', torch.DoubleStorage | torch.FloatStorage, key, 'cpu', numel)``, and the state_dict's
  ``_metadata``), byte for byte (tests/learning/test_torch_format.py compares it with torch's);
- ``data/<key>``: each storage's bytes (little-endian, C order), and the records ``version`` (3),
  ``byteorder``, ``.format_version`` and ``.storage_alignment`` as torch writes them, in a stored
  (uncompressed) zip under one folder, each record's data at a multiple of 64 bytes.

The zip container's own bytes are not torch's (its writer is miniz's, with a serialization id of its
own), so a file written here has another sha256 than ``torch.save``'s of the same tensors;
``torch.load(..., weights_only=True)`` reads both to the same tensors, bit for bit (the tests).

``load_state_dict`` reads either back as NumPy arrays, unpickling nothing but what a state_dict of float
tensors holds (as ``weights_only``); ``arm_state`` makes a run's ``NetworkState`` of it, strictly (the learner's
``load``: the figures, the API's arm window and trajectories, and level2-learned's runs, which read their
networks back).
"""

from __future__ import annotations

import io
import pickle
import struct
import zipfile
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np

__all__ = ["state_dict_bytes", "arm_state_dict", "load_state_dict", "arm_state", "hidden_of"]

ALIGNMENT = 64
"""Where torch puts each record's data: a multiple of 64 bytes from the file's start."""
_STORAGE = {np.dtype(np.float64): "DoubleStorage", np.dtype(np.float32): "FloatStorage"}


class _Pickler:
    """The opcodes pickle's protocol 2 writes for torch's objects, with its memo: a shared object (a
    global, the literals torch reuses) is put once and got after; every other object is put when made."""

    def __init__(self) -> None:
        self.out = bytearray(b"\x80\x02")
        self.memo: dict[tuple[str, str], int] = {}
        self.count = 0

    def _put(self) -> None:
        i = self.count
        self.out += b"q" + bytes([i]) if i < 256 else b"r" + struct.pack("<I", i)
        self.count += 1

    def _shared(self, key: tuple[str, str], write) -> None:
        i = self.memo.get(key)
        if i is not None:
            self.out += b"h" + bytes([i]) if i < 256 else b"j" + struct.pack("<I", i)
            return
        write()
        self.memo[key] = self.count
        self._put()

    def glob(self, module: str, name: str) -> None:
        self._shared(("global", f"{module}\n{name}"), lambda: self.out.extend(f"c{module}\n{name}\n".encode()))

    def text(self, value: str, shared: bool = False) -> None:
        def write() -> None:
            data = value.encode("utf-8")
            self.out.extend(b"X" + struct.pack("<I", len(data)) + data)

        if shared:
            self._shared(("str", value), write)
        else:
            write()
            self._put()

    def integer(self, value: int) -> None:
        if 0 <= value <= 0xFF:
            self.out += b"K" + bytes([value])
        elif 0 <= value <= 0xFFFF:
            self.out += b"M" + struct.pack("<H", value)
        elif -(2**31) <= value < 2**31:
            self.out += b"J" + struct.pack("<i", value)
        else:
            raise ValueError(f"{value}: no tensor of this module has a size that large")

    def ints(self, values: Sequence[int]) -> None:
        """A tuple of ints, as pickle writes a tuple made at run time (put after it is made)."""
        if not values:
            self.out += b")"
            return
        if len(values) > 3:
            self.out += b"("
        for v in values:
            self.integer(int(v))
        self.out += {1: b"\x85", 2: b"\x86", 3: b"\x87"}.get(len(values), b"t")
        self._put()

    def empty_ordered_dict(self) -> None:
        self.glob("collections", "OrderedDict")
        self.out += b")R"
        self._put()

    def tensor(self, key: str, array: np.ndarray) -> None:
        """``_rebuild_tensor_v2((storage pid), 0, size, stride, False, OrderedDict())``; C-order strides."""
        self.glob("torch._utils", "_rebuild_tensor_v2")
        self.out += b"(("
        self.text("storage", shared=True)
        self.glob("torch", _STORAGE[array.dtype])
        self.text(key)
        self.text("cpu", shared=True)
        self.integer(array.size)
        self.out += b"t"
        self._put()
        self.out += b"Q"
        self.integer(0)
        self.ints(array.shape)
        self.ints([s // array.itemsize for s in array.strides])
        self.out += b"\x89"
        self.empty_ordered_dict()
        self.out += b"t"
        self._put()
        self.out += b"R"
        self._put()


def _setitems(p: _Pickler, items: Sequence, save) -> None:
    """pickle's ``_batch_setitems``: batches of 1,000 between MARK and SETITEMS, a batch of one by SETITEM."""
    for start in range(0, len(items), 1000):
        batch = items[start : start + 1000]
        if len(batch) == 1:
            save(batch[0])
            p.out += b"s"
            continue
        p.out += b"("
        for item in batch:
            save(item)
        p.out += b"u"


def _data_pkl(entries: Sequence[tuple[str, np.ndarray]], modules: Sequence[str]) -> bytes:
    p = _Pickler()
    p.empty_ordered_dict()

    def tensor(item: tuple[int, tuple[str, np.ndarray]]) -> None:
        n, (name, array) = item
        p.text(name)
        p.tensor(str(n), array)

    def module(name: str) -> None:
        p.text(name)
        p.out += b"}"
        p._put()
        p.text("version", shared=True)
        p.integer(1)
        p.out += b"s"

    _setitems(p, list(enumerate(entries)), tensor)
    p.out += b"}"  # the state_dict's __dict__: {"_metadata": OrderedDict(module -> {"version": 1})}
    p._put()
    p.text("_metadata")
    p.empty_ordered_dict()
    _setitems(p, list(modules), module)
    p.out += b"sb."
    return bytes(p.out)


def state_dict_bytes(entries: Sequence[tuple[str, np.ndarray]], modules: Sequence[str]) -> bytes:
    """The bytes ``torch.save`` would write for the state_dict holding ``entries`` ((name, array) in order,
    float64 or float32) whose modules (``state_dict()._metadata``'s keys, each at version 1) are ``modules``."""
    arrays = [(name, np.ascontiguousarray(a)) for name, a in entries]
    for name, a in arrays:
        if a.dtype not in _STORAGE:
            raise ValueError(f"{name}: dtype {a.dtype}; torch_format writes float64 and float32 tensors")
    records = [
        ("data.pkl", _data_pkl(arrays, modules)),
        (".format_version", b"1"),
        (".storage_alignment", str(ALIGNMENT).encode()),
        ("byteorder", b"little"),  # the storages are written little-endian on any machine
    ]
    records += [
        (f"data/{n}", a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()) for n, (_, a) in enumerate(arrays)
    ]
    records.append(("version", b"3\n"))
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for name, data in records:
            info = zipfile.ZipInfo(f"archive/{name}", date_time=(1980, 1, 1, 0, 0, 0))
            # the data at a multiple of ALIGNMENT: an extra field "FB" of padding, as torch's writer does
            header = 30 + len(info.filename.encode())
            pad = (-(buffer.tell() + header + 4)) % ALIGNMENT
            info.extra = b"FB" + struct.pack("<H", pad) + b"Z" * pad
            archive.writestr(info, data)
    return buffer.getvalue()


_LAYERS = (("hidden1", "weight"), ("hidden1", "bias"), ("hidden2", "weight"), ("hidden2", "bias"), ("output", "weight"),
           ("output", "bias"))  # fmt: skip


def arm_state_dict(state) -> tuple[list[tuple[str, np.ndarray]], list[str]]:
    """``ArmNetworks.from_state(state).state_dict()`` (float64) as (entries, modules), without torch: joint k's
    ``nets.{k}.hidden1.weight`` ... ``nets.{k}.output.bias`` (``NetworkState.layers``, shaped like torch's)."""
    entries: list[tuple[str, np.ndarray]] = []
    modules = ["", "nets"]
    for k in range(state.joints):
        modules += [f"nets.{k}", f"nets.{k}.hidden1", f"nets.{k}.hidden2", f"nets.{k}.output"]
        for (layer, kind), value in zip(_LAYERS, state.layers(k)):
            entries.append((f"nets.{k}.{layer}.{kind}", np.asarray(value, dtype=np.float64)))
    return entries, modules


# ------------------------------------------------------------------ reading


def _rebuild_tensor(storage, offset, size, stride, requires_grad=False, hooks=None, metadata=None) -> np.ndarray:
    """``torch._utils._rebuild_tensor_v2`` for a CPU storage read as a NumPy array: a copy, native byte order.
    Its size, stride and offset must lie within the storage (as_strided would read past it otherwise)."""
    size, stride = [int(n) for n in size], [int(n) for n in stride]
    last = int(offset) + sum((n - 1) * s for n, s in zip(size, stride)) if all(n > 0 for n in size) else int(offset)
    if len(size) != len(stride) or min(size + stride + [int(offset)], default=0) < 0 or last >= max(len(storage), 1):
        raise pickle.UnpicklingError(f"weights: a tensor of size {size}, stride {stride} past its storage's end")
    view = np.lib.stride_tricks.as_strided(
        storage[offset:], shape=tuple(size), strides=tuple(s * storage.itemsize for s in stride), writeable=False
    )
    return np.array(view, dtype=storage.dtype.newbyteorder("="))


_READABLE = {
    ("collections", "OrderedDict"): OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch", "DoubleStorage"): np.dtype(np.float64),
    ("torch", "FloatStorage"): np.dtype(np.float32),
}


def load_state_dict(data: bytes) -> OrderedDict:
    """``torch.load(data, weights_only=True)`` of a state_dict of float64/float32 CPU tensors (this module's
    files and ``torch.save``'s), as NumPy arrays, without torch. Like ``weights_only``, nothing but those
    objects is unpickled: any other global is an error naming it."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        names = set(archive.namelist())
        pkl = next((n for n in sorted(names) if n.endswith("/data.pkl") and n.count("/") == 1), None)
        if pkl is None:
            raise ValueError("weights: not a torch.save file (no <folder>/data.pkl record)")
        folder = pkl.rsplit("/", 1)[0]
        order = archive.read(f"{folder}/byteorder").decode() if f"{folder}/byteorder" in names else "little"
        mark = "<" if order == "little" else ">"

        class Reader(pickle.Unpickler):
            def find_class(self, module: str, name: str):
                found = _READABLE.get((module, name))
                if found is None:
                    raise pickle.UnpicklingError(
                        f"weights: {module}.{name} is not part of a state_dict of float tensors"
                    )
                return found

            def persistent_load(self, pid):
                if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"):
                    raise pickle.UnpicklingError(f"weights: a persistent id {pid!r:.80} that is no CPU storage")
                _, dtype, key, _location, numel = pid
                return np.frombuffer(archive.read(f"{folder}/data/{key}"), dtype=dtype.newbyteorder(mark), count=numel)

        loaded = Reader(io.BytesIO(archive.read(pkl))).load()
    if not isinstance(loaded, OrderedDict):
        raise ValueError(f"weights: a {type(loaded).__name__}, not a state_dict")
    return loaded


def hidden_of(loaded: OrderedDict) -> tuple[int, int] | None:
    """The hidden sizes (h1, h2) of a loaded ArmNetworks state_dict, None without a joint."""
    second = [v for k, v in loaded.items() if k.endswith("hidden2.weight")]
    return (int(second[0].shape[1]), int(second[0].shape[0])) if second else None


def arm_state(loaded: OrderedDict, joints: int, spec):
    """The ``NetworkState`` (float64, zero momentum) of ``joints`` networks of ``spec`` holding a loaded
    state_dict; strict, as ``ArmNetworks.load_state_dict``: another architecture is an error naming it."""
    from motionlearn.learning.nn.state import NetworkState  # start-up time: the nn package (numba) only to read

    state = NetworkState.zeros(joints, spec)
    want = {name: value.shape for name, value in arm_state_dict(state)[0]}
    have = {name: tuple(value.shape) for name, value in loaded.items()}
    if want != have:
        missing = sorted(set(want) - set(have))
        unexpected = sorted(set(have) - set(want))
        sizes = sorted(f"{k}: {have[k]} for {want[k]}" for k in set(want) & set(have) if want[k] != have[k])
        raise RuntimeError(
            "weights: not the networks of this run's config "
            f"(missing {missing[:3]}, unexpected {unexpected[:3]}, size mismatch {sizes[:3]})"
        )
    for k in range(joints):
        for (layer, kind), view in zip(_LAYERS, state.layers(k)):
            view[...] = loaded[f"nets.{k}.{layer}.{kind}"]
    return state
