"""Limits that protect the machine (services/limits.py), on the cost estimate of motionlearn/study/estimate.py.

- The source's protocols at full size (30 runs) are accepted with the default limits.
- Every limit, when broken, is a 422 (413 for the body) that names the limit, its setting and the value
  or the worst-case estimate, answered before any work and with nothing written.
- The estimate is an upper bound of the work a run really does (HAEA evaluations and pattern updates
  counted from the run's own records), over generated small configurations.
"""

from __future__ import annotations

import json
import time

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import reliability_harness as rh
from motionlearn.study import estimate
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.spec import ExperimentSpec

LOWERED = {"max_joints": 4, "max_runs_per_experiment": 500, "max_cells": 50, "max_body_bytes": 20_000}


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    """One `motionlearn api` with a few limits lowered (so each can be broken cheaply), no worker."""
    service = rh.Service(tmp_path_factory.mktemp("limits"), settings={**rh.FAST_QUEUE, **LOWERED})
    service.start_api()
    yield service
    service.stop()


def _post(api, body, **kwargs) -> httpx.Response:
    return httpx.post(f"{api.url}/experiments", json=body, timeout=60, **kwargs)


def test_the_source_protocols_at_full_size_are_accepted_by_the_default_limits(make_service):
    service = make_service("full-size")
    service.start_api()
    accepted = {}
    for name in sorted(PROTOCOLS):
        if name.startswith("_"):
            continue
        response = _post(service, {"protocol": name, "runs": 30})
        assert response.status_code == 202, (name, response.text)
        est = estimate.estimate(ExperimentSpec(protocol=name, runs=30))
        accepted[name] = {
            "runs": est.runs,
            "work": f"{est.total_work:.3g}",
            "cpu_hours": round(est.cpu_hours, 2),
            "longest_run_min": round(est.run_seconds_max / 60, 1),
        }
    rh.record("full_size_protocols_accepted", **accepted)


NN = {"robot.joints": 2, "training.size": 10, "training.test_targets": 20}
BROKEN = [
    # (body, limit, where the 422 points)
    ({"protocol": "haea-robots", "set": {"haea.population": 2001}}, "max_population", "set.haea.population"),
    ({"protocol": "haea-grid", "set": {"haea.generations": 20_001}}, "max_generations", "set.haea.generations"),
    ({"protocol": "haea-robots", "set": {"robot.joints": 5}}, "max_joints", "set.robot.joints"),
    (
        {"protocol": "nn-independent", "runs": 1, "set": {**NN, "training.test_targets": 20_001}},
        "max_test_targets",
        "set.training.test_targets",
    ),
    ({"protocol": "haea-grid", "runs": 100}, "max_runs_per_experiment", "runs"),
    (
        {"protocol": "haea-convergence", "runs": 1, "sweep": {"haea.population": list(range(2, 62))}},
        "max_cells",
        "sweep",
    ),
    (
        {"protocol": "nn-independent", "runs": 1, "set": {"network.max_iterations": 10_000_000}},
        "max_total_evaluations",
        "",
    ),
    ({"protocol": "nn-seeded", "runs": 30, "set": {"training.size": 1000}}, "max_estimated_hours", ""),
    (
        {"protocol": "nn-independent", "runs": 1, "set": {"robot.joints": 4, "network.max_iterations": 3_000_000}},
        "max_run_hours",
        "",
    ),
    ({"protocol": "pareto-front", "runs": 1, "set": {"haea.bits": 6}}, "max_result_rows", ""),
]


@pytest.mark.parametrize("body, limit, field", BROKEN, ids=[b[1] for b in BROKEN])
def test_each_limit_is_a_422_naming_it_before_any_work(api, body, limit, field):
    before = api.sql("SELECT count(*) FROM experiments")
    t0 = time.monotonic()
    response = _post(api, body, headers={"Idempotency-Key": f"limit-{limit}"})
    elapsed = time.monotonic() - t0
    assert response.status_code == 422, response.text
    errors = [e for e in response.json()["detail"] if e.get("ctx", {}).get("limit") == limit]
    assert errors, response.json()
    error = errors[0]
    assert error["type"] == "limit_exceeded" and error["field"] == field and error["loc"][0] == "body"
    assert limit in error["msg"] and f"MOTIONLEARN_{limit.upper()}" in error["msg"]
    assert error["ctx"]["value"] > error["ctx"]["limit_value"]
    assert api.sql("SELECT count(*) FROM experiments") == before  # nothing written
    assert elapsed < 10  # answered from the spec, not by running it


def test_the_days_long_run_says_how_long(api):
    body = {"protocol": "nn-independent", "runs": 1, "set": {"robot.joints": 4, "network.max_iterations": 10_000_000}}
    messages = [e["msg"] for e in _post(api, body).json()["detail"]]
    assert any("days of CPU time" in m and "max_run_hours" in m for m in messages), messages


def test_the_body_limit_is_a_413_naming_it(api):
    body = json.dumps({"protocol": "haea-grid", "name": "x" * 100, "set": {"pad": "y" * 30_000}}).encode()
    response = httpx.post(
        f"{api.url}/experiments", content=body, headers={"Content-Type": "application/json"}, timeout=60
    )
    assert response.status_code == 413 and "limit of 20000 bytes" in response.json()["detail"]


def test_a_huge_page_offset_is_a_422_not_a_500(api):
    response = httpx.get(f"{api.url}/experiments", params={"offset": 10**30}, timeout=30)
    assert response.status_code == 422 and response.json()["detail"][0]["field"] == "offset"


def test_a_body_that_is_not_utf8_is_a_422_not_a_400(api):
    response = httpx.post(
        f"{api.url}/experiments", content=b"\xfe\xff{", timeout=30, headers={"Content-Type": "application/json"}
    )
    assert response.status_code == 422 and response.json()["detail"][0]["type"] == "json_invalid"


# ------------------------------------------------------------------ the estimate is an upper bound


def _actual_work(result) -> tuple[int, int]:
    """(HAEA evaluations, pattern updates) a training run did, from its per-target records."""
    evaluations = updates = 0
    for row in result.records["trained"]:
        evaluations += row["evaluations"]
        accepted = row["outcome"] == "accepted"
        size = row["ts_size"] if accepted else row["ts_size"] + 1  # the set the train call saw
        updates += sum(row["epochs"]) * size
        updates += sum(row.get("retrain_epochs", [])) * (size - 1)
    return evaluations, updates


@settings(max_examples=15, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(
    protocol=st.sampled_from(["nn-independent", "nn-dependent", "nn-seeded"]),
    joints=st.integers(1, 3),
    size=st.integers(1, 6),
    iterations=st.integers(1, 300),
    queue=st.sampled_from([0.0, 0.5, 1.25, 2.0]),
    population=st.integers(2, 8),
    generations=st.integers(1, 6),
    error_limit=st.sampled_from([1e-300, 1e-4, 0.5]),
    seed=st.integers(0, 2**32),
)
def test_the_estimate_bounds_the_work_a_training_run_does(
    protocol, joints, size, iterations, queue, population, generations, error_limit, seed
):
    spec = ExperimentSpec(
        protocol=protocol,
        runs=1,
        seed=seed,
        set={
            "robot.joints": joints,
            "training.size": size,
            "network.max_iterations": iterations,
            "training.queue_factor": queue,
            "haea.population": population,
            "haea.generations": generations,
            "network.error_limit": error_limit,
            "training.test_targets": 5,
            "network.hidden": [3, 3],
        },
    )
    cells = plan(spec)
    est = estimate.estimate(spec, cells)
    result = execute_run(spec, 0, 0, cells=cells)
    evaluations, updates = _actual_work(result)
    cell = est.cells[0]
    assert evaluations <= cell.evaluations and updates <= cell.pattern_updates_worst
    assert result.metrics["targets_tried"] <= size + int(queue * size + 1e-9)


@settings(max_examples=15, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(
    protocol=st.sampled_from(["haea-grid", "haea-robots", "haea-convergence"]),
    population=st.integers(2, 12),
    generations=st.integers(1, 8),
    bits=st.integers(2, 8),
    f_min=st.sampled_from([None, -0.08, -1.0]),
    seed=st.integers(0, 2**32),
)
def test_the_estimate_bounds_the_evaluations_of_haea_runs(protocol, population, generations, bits, f_min, seed):
    spec = ExperimentSpec(
        protocol=protocol,
        runs=1,
        seed=seed,
        set={
            "haea.population": population,
            "haea.generations": generations,
            "haea.bits": bits,
            "haea.f_min": f_min,
            "targets.count": 2,
        },
    )
    cells = plan(spec)[:1]
    est = estimate.estimate(spec, cells)
    result = execute_run(spec, 0, 0, cells=cells)
    searches = len(result.groups) or 1
    generations_run = result.metrics["generations"] * searches  # mean generations x searches
    # each search evaluates P at the start and at most 2P per generation it ran
    assert population * (searches + 2 * generations_run) <= est.cells[0].evaluations + 1e-9


def test_estimating_is_cheap_even_for_the_biggest_grid():
    spec = ExperimentSpec(
        protocol="haea-grid",
        runs=1,
        sweep={"haea.population": list(range(2, 102)), "haea.bits": list(range(1, 17)), "robot.joints": [2, 3]},
    )
    cells = plan(spec)
    t0 = time.monotonic()
    est = estimate.estimate(spec, cells)
    assert est.runs == 3200 and time.monotonic() - t0 < 2.0
