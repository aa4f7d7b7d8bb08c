"""The benchmark entry point still runs against the code it measures (its figures are not tested:
timing belongs in bench/, not in tests). sim, haea and trainer at --quick sizes; the service and nn
benches start servers and train for minutes, so they are left to ``make bench``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_python_m_bench_quick_prints_its_ratios(tmp_path):
    out = tmp_path / "bench.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "bench", "--quick", "--only", "sim", "haea", "trainer", "--json",
                           str(out)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "== ratios" in proc.stdout and "simd / scalar kernel" in proc.stdout
    doc = json.loads(out.read_text())
    assert not doc["failed"] and {"sim", "haea", "trainer"} <= set(doc["figures"])
    trainer = doc["figures"]["trainer"]
    assert trainer["simd_equals_scalar_bitwise"] and trainer["weights_equal"]
