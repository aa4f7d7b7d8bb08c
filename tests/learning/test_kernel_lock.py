"""Processes that start together on a cold numba cache compile each kernel once between them
(``kernels.drivers._FirstCallLocked``): the first to take the kernel's lock compiles and saves it, the
others load it from the cache. Counted by numba's own cache statistics, not timed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from motionlearn.core.spec import MlpNetworkSpec
from motionlearn.learning import nn

ROOT = Path(__file__).resolve().parents[2]

CHILD = """
import json, sys
import numpy as np
from motionlearn.core.spec import MlpNetworkSpec
from motionlearn.learning import nn
from motionlearn.learning.nn.kernels import drivers

spec = MlpNetworkSpec(hidden=(6, 6), max_iterations=3)
rng = np.random.default_rng(0)
jobs = []
for s in range(4):
    x, y = rng.uniform(-1, 1, (6, 2)), rng.uniform(-1, 1, (6, 3))
    jobs.append((nn.NetworkState.init(np.random.default_rng(s), 3, spec), x, y, y))
nn.TrainingEngine(spec, 3).train_many(jobs)
stats = [k.fn.stats for k in drivers._BUILT.values()]
print(json.dumps({"hits": sum(sum(s.cache_hits.values()) for s in stats),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats),
                  "params": [float(v) for v in jobs[0][0].params[:4]]}))
"""


def test_processes_started_together_compile_a_kernel_once_between_them(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    procs = [
        subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE, text=True, cwd=ROOT)
        for _ in range(3)
    ]
    outs = [json.loads(p.communicate(timeout=300)[0].strip().splitlines()[-1]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert sum(o["misses"] for o in outs) == 1 and sum(o["hits"] for o in outs) == 2, outs
    assert outs[0]["params"] == outs[1]["params"] == outs[2]["params"]  # the same numbers, loaded or compiled


def test_a_locked_kernel_gives_the_unlocked_ones_numbers():
    spec = MlpNetworkSpec(hidden=(4, 4), max_iterations=20)
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-1, 1, (8, 2)), rng.uniform(-1, 1, (8, 2))
    a, b = (nn.NetworkState.init(np.random.default_rng(1), 2, spec) for _ in range(2))
    nn.TrainingEngine(spec, 2).train_many([(a, x, y, y)])
    nn.train(b, x, y, y, spec, kernel="scalar")  # the scalar kernel: the reference every path equals
    np.testing.assert_array_equal(a.params, b.params)


def test_a_lock_held_elsewhere_delays_a_first_call_only_up_to_the_deadline(monkeypatch):
    """A lock nobody releases (another process stuck, or another user's file) never holds a kernel back for
    good: past ``LOCK_WAIT_SECONDS`` the call goes on unlocked."""
    import fcntl
    import tempfile

    from motionlearn.learning.nn.kernels import drivers

    monkeypatch.setattr(drivers, "LOCK_WAIT_SECONDS", 0.2)
    folder = Path(tempfile.gettempdir()) / f"motionlearn-kernel-locks-{os.getuid()}"
    folder.mkdir(mode=0o700, exist_ok=True)
    with open(folder / "held-by-the-test.lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # another open file: the lock below waits for it like another process
        entered = []
        with drivers._compile_lock("held-by-the-test"):
            entered.append(True)
    assert entered == [True]
