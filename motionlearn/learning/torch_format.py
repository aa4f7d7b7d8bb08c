"""``torch.save`` of a state_dict of float arrays, written without importing torch.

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
"""

from __future__ import annotations

import io
import struct
import zipfile
from collections.abc import Sequence

import numpy as np

__all__ = ["state_dict_bytes", "arm_state_dict"]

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
