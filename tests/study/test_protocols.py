"""Protocols end to end on this machine: tables, JSON documents, figures, reproducibility."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.seeding import run_seed_sequence
from motionlearn.study.protocols.level0 import all_genomes, pareto_mask
from motionlearn.study.runner import run_experiment
from motionlearn.core.spec import ExperimentSpec

ROOT = Path(__file__).resolve().parents[2]
ENV = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # the product arranges Ray's


def cli(*args, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "motionlearn.cli", *args], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300
    )
    if check and proc.returncode != 0:
        raise AssertionError(proc.stderr)
    return proc


def test_pareto_mask_against_brute_force():
    rng = np.random.default_rng(1)
    d, t = rng.random(300), rng.random(300)
    t[::7] = t[3]  # ties in one objective
    brute = np.array([not np.any((d <= d[i]) & (t <= t[i]) & ((d < d[i]) | (t < t[i]))) for i in range(d.size)])
    np.testing.assert_array_equal(pareto_mask(d, t), brute)


def test_all_genomes_counts_in_binary():
    g = all_genomes(3)
    assert g.tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 0], [0, 1, 1], [1, 0, 0], [1, 0, 1], [1, 1, 0], [1, 1, 1]]


def test_pareto_front_has_512_points_and_a_front():
    spec = ExperimentSpec(protocol="pareto-front", runs=1, seed=4)
    res = execute_run(spec, 0, 0)
    assert res.metrics["points"] == 512
    pts = res.records["points"]
    assert 2 <= res.metrics["pareto_points"] < 512
    # the best-fitness point is on the front (fitness is a positive weighting of both objectives)
    best = max(pts, key=lambda p: p["fitness"])
    assert best["pareto"]


def test_step_response_settles_with_the_experiments_plant():
    spec = ExperimentSpec(protocol="step-response", runs=1)
    cells = plan(spec)
    res = execute_run(spec, 1, 0, cells=cells)
    assert cells[1].config.robot.plant.a1 == 12
    for g in res.groups:
        assert g["metrics"]["settled"] == 1.0 and g["metrics"]["settling_time"] < 4.0
        assert 0.0 < g["metrics"]["overshoot_pct"] < 1.0


def test_haea_grid_summary_shape_and_pool_independence():
    spec = ExperimentSpec(protocol="haea-grid", runs=3, seed=11)
    inproc = run_experiment(spec, workers=1)
    pooled = run_experiment(spec, workers=2)
    rows = inproc.summary["rows"]
    assert len(rows) == 12  # 3 populations x 2 bits x 2 targets
    for row in rows:
        assert row["runs"] == 3
        for m in ("best_fitness", "distance", "generations"):
            stat = row["metrics"][m]
            assert len(stat["values"]) == 3
            assert stat["mean"] == pytest.approx(np.mean(stat["values"]))
            assert stat["std"] == pytest.approx(np.std(stat["values"], ddof=1))
    assert json.dumps(inproc.summary) == json.dumps(pooled.summary)


def test_seeds_reproduce_and_differ():
    a = execute_run(ExperimentSpec(protocol="haea-robots", runs=2, seed=5, set={"targets.count": 3}), 1, 1)
    b = execute_run(ExperimentSpec(protocol="haea-robots", runs=2, seed=5, set={"targets.count": 3}), 1, 1)
    c = execute_run(ExperimentSpec(protocol="haea-robots", runs=2, seed=6, set={"targets.count": 3}), 1, 1)
    d = execute_run(ExperimentSpec(protocol="haea-robots", runs=2, seed=5, set={"targets.count": 3}), 1, 0)
    assert a.to_json() == b.to_json()
    assert a.to_json() != c.to_json()
    assert a.to_json() != d.to_json()


def test_run_seed_depends_only_on_seed_and_index():
    s1 = run_seed_sequence(3, 7).generate_state(4)
    assert np.array_equal(s1, run_seed_sequence(3, 7).generate_state(4))
    assert not np.array_equal(s1, run_seed_sequence(3, 8).generate_state(4))
    assert not np.array_equal(s1, run_seed_sequence(4, 7).generate_state(4))


def test_cli_json_document_and_figures(tmp_path):
    out = tmp_path / "out"
    proc = cli(
        "run",
        "haea-convergence",
        "--runs",
        "3",
        "--seed",
        "2",
        "--set",
        "haea.generations=15",
        "--json",
        "--out",
        str(out),
    )
    doc = json.loads(proc.stdout)
    assert doc["spec"]["protocol"] == "haea-convergence" and doc["spec"]["set"] == {"haea.generations": 15}
    row = doc["summary"]["rows"][0]
    assert set(row["metrics"]) == {"best_fitness", "distance", "final_mean"}
    assert len(row["metrics"]["best_fitness"]["values"]) == 3
    assert json.loads((out / "results.json").read_text())["summary"] == doc["summary"]
    png = out / "haea_convergence_cell0.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_table_and_bad_input():
    proc = cli("run", "haea-grid", "--runs", "2", "--set", "haea.population=10")
    assert "population=10 bits=8" in proc.stdout and "population=5" not in proc.stdout
    bad = cli("run", "haea-grid", "--set", "robot.joints=9", check=False)
    assert bad.returncode == 2 and "robot.joints" in bad.stderr and "8" in bad.stderr
    unknown = cli("run", "no-such-protocol", check=False)
    assert unknown.returncode == 2 and "unknown protocol" in unknown.stderr
    field = cli("run", "haea-grid", "--set", "haea.colour=red", check=False)
    assert field.returncode == 2 and "haea.colour" in field.stderr
