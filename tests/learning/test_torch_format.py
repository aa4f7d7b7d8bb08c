"""learning/torch_format.py against torch itself: the weights artifact written without torch is the file
``torch.save`` writes of the same state_dict, as far as ``torch.load`` can tell (tensors bit for bit, their
order, dtype, strides and the state_dict's ``_metadata``), and its ``data.pkl`` is torch's byte for byte."""

from __future__ import annotations

import io
import pickle
import subprocess
import sys
import zipfile
from collections import OrderedDict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from motionlearn.core.spec import MlpNetworkSpec, RunConfig
from motionlearn.learning import networks, torch_format
from motionlearn.learning.nn.state import NetworkState
from motionlearn.learning.training import load_weights, weights_bytes

ROOT = Path(__file__).resolve().parents[2]

SPECS = [
    (1, MlpNetworkSpec(hidden=(6, 6))),
    (2, MlpNetworkSpec(hidden=(3, 2))),
    (3, MlpNetworkSpec(hidden=(8, 8), structure="dependent")),
    (4, MlpNetworkSpec(hidden=(10, 10), structure="dependent", pose_inputs=True)),
    (2, MlpNetworkSpec(hidden=(4, 4), output="gaussian")),
]


def _records(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return {info.filename: archive.read(info.filename) for info in archive.infolist()}


def _torch_save(state_dict) -> bytes:
    buffer = io.BytesIO()
    torch.save(state_dict, buffer)
    return buffer.getvalue()


def _same(a, b) -> None:
    assert list(a) == list(b)
    for key in b:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape and a[key].stride() == b[key].stride()
        assert a[key].numpy().tobytes() == b[key].numpy().tobytes(), key
    assert a._metadata == b._metadata


@pytest.mark.parametrize("joints, spec", SPECS, ids=[f"{j}-{s.hidden}-{s.structure}" for j, s in SPECS])
def test_weights_are_torch_saves_state_dict(joints, spec):
    state = NetworkState.init(np.random.default_rng(joints), joints, spec)
    reference = networks.ArmNetworks.from_state(state).state_dict()
    ours, theirs = weights_bytes(state), _torch_save(reference)
    _same(torch.load(io.BytesIO(ours), weights_only=True, map_location="cpu"), reference)
    mine, torchs = _records(ours), _records(theirs)
    for name in ("archive/data.pkl", "archive/version", "archive/byteorder", "archive/.format_version"):
        assert mine[name] == torchs[name], name
    assert {n for n in mine} == {n for n in torchs} - {"archive/.data/serialization_id"}
    assert all(mine[n] == torchs[n] for n in torchs if n.startswith("archive/data/"))
    with zipfile.ZipFile(io.BytesIO(ours)) as archive:  # each record's data at a multiple of 64 bytes, as torch's
        for info in archive.infolist():
            assert (info.header_offset + 30 + len(info.filename) + len(info.extra)) % 64 == 0, info.filename
    # read without torch, from this module's file and from torch.save's: what torch.load reads
    for data in (ours, theirs):
        loaded = torch_format.load_state_dict(data)
        assert list(loaded) == list(reference) and loaded._metadata == reference._metadata
        for key, value in reference.items():
            assert loaded[key].dtype == value.numpy().dtype and loaded[key].tobytes() == value.numpy().tobytes(), key
        assert torch_format.hidden_of(loaded) == tuple(spec.hidden)
    # and back: the run's networks, exactly (the learner's load, as the figures and the arm window read them)
    start = {"training": {"start": "random"}} if spec.pose_inputs else {}
    cfg = RunConfig.model_validate({"robot": {"joints": joints}, "network": spec.model_dump(), **start})
    assert np.array_equal(load_weights(ours, cfg).params, state.params)


@pytest.mark.parametrize("tensors, modules", [(1203, 1050), (1, 1), (1001, 2), (2, 1001)])
def test_float32_and_pickles_batches(tensors, modules):
    """float32 storages, and pickle's batches of SETITEMS (1,000 items; a last batch of one is a SETITEM)."""
    rng = np.random.default_rng(5)
    reference = OrderedDict(
        (f"t{i}", torch.from_numpy(rng.normal(size=(i % 3 + 1, 2)).astype(np.float32))) for i in range(tensors)
    )
    reference._metadata = OrderedDict((f"m{i}", {"version": 1}) for i in range(modules))  # type: ignore[attr-defined]
    ours = torch_format.state_dict_bytes([(k, v.numpy()) for k, v in reference.items()], list(reference._metadata))
    assert _records(ours)["archive/data.pkl"] == _records(_torch_save(reference))["archive/data.pkl"]
    _same(torch.load(io.BytesIO(ours), weights_only=True), reference)


def test_a_dtype_torch_format_does_not_write_is_refused():
    with pytest.raises(ValueError, match="t: dtype int64"):
        torch_format.state_dict_bytes([("t", np.arange(3))], [""])


def test_the_reader_unpickles_nothing_but_float_tensors_and_loads_strictly():
    """As torch.load(weights_only=True): another global is refused by name, before it is called; another
    storage type too; and the networks of another architecture are an error naming the mismatch."""
    integers = io.BytesIO()
    torch.save(OrderedDict(x=torch.zeros(2, dtype=torch.int64)), integers)
    with pytest.raises(pickle.UnpicklingError, match="torch.LongStorage"):
        torch_format.load_state_dict(integers.getvalue())
    evil = io.BytesIO()
    with zipfile.ZipFile(evil, "w") as archive:  # data.pkl calling os.system("true")
        archive.writestr("archive/data.pkl", b"\x80\x02cos\nsystem\nq\x00X\x04\x00\x00\x00trueq\x01\x85q\x02Rq\x03.")
    with pytest.raises(pickle.UnpicklingError, match="os.system"):
        torch_format.load_state_dict(evil.getvalue())
    # a tensor of 3 at stride 2 over a storage of 4 (elements 0, 2, 4: torch itself refuses to make one)
    p = torch_format._Pickler()
    p.empty_ordered_dict()
    p.out += b"("
    p.text("x")
    p.tensor("0", SimpleNamespace(dtype=np.dtype(np.float64), size=4, shape=(3,), strides=(16,), itemsize=8))
    p.out += b"u."
    past = _zip_of({"archive/data.pkl": bytes(p.out), "archive/data/0": bytes(32)})
    with pytest.raises(pickle.UnpicklingError, match=r"size \[3\], stride \[2\] past its storage's end"):
        torch_format.load_state_dict(past)
    with pytest.raises(ValueError, match="no <folder>/data.pkl"):
        torch_format.load_state_dict(_zip_of({"x/y": b""}))
    spec = MlpNetworkSpec(hidden=(6, 6))
    loaded = torch_format.load_state_dict(weights_bytes(NetworkState.init(np.random.default_rng(0), 2, spec)))
    with pytest.raises(RuntimeError, match=r"size mismatch \['nets.0.hidden1.bias: \(6,\) for \(5,\)"):
        torch_format.arm_state(loaded, 2, MlpNetworkSpec(hidden=(5, 6)))
    with pytest.raises(RuntimeError, match=r"unexpected \['nets.1.hidden1.bias'"):
        torch_format.arm_state(loaded, 1, spec)


def _zip_of(records: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in records.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def test_writing_and_reading_weights_imports_no_torch():
    code = (
        "import sys, numpy as np\n"
        "from motionlearn.core.spec import MlpNetworkSpec\n"
        "from motionlearn.learning.nn.state import NetworkState\n"
        "from motionlearn.learning.training import weights_bytes\n"
        "from motionlearn.core.spec import RunConfig\n"
        "from motionlearn.learning.training import load_weights\n"
        "data = weights_bytes(NetworkState.init(np.random.default_rng(0), 3, MlpNetworkSpec()))\n"
        "load_weights(data, RunConfig.model_validate({'robot': {'joints': 3}}))\n"
        "print('torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "False", done.stderr


def test_grown_networks_load_with_their_own_sizes():
    """training.grow: the weights of networks grown past network.hidden load with the sizes they hold (the
    growth rule reads them from the same loaded file), and only then."""
    spec = MlpNetworkSpec(hidden=(2, 2))
    state = (
        NetworkState.init(np.random.default_rng(1), 2, spec)
        .grown(np.random.default_rng(2), 0.1)
        .grown(np.random.default_rng(3), 0.1)
    )
    data = weights_bytes(state)
    grown = RunConfig.model_validate(
        {"robot": {"joints": 2}, "network": {"hidden": [2, 2]}, "training": {"grow": "failures"}}
    )
    back = load_weights(data, grown)
    assert back.hidden == state.hidden == (4, 4) and back.params.tobytes() == state.params.tobytes()
    fixed = RunConfig.model_validate({"robot": {"joints": 2}, "network": {"hidden": [2, 2]}})
    with pytest.raises(RuntimeError, match="size mismatch"):
        load_weights(data, fixed)
