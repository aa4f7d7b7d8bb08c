"""A protocol is one declaration in one file: run function, cells, metrics, cost model, report family.

- Every built-in protocol declares a cost model and a family; the budget reads the cost model,
  the report reads the family and traits (the assumptions table reproduces the lists it used to
  hard-code).
- A new protocol is one file: the plug-in example ``tests/worker_protocols.py``, loaded by the
  service through ``Settings.extra_protocols``, is estimated and limited like a built-in one; a
  protocol without a cost model is refused before anything is written (and still runs locally).
"""

from __future__ import annotations

import shutil

import pytest

from motionlearn.study import estimate
from motionlearn.report import study_report as report
from motionlearn.study.cost_model import RUN_OVERHEAD, Work
from motionlearn.study.experiment import execute_run, plan
from motionlearn.study.plugins import load_plugins
from motionlearn.study.protocols.base import FAMILIES, Protocol
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.core.results import Cell, RunResult
from motionlearn.core.spec import ExperimentSpec, RunConfig
from services.settings import Settings

PLUGIN = "tests.worker_protocols"
SOURCE_STUDY = (
    "step-response",
    "pareto-front",
    "haea-convergence",
    "haea-grid",
    "haea-robots",
    "nn-capacity",
    "nn-independent",
    "nn-dependent",
    "nn-seeded",
)
"""MODEL.md section 5, in its order: what ``motionlearn reproduce`` runs by default."""
BEYOND = (
    "nn-adaptive",
    "nn-growing",
    "nn-noisy",
    "nn-learners",
    "nn-pose",
    "nn-coherent",
    "haea-controller",
    "level2-sequence",
    "level2-learned",
)
"""MODEL.md section 7: built in, not part of the source's study."""
BUILT_IN = SOURCE_STUDY + BEYOND
RUN_HOURS = 0.01
"""The plug-in server's max_run_hours: 36 s."""


def test_every_built_in_protocol_declares_a_cost_model_and_a_family():
    assert tuple(name for name in PROTOCOLS if not name.startswith("_")) == BUILT_IN
    assert tuple(name for name in BUILT_IN if PROTOCOLS[name].source_study) == SOURCE_STUDY
    from services.studies.reproduce import selected_protocols

    assert tuple(selected_protocols([])) == SOURCE_STUDY and selected_protocols(["nn-adaptive"]) == ["nn-adaptive"]
    for name in BUILT_IN:
        protocol = PROTOCOLS[name]
        assert protocol.cost is not None and protocol.family in FAMILIES[:3], name
        est = estimate.estimate(ExperimentSpec(protocol=name, runs=2))
        assert all(c.model != estimate.NO_COST_MODEL and c.seconds > RUN_OVERHEAD for c in est.cells), name


def test_the_budget_reads_the_declared_cost_model():
    calls = []

    def cost(cfg: RunConfig) -> Work:
        calls.append(cfg.robot.joints)
        return Work(evaluations=7 * cfg.robot.joints, result_rows=3, seconds=2.0 * cfg.robot.joints)

    protocol = Protocol(
        name="_declared",
        description="",
        run=lambda ctx: RunResult(),
        metrics=(),
        cost=cost,
        cells=({"robot.joints": 1}, {"robot.joints": 3}),
    )
    cells = [
        Cell(index=i, overrides=c, config=RunConfig.model_validate({"robot": {"joints": c["robot.joints"]}}))
        for i, c in enumerate(protocol.cells)
    ]
    per_cell = [estimate.cell_estimate(protocol, c) for c in cells]
    assert calls == [1, 3]
    assert [c.evaluations for c in per_cell] == [7, 21] and [c.result_rows for c in per_cell] == [3, 3]
    assert [c.seconds for c in per_cell] == [2.0 + RUN_OVERHEAD, 6.0 + RUN_OVERHEAD]
    assert {c.model for c in per_cell} == {"cost"}
    bare = Protocol(name="_bare", description="", run=lambda ctx: RunResult(), metrics=())
    assert estimate.cell_estimate(bare, cells[0]).model == estimate.NO_COST_MODEL


def test_the_report_families_come_from_the_declarations():
    """The assumptions table's 'affects' lists, as report.py hard-coded them before the declarations."""
    level0 = ("step-response", "pareto-front")
    haea = ("haea-convergence", "haea-grid", "haea-robots", "haea-controller")
    nn = (
        "nn-capacity",
        "nn-independent",
        "nn-dependent",
        "nn-seeded",
        "nn-adaptive",
        "nn-growing",
        "nn-noisy",
        "nn-learners",
        "nn-pose",
        "nn-coherent",
        "level2-learned",
    )  # level2-learned trains nn-dependent's networks first
    seeded = ("nn-seeded", "nn-adaptive", "nn-noisy", "nn-coherent")  # the seeded loop with a stopping rule,
    # with noisy sensors, with a coherent teacher
    level2 = ("level2-sequence",)  # searches, but draws no target: its waypoints are a shape or a list
    every, searching = (*level0, *haea, *nn, *level2), (*haea, *nn, *level2)
    expected = {
        "Fuzzy sets: shapes and ranges": every,
        "Exact sensors": ("pareto-front", *searching),
        "Target sampler": ("pareto-front", *haea, *nn),
        "Vision distance V_m": ("pareto-front", *searching),  # issue 11: the two readings as fields
        "A motor's angle in T_mmax": ("pareto-front", *searching),
        "Initial weights": nn,
        "Plain back-propagation": nn,
        "Epoch error": nn,
        "Update order": nn,
        "Dependent inputs in training": (
            "nn-dependent",
            "nn-growing",
            "nn-learners",
            "nn-pose",
            "level2-learned",
            *seeded,
        ),
        "Seeding HAEA from the networks": seeded,
        "Threshold step beta": seeded,
        "Fixed targets shared by every run": ("pareto-front", *haea),
        "Common random numbers across cells": ("haea-grid", "haea-robots", *nn, "haea-controller", *level2),
        "Step-response references and settling": ("step-response",),
        "Controller timing": every,
        "HAEA draws and ties": searching,
        "Training process details": nn,
        "Encoding the networks' commands": seeded,
        "Reported spread": every,
        "Start poses": ("nn-pose", "level2-learned"),
    }
    got = {a.name: tuple(p for p in a.affects if not p.startswith("_")) for a in report.ASSUMPTIONS}
    assert got == {name: tuple(p for p in PROTOCOLS if p in names) for name, names in expected.items()}  # in order


# ------------------------------------------------------------------ a plug-in through the service


@pytest.fixture(scope="module")
def plugin_api(tmp_path_factory, migrated_db, live_server):
    folder = tmp_path_factory.mktemp("plugin")
    shutil.copy(migrated_db, folder / "motionlearn.sqlite")
    with live_server(Settings(data_dir=folder, extra_protocols=PLUGIN, max_run_hours=RUN_HOURS)) as server:
        yield server


def _experiments(api) -> int:
    return api.store.list_experiments()[1]


def test_the_service_loads_the_plugin_named_in_its_settings(plugin_api):
    assert plugin_api.http.get("/protocols/_test-sleep").status_code == 200


def test_the_service_estimates_a_plugin_like_a_built_in(plugin_api):
    """_test-sleep's cost model: sim.steps sleeps of sim.dt, so a run's worst case is sim.t."""
    spec = ExperimentSpec(protocol="_test-sleep", runs=3, set={"sim.t": 20.0, "sim.dt": 0.2})
    est = estimate.estimate(spec)
    assert est.runs == 3 and est.cells[0].model == "sleep"
    assert est.cells[0].seconds == pytest.approx(20.0 + RUN_OVERHEAD, rel=1e-12)
    assert est.seconds_estimate == pytest.approx(3 * (20.0 + RUN_OVERHEAD), rel=1e-12)


@pytest.mark.parametrize(
    "body",
    [
        {"protocol": "_test-sleep", "runs": 1, "set": {"sim.t": 60.0, "sim.dt": 0.2}},  # 60 s a run
        {"protocol": "haea-convergence", "runs": 1, "set": {"haea.population": 2000, "haea.generations": 20000}},
    ],
    ids=["plugin", "built-in"],
)
def test_the_service_limits_a_plugin_like_a_built_in(plugin_api, body):
    before = _experiments(plugin_api)
    response = plugin_api.http.post("/experiments", json=body)
    assert response.status_code == 422, response.text
    (problem,) = [p for p in response.json()["detail"] if p.get("ctx", {}).get("limit") == "max_run_hours"]
    assert problem["type"] == "limit_exceeded" and problem["ctx"]["setting"] == "MOTIONLEARN_MAX_RUN_HOURS"
    assert problem["ctx"]["value"] > RUN_HOURS and "one run of cell 0" in problem["msg"]
    assert _experiments(plugin_api) == before
    within = {
        **body,
        "set": {
            **body["set"],
            **({"sim.t": 10.0} if "sim.t" in body["set"] else {"haea.population": 20, "haea.generations": 20}),
        },
    }
    assert plugin_api.http.post("/experiments", json=within).status_code == 202
    assert _experiments(plugin_api) == before + 1


def test_a_protocol_without_a_cost_model_is_refused_before_any_work(plugin_api):
    before = _experiments(plugin_api)
    response = plugin_api.http.post("/experiments", json={"protocol": "_test-uncosted", "runs": 1})
    assert response.status_code == 422, response.text
    (problem,) = response.json()["detail"]
    assert problem["field"] == "protocol" and problem["type"] == "no_cost_model"
    assert "declares no cost model" in problem["msg"]
    assert _experiments(plugin_api) == before
    # the science itself needs no cost model: the same spec runs locally
    load_plugins([PLUGIN])
    spec = ExperimentSpec(protocol="_test-uncosted", runs=1)
    assert execute_run(spec, 0, 0, cells=plan(spec)).metrics["gain"] == pytest.approx(0.175)


def test_a_reports_title_says_which_study_it_holds():
    assert report.report_title(["haea-robots", "nn-seeded"]) == "Reproduction of the source study (MODEL.md section 5)"
    assert report.report_title(["haea-controller", "level2-sequence"]).startswith("Beyond the source")
    assert "and protocols beyond it" in report.report_title(["haea-robots", "nn-noisy"])
