"""A training run's checkpoint: an in-memory ``.npz`` of float arrays and one JSON header (no pickle), whose
header names its format; one reader per format says what a checkpoint of that format means.

- ``motionlearn.training/2`` (written since issue 26): the header holds the resolved config itself
  (``model_dump(mode="json")``) and the loop (``seeded``). A run resumes only under an equal config: the stored
  one is validated by today's ``RunConfig``, so a field added later takes its default (a new field's default
  is its earlier behaviour, the project's rule) and nothing lists the fields added since. One written before the
  network group became a union of learners holds every learner's fields: ``spec.legacy_network`` reads it.
- ``motionlearn.training/1``: the header holds ``config_digest(cfg, seeded)`` (``motionlearn.core.digest``, whose
  rule is frozen at this format's fields); a checkpoint from before noisy sensors (random poses) has no
  ``sensors`` (``poses``) stream, since its run never draws from it, and one from before them no ``set_seen``
  (the targets as perceived: the exact ones).

``read`` gives every format's checkpoint in the layout ``TrainingProcess.from_bytes`` rebuilds the run from.
"""

from __future__ import annotations

import io
import json
from typing import Any, Callable

import numpy as np
from pydantic import ValidationError

from motionlearn.core.digest import config_digest
from motionlearn.core.spec import RunConfig, legacy_network

__all__ = ["FORMAT", "READERS", "encode", "read"]

FORMAT = "motionlearn.training/2"
DIFFERENT = "the checkpoint was written by a run of a different config or loop"


def encode(header: dict[str, Any], arrays: dict[str, Any], cfg: RunConfig) -> bytes:
    """The checkpoint of the current format: ``header`` with the format and ``cfg``, and the arrays."""
    header = {"format": FORMAT, "config": cfg.model_dump(mode="json"), **header}
    arrays = {**arrays, "header": np.frombuffer(json.dumps(header, allow_nan=False).encode(), dtype=np.uint8)}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _read_v2(header: dict[str, Any], arrays: dict[str, np.ndarray], cfg: RunConfig, seeded: bool) -> None:
    try:
        stored = RunConfig.model_validate({**header["config"], "network": legacy_network(header["config"]["network"])})
    except ValidationError as exc:
        raise ValueError(f"the checkpoint's config is not one this version reads: {exc.errors()[0]['msg']}") from None
    if stored != cfg or bool(header["seeded"]) != bool(seeded):
        raise ValueError(DIFFERENT)


def _read_v1(header: dict[str, Any], arrays: dict[str, np.ndarray], cfg: RunConfig, seeded: bool) -> None:
    if header["digest"] != config_digest(cfg, seeded):
        raise ValueError(DIFFERENT)
    arrays.setdefault("set_seen", arrays["set_xy"])
    fresh = np.random.Generator(np.random.PCG64(0)).bit_generator.state
    for name in ("sensors", "poses"):  # its run never draws from a stream it has not
        header["streams"].setdefault(name, fresh)


READERS: dict[str, Callable[[dict[str, Any], dict[str, np.ndarray], RunConfig, bool], None]] = {
    "motionlearn.training/1": _read_v1,
    FORMAT: _read_v2,
}
"""format -> its reader: checks the checkpoint is the run of ``cfg`` (raises ValueError) and fills in what the
format lacks, in place."""


def read(data: bytes, cfg: RunConfig, seeded: bool) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of a checkpoint of any format in ``READERS``, checked against ``cfg`` and ``seeded``."""
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arrays = {k: np.array(npz[k]) for k in npz.files}
    header = json.loads(arrays.pop("header").tobytes().decode())
    reader = READERS.get(header.get("format"))
    if reader is None:
        raise ValueError(f"not a training checkpoint (format {header.get('format')!r})")
    reader(header, arrays, cfg, seeded)
    return header, arrays
