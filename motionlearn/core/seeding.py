"""Where a run's random numbers come from: the experiment seed and the run index, nothing else."""

from __future__ import annotations

import zlib

import numpy as np


def run_seed_sequence(experiment_seed: int, run_index: int) -> np.random.SeedSequence:
    """A run's seed depends only on (experiment seed, run index): same result on any worker, after any retry.

    Cells of one experiment share it on purpose (common random numbers across cells).
    """
    return np.random.SeedSequence(entropy=experiment_seed, spawn_key=(0, run_index))


def shared_seed_sequence(experiment_seed: int, name: str) -> np.random.SeedSequence:
    """A stream shared by every run of an experiment (e.g. the protocol's fixed random targets)."""
    return np.random.SeedSequence(entropy=experiment_seed, spawn_key=(1, zlib.crc32(name.encode())))
