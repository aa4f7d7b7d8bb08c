"""The local process pool's worker set-up (motionlearn/study/runner.py ``_init_worker``), in a fresh process as a
spawned pool worker is: it loads no torch (no run of the default trainer needs it), and torch, once a run does
import it (the torch-batch trainer), computes on one thread, as each pool process must."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_a_pool_worker_loads_no_torch_and_torch_runs_single_threaded_there():
    code = (
        "import os, sys\n"
        "os.environ.pop('OMP_NUM_THREADS', None)\n"
        "from motionlearn.study.runner import _init_worker\n"
        "_init_worker()\n"
        "loaded = 'torch' in sys.modules\n"
        "import torch\n"
        "print(loaded, torch.get_num_threads())\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "1"], done.stdout
