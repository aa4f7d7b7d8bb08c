"""learning/torch_format.py against torch itself: the weights artifact written without torch is the file
``torch.save`` writes of the same state_dict, as far as ``torch.load`` can tell (tensors bit for bit, their
order, dtype, strides and the state_dict's ``_metadata``), and its ``data.pkl`` is torch's byte for byte."""

from __future__ import annotations

import io
import subprocess
import sys
import zipfile
from collections import OrderedDict
from pathlib import Path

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


def test_writing_weights_imports_no_torch():
    code = (
        "import sys, numpy as np\n"
        "from motionlearn.core.spec import MlpNetworkSpec\n"
        "from motionlearn.learning.nn.state import NetworkState\n"
        "from motionlearn.learning.training import weights_bytes\n"
        "weights_bytes(NetworkState.init(np.random.default_rng(0), 3, MlpNetworkSpec()))\n"
        "print('torch' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "False", done.stderr
