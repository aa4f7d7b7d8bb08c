"""Checkpoints carry a format number and each format has its reader (issue 26, item 2).

- Format 2 (written today) holds the resolved config: a run resumes only under an equal config, and a field
  added after the checkpoint was written takes its default, with no list of later fields anywhere.
- Format 1 (``tests/data/checkpoint-559844e.npz``, written at commit 559844e) is read by its own reader:
  its digest, its missing streams (``tests/arm/test_sensors.py`` resumes it to the old code's numbers).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from motionlearn.core.seeding import run_seed_sequence
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import apply_overrides
from motionlearn.learning import checkpoints
from motionlearn.learning.training import TrainingProcess, run_training

SMALL = {
    "robot.joints": 2,
    "network.hidden": [4, 4],
    "network.max_iterations": 200,
    "training.size": 4,
    "training.test_targets": 5,
    "haea.generations": 6,
    "haea.population": 8,
    "haea.bits": 4,
}
OLD_CHECKPOINT = Path(__file__).parents[1] / "data" / "checkpoint-559844e.npz"


def config(**extra) -> RunConfig:
    return apply_overrides(RunConfig(), {**SMALL, **extra})


def rng() -> np.random.Generator:
    return np.random.default_rng(run_seed_sequence(3, 0))


def header_of(data: bytes) -> dict:
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return json.loads(npz["header"].tobytes().decode())


def rewritten(data: bytes, change) -> bytes:
    """The checkpoint with its header changed by ``change(header)`` (what another version would have written)."""
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arrays = {k: np.array(npz[k]) for k in npz.files}
    header = json.loads(arrays.pop("header").tobytes().decode())
    change(header)
    buf = io.BytesIO()
    np.savez(buf, **arrays, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8))
    return buf.getvalue()


def test_a_checkpoint_names_its_format_and_holds_the_config():
    cfg = config()
    saved: list[bytes] = []
    whole = run_training(cfg, rng(), save_checkpoint=saved.append)
    header = header_of(saved[1])
    assert header["format"] == "motionlearn.training/2" == checkpoints.FORMAT
    assert RunConfig.model_validate(header["config"]) == cfg and header["seeded"] is False
    resumed = run_training(cfg, None, checkpoint=saved[1])
    assert resumed.metrics == whole.metrics and resumed.records == whole.records
    assert resumed.artifacts["weights"] == whole.artifacts["weights"]
    with pytest.raises(ValueError, match="different config"):
        run_training(config(**{"haea.bits": 5}), None, checkpoint=saved[1])
    with pytest.raises(ValueError, match="different config"):
        run_training(cfg, None, seeded=True, checkpoint=saved[1])


def test_a_field_added_later_takes_its_default_with_no_list_of_later_fields():
    cfg = config()
    proc = TrainingProcess.start(cfg, rng())
    proc.step()
    # a version before network.output existed wrote no such field: today's default is its behaviour
    older = rewritten(proc.to_bytes(), lambda h: h["config"]["network"].pop("output"))
    assert TrainingProcess.from_bytes(cfg, older).counters.processed == 1
    with pytest.raises(ValueError, match="different config"):
        TrainingProcess.from_bytes(config(**{"network.output": "gaussian"}), older)
    # a field this version no longer has: not read as some other config
    newer = rewritten(proc.to_bytes(), lambda h: h["config"]["network"].update(unheard_of=1))
    with pytest.raises(ValueError, match="not one this version reads"):
        TrainingProcess.from_bytes(cfg, newer)


def test_each_format_has_its_reader_and_an_unknown_one_is_refused():
    assert set(checkpoints.READERS) == {"motionlearn.training/1", "motionlearn.training/2"}
    assert header_of(OLD_CHECKPOINT.read_bytes())["format"] == "motionlearn.training/1"
    old = apply_overrides(RunConfig(), {**SMALL, "network.structure": "dependent", "fitness.t_mmax": "joint-limit"})
    proc = TrainingProcess.from_bytes(old, OLD_CHECKPOINT.read_bytes(), seeded=True)  # format 1's reader
    assert proc.set_seen.tobytes() == proc.set_xy.tobytes()  # before noisy sensors: perceived = exact
    proc.step()
    assert header_of(proc.to_bytes())["format"] == checkpoints.FORMAT  # resumed, it writes today's format
    unknown = rewritten(OLD_CHECKPOINT.read_bytes(), lambda h: h.update(format="motionlearn.training/9"))
    with pytest.raises(ValueError, match=r"not a training checkpoint \(format 'motionlearn.training/9'\)"):
        TrainingProcess.from_bytes(old, unknown, seeded=True)
