"""The four network protocols (MODEL.md section 5): names, source parameters,
cells, runs through ``execute_run`` (with checkpoints), and figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.study.experiment import execute_run, plan, summarize
from motionlearn.core.results import RunResult
from motionlearn.study.protocols.nn import NN_CAPACITY, NN_DEPENDENT, NN_INDEPENDENT, NN_PROTOCOLS, NN_SEEDED
from motionlearn.core.spec import ExperimentSpec

SMALL = {
    "training.size": 3,
    "training.test_targets": 12,
    # 120, not 60: under the full-range T_mmax default (MODEL.md section 2) HAEA answers these seed-3 targets
    # otherwise, and 60 epochs left nn-independent and nn-dependent one sample of three, too few for
    # neighbour_jump_deg (it needs two); at 120 every protocol keeps two and every metric is a number
    "network.max_iterations": 120,
}


def test_names_and_registry():
    assert [p.name for p in NN_PROTOCOLS] == ["nn-capacity", "nn-independent", "nn-dependent", "nn-seeded"]
    for p in NN_PROTOCOLS:
        assert PROTOCOLS[p.name] is p


def test_source_parameters():
    for p in NN_PROTOCOLS:
        cfg = p.base_config()
        h = cfg.haea
        assert (h.population, h.generations, h.bits, h.f_min) == (12, 20, 5, -0.08)
        assert cfg.fitness.alpha == 0.9 and cfg.training.test_targets == 200
        assert cfg.network.error_limit == 1e-4 and cfg.network.max_iterations == 25_000
    cap = [c.config for c in plan(ExperimentSpec(protocol="nn-capacity", runs=1))]
    assert [tuple(c.network.hidden) for c in cap] == [(4, 4), (6, 6), (8, 8), (10, 10)]
    assert {(c.robot.joints, c.training.size, c.network.structure) for c in cap} == {(3, 100, "independent")}
    for p, structure in ((NN_INDEPENDENT, "independent"), (NN_DEPENDENT, "dependent"), (NN_SEEDED, "dependent")):
        cells = [c.config for c in plan(ExperimentSpec(protocol=p.name, runs=1))]
        assert [(c.robot.joints, tuple(c.network.hidden), c.training.size) for c in cells] == [
            (2, (6, 6), 60), (3, (8, 8), 80), (4, (10, 10), 100),
        ]  # fmt: skip
        assert {c.network.structure for c in cells} == {structure}
    assert NN_SEEDED.metrics == (
        "generations_seeded",
        "generations_mean",
        "seeded_fraction",
        "seeded_success",
        "restart_share",
        "DT_m",
        "f_m",
        "TS_Total",
        "neighbour_jump_deg",
        "grid_gap",
        "f_min_feasible",
    )  # MODEL.md section 4's figures and diagnostics (issue 11)
    assert NN_CAPACITY.metrics[0] == "TS_Total" and NN_INDEPENDENT.metrics == (
        "DT_m",
        "f_m",
        "TS_Total",
        "neighbour_jump_deg",
    )
    assert NN_SEEDED.base_config().seeded.D == 4


def test_set_selects_linked_cell():
    cells = plan(ExperimentSpec(protocol="nn-dependent", runs=1, set={"robot.joints": 2}))
    assert len(cells) == 1 and tuple(cells[0].config.network.hidden) == (6, 6) and cells[0].config.training.size == 60


def _spec(name: str, **extra) -> ExperimentSpec:
    return ExperimentSpec(protocol=name, runs=2, seed=3, set={**SMALL, "robot.joints": 2, **extra})


@pytest.mark.parametrize("name", ["nn-independent", "nn-dependent", "nn-seeded"])
def test_execute_run_metrics(name):
    spec = _spec(name)
    res = execute_run(spec, 0, 0)
    for m in PROTOCOLS[name].metrics:
        assert np.isfinite(res.metrics[m])
    assert set(res.records) == {"trained", "tested"} and len(res.records["tested"]) == 12
    assert "weights" in res.artifacts
    assert ("threshold" in res.histories) == (name == "nn-seeded")
    assert ("seeded_fraction" in res.metrics) == (name == "nn-seeded")
    json.dumps(res.to_json())  # JSON-safe
    assert json.dumps(res.to_json()) == json.dumps(execute_run(spec, 0, 0).to_json())


def test_capacity_runs():
    spec = ExperimentSpec(protocol="nn-capacity", runs=1, seed=1, set={**SMALL, "network.hidden": [4, 4]})
    cells = plan(spec)
    assert len(cells) == 1 and cells[0].config.robot.joints == 3
    res = execute_run(spec, 0, 0, cells=cells)
    assert res.metrics["TS_Total"] <= 3


def test_execute_run_checkpoint_resume():
    spec = _spec("nn-seeded")
    saved: list[bytes] = []
    progress: list[tuple] = []
    full = execute_run(
        spec, 0, 1, save_checkpoint=saved.append, progress=lambda d, t, info: progress.append((d, t, info))
    )
    assert len(saved) == len(progress) == full.metrics["targets_tried"]
    assert set(progress[0][2]) == {"queue", "ts", "work_done", "work_total"}
    resumed = execute_run(spec, 0, 1, checkpoint=saved[1])
    assert json.dumps(resumed.to_json()) == json.dumps(full.to_json())
    assert resumed.artifacts["weights"] == full.artifacts["weights"]


def test_figures(tmp_path):
    spec = _spec("nn-seeded")
    cells = plan(spec)
    results = {(0, r): execute_run(spec, 0, r, cells=cells) for r in range(2)}
    summary = summarize(spec, results, cells)
    paths = NN_SEEDED.figures(summary, results, cells, tmp_path / "a")
    names = sorted(p.split("/")[-1] for p in paths)
    assert names == ["nn-seeded_arm_cell0.png", "nn-seeded_distance_cell0.png", "nn-seeded_jumps_cell0.png",
                     "nn-seeded_metrics.png", "nn-seeded_threshold.png"]  # fmt: skip
    for p in paths:
        assert open(p, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    # results stored without artifacts: the arm image falls back on the recorded test commands
    bare = {k: RunResult.from_json(json.loads(json.dumps(v.to_json()))) for k, v in results.items()}
    paths = NN_DEPENDENT.figures(summary, bare, cells, tmp_path / "b")
    assert len(paths) == 4 and all(p.endswith(".png") for p in paths)  # metrics, distance, arm, jumps
