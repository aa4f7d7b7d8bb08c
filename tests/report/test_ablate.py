"""``motionlearn ablate`` (motionlearn/report/ablations.py, services/studies/ablate.py): the plan and its refusals, the paired
statistics against hand-checked values and an exact enumeration, and the command end to end on tiny
settings: on the local pool and through the embedded service with identical numbers, then resumed."""

from __future__ import annotations

import itertools
import json
import math
import shutil
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from motionlearn.report import ablations as ab
from services.cli.main import app
from motionlearn.study.experiment import plan as plan_cells
from motionlearn.core.seeding import run_seed_sequence

TINY = [
    "training.size=5",
    "network.max_iterations=150",
    "network.learning_rate=0.05",
    "network.error_limit=0.02",
    "training.test_targets=10",
    "targets.count=3",
    "haea.generations=5",
    "network.hidden=[3,3]",
]


def invoke(*args: str, env: dict[str, str] | None = None):
    return CliRunner().invoke(app, ["ablate", *args], env={"COLUMNS": "200", **(env or {})})


# ------------------------------------------------------------------ the plan


def test_default_plan_covers_section_6_on_paired_cells():
    plan = ab.make_plan()
    assert [p for p, _ in plan.fields] == [f.path for f in ab.FIELDS]
    assert {f.path for f in ab.FIELDS} == {
        "targets.sampler",
        "robot.vision",
        "robot.vision_scale",
        "fitness.t_mmax",
        "network.init_range",
        "network.init_rule",
        "network.output",
        "network.preset",
        "network.momentum",
        "network.update_order",
        "network.error_measure",
        "network.dependent_inputs",
        "seeded.beta",
        "seeded.seeding",
        "haea.rate_update",
        "haea.mutation",
        "training.teacher",
    }
    labels = {k.label for k in plan.baselines}
    assert labels == {f"{p} {n} DOF" for p in ("haea-robots", "nn-dependent", "nn-seeded") for n in (2, 3)}
    by = {(a.field, a.cell.label): a for a in plan.ablations}
    assert by[("seeded.beta", "nn-seeded 2 DOF")].values == [0.05, 0.3]
    assert by[("fitness.t_mmax", "nn-seeded 2 DOF")].values == ["joint-limit"]  # full range is the default
    assert by[("training.teacher", "nn-dependent 3 DOF")].values == ["grid-coherent", "grid-optimal", "haea-coherent"]
    assert ("training.teacher", "haea-robots 2 DOF") not in by
    assert ("seeded.beta", "nn-dependent 2 DOF") not in by and ("network.momentum", "haea-robots 2 DOF") not in by
    assert ("haea.mutation", "haea-robots 3 DOF") in by and ("fitness.t_mmax", "haea-robots 2 DOF") in by
    # V_m = 240 is the 3-DOF arm's reach, the default: skipped there, and said so
    assert ("robot.vision", "nn-seeded 2 DOF") in by and ("robot.vision", "nn-seeded 3 DOF") not in by
    assert by[("robot.vision", "nn-seeded 2 DOF")].default == 160.0  # the reach the default (null) means
    assert any(
        s["field"] == "robot.vision" and s["joints"] == 3 and "same as the default" in s["reason"] for s in plan.skipped
    )
    for a in plan.ablations:  # the protocol's own cell for the robot, and the baseline it is paired with
        base = plan.baselines[a.cell]
        assert a.spec.seed == base.seed and a.spec.runs == base.runs == ab.DEFAULT_RUNS
        assert a.spec.set == base.set and a.spec.sweep == {a.field: a.values}
        (base_cell,) = plan_cells(base)
        for cell in plan_cells(a.spec):
            assert cell.config != base_cell.config
            assert cell.config.robot == base_cell.config.robot or a.field in ("robot.vision", "robot.vision_scale")
    cell = plan.baselines[ab.CellKey("nn-dependent", 2)]
    assert cell.set == {"robot.joints": 2, "network.hidden": [6, 6], "training.size": 60}
    # one seed per run index, whatever the experiment: run r of every experiment is paired
    assert run_seed_sequence(0, 3).entropy == run_seed_sequence(0, 3).entropy


def test_explicit_alternatives_and_sets():
    plan = ab.make_plan(
        fields=["seeded.beta=0.2", "seeded.beta=0.5"],
        protocols=["nn-seeded"],
        joints=[2],
        runs=3,
        sets={"network.precision": "float32-fma"},
    )
    (a,) = plan.ablations
    assert a.values == [0.2, 0.5] and a.default == 0.1
    assert a.spec.set["network.precision"] == "float32-fma" and plan.runs == 3
    assert [c.config.seeded.beta for c in plan_cells(a.spec)] == [0.2, 0.5]


def test_the_library_options_ablate_and_the_preset_yields_to_an_explicit_set():
    """MODEL.md section 6's rows "initial weights rule", "output neuron" and "network preset": ``--fields`` takes
    each by name; the preset's alternative cell holds the fields it sets, except one ``--set`` gives (it wins, and
    the baseline has it too, so the pair differs only in what the preset still sets)."""
    plan = ab.make_plan(fields=["network.init_rule", "network.output", "network.preset"], joints=[2])
    by = {(a.field, a.cell.label): a for a in plan.ablations}
    assert {(f, c) for f, c in by} == {
        (f, f"{p} 2 DOF")
        for f in ("network.init_rule", "network.output", "network.preset")
        for p in ("nn-dependent", "nn-seeded")
    }
    assert [(a.default, a.values) for (f, _), a in by.items() if f == "network.preset"] == [
        ("none", ["neuroph-2.5"])
    ] * 2
    (alt,) = plan_cells(by[("network.preset", "nn-dependent 2 DOF")].spec)
    net = alt.config.network
    assert (net.update_order, net.momentum, net.momentum_memory, net.init_rule, net.init_range) == (
        "library",
        0.25,
        "first-update-jump",
        "uniform",
        0.5,
    )
    assert net.hidden == (6, 6)  # the protocol's own cell, under the preset
    plan = ab.make_plan(
        fields=["network.preset"], protocols=["nn-dependent"], joints=[2], sets={"network.momentum": 0.0}
    )
    (a,) = plan.ablations
    (base,), (alt,) = plan_cells(plan.baselines[a.cell]), plan_cells(a.spec)
    assert (base.config.network.momentum, base.config.network.update_order) == (0.0, "textbook")
    assert (alt.config.network.momentum, alt.config.network.update_order) == (0.0, "library")


@pytest.mark.parametrize(
    "kwargs, where, words",
    [
        ({"fields": ["network.momentun"]}, "--fields network.momentun", "unknown field"),
        ({"fields": ["network"]}, "--fields network", "unknown field"),
        ({"fields": ["network.momentum=0"]}, "--fields network.momentum", "equal the default"),
        ({"fields": ["network.sigma"]}, "--fields network.sigma", "network.sigma=VALUE"),
        ({"runs": 1}, "--runs", "at least 2"),
        ({"protocols": ["pareto-front"]}, "--protocols", "cannot be ablated"),
        ({"joints": [5], "protocols": ["nn-seeded"]}, "--joints", "no 5-DOF cell"),
        ({"sets": {"robot.joints": 2}}, "--set robot.joints", "--joints"),
        ({"fields": ["robot.vision"], "joints": [3]}, "--fields robot.vision", "equal the default"),
        (
            {"fields": ["robot.vision=100"], "protocols": ["nn-seeded"], "joints": [2]},
            "--fields robot.vision=100",
            "below the arm's reach 160",
        ),
        ({"fields": ["seeded.beta"], "protocols": ["nn-dependent"]}, "--fields seeded.beta", "does not read"),
        ({"fields": ["network.momentum"], "sets": {"network.momentum": 0.5}}, "--fields network.momentum", "--set"),
    ],
)
def test_bad_input_is_refused_naming_it(kwargs, where, words):
    with pytest.raises(ab.AblateError) as err:
        ab.make_plan(**kwargs)
    assert err.value.where == where and words in err.value.message


def test_bad_input_through_the_command_and_the_limits(tmp_path):
    result = invoke("--runs", "1", "--out", str(tmp_path))
    assert result.exit_code == 2 and "--runs: 1 runs" in result.output
    result = invoke("--fields", "network.nope", "--plan")
    assert result.exit_code == 2 and "network.nope: unknown field" in result.output
    result = invoke("--fields", "haea.mutation", "--protocols", "haea-robots", "--plan")
    assert result.exit_code == 0, result.output
    assert "ablate: haea-robots 2 DOF, haea.mutation: 10 runs" in result.output and "cost estimate" in result.output
    # over the service's limits: the submission's own message, before any work
    result = invoke(
        "--fields",
        "network.momentum",
        "--protocols",
        "nn-seeded",
        "--joints",
        "3",
        "--plan",
        env={"MOTIONLEARN_MAX_ESTIMATED_HOURS": "0.5"},
    )
    assert result.exit_code == 2
    assert "ablate: nn-seeded 3 DOF, default:" in result.output and "max_estimated_hours" in result.output
    assert "MOTIONLEARN_MAX_ESTIMATED_HOURS" in result.output


# ------------------------------------------------------------------ statistics


def _wilcoxon_exact(diff: np.ndarray) -> float:
    """Two-sided exact signed-rank p-value by enumerating every sign assignment (no ties, no zeros)."""
    ranks = np.argsort(np.argsort(np.abs(diff))) + 1
    observed = ranks[diff > 0].sum()
    totals = [sum(r for r, s in zip(ranks, signs) if s) for signs in itertools.product((0, 1), repeat=len(diff))]
    totals = np.array(totals)
    low, high = np.mean(totals <= observed), np.mean(totals >= observed)
    return min(1.0, 2 * min(low, high))


def test_paired_stats_hand_checked():
    st = ab.paired_stats([0, 0, 0, 0, 0], [1, 2, 3, 4, 5])
    assert st["diff"] == 3.0 and st["n"] == 5
    half = 2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5)  # t(0.975, 4) from the table
    assert st["ci95"] == pytest.approx([3 - half, 3 + half], abs=1e-12)
    assert st["default"] == {"mean": 0.0, "std": 0.0} and st["alternative"]["std"] == pytest.approx(math.sqrt(2.5))
    assert st["p"] == pytest.approx(0.0625, abs=1e-12)  # all 5 positive: 2 / 2^5
    assert st["effect"] == pytest.approx(3 / math.sqrt(2.5))


def test_paired_stats_against_exact_enumeration():
    rng = np.random.default_rng(11)
    for n in (4, 7, 10, 12):
        d = rng.normal(size=n)
        a = d + rng.normal(0.3, 1.0, size=n)
        st = ab.paired_stats(list(d), list(a))
        assert st["p"] == pytest.approx(_wilcoxon_exact(a - d), abs=1e-12)
        assert st["diff"] == pytest.approx(float(np.mean(a - d)), abs=1e-12)
        assert st["ci95"][0] < st["diff"] < st["ci95"][1]


def test_paired_stats_edge_cases():
    constant = ab.paired_stats([-0.0523] * 10, [-0.0451] * 10)  # a property of the targets: equal every run
    assert constant["default"]["std"] == 0.0 and constant["effect"] == math.inf
    assert constant["ci95"] == [constant["diff"], constant["diff"]] and constant["p"] == pytest.approx(2 / 2**10)
    same = ab.paired_stats([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert same["p"] == 1.0 and same["ci95"] == [0.0, 0.0] and same["diff"] == 0.0
    dropped = ab.paired_stats([1.0, None, float("nan"), 2.0], [2.0, 5.0, 1.0, 4.0])
    assert dropped["n"] == 2 and dropped["diff"] == 1.5
    single = ab.paired_stats([1.0, None], [2.0, 3.0])
    assert single["n"] == 1 and single["p"] is None and single["ci95"] is None
    assert ab.paired_stats([None], [None])["n"] == 0


# ------------------------------------------------------------------ end to end


def _shape_ok(doc: dict) -> None:
    assert doc["ablations"]
    for e in doc["ablations"]:
        assert {"field", "default", "value", "protocol", "cell", "runs", "metrics"} <= set(e)
        assert e["cell"]["robot.joints"] == 2
        for st in e["metrics"].values():
            assert set(st) == {"default", "alternative", "diff", "ci95", "p"}
            assert set(st["default"]) == set(st["alternative"]) == {"mean", "std"}


def test_local_and_embedded_service_give_identical_numbers_and_resume(tmp_path):
    args = [
        "--runs",
        "2",
        "--fields",
        "haea.mutation",
        "--fields",
        "network.init_range",
        "--protocols",
        "nn-dependent,haea-robots",
        "--joints",
        "2",
        *(w for s in TINY for w in ("--set", s)),
    ]
    local = invoke(*args, "--local", "--num-cpus", "1", "--out", str(tmp_path / "local"))
    assert local.exit_code == 0, local.output
    local_doc = json.loads((tmp_path / "local" / "ablations.json").read_text())
    _shape_ok(local_doc)
    by = {(e["field"], e["protocol"]): e for e in local_doc["ablations"]}
    assert set(by) == {
        ("haea.mutation", "nn-dependent"),
        ("haea.mutation", "haea-robots"),
        ("network.init_range", "nn-dependent"),
    }
    assert {"DT_m", "TS_Total", "neighbour_jump_deg", "grid_gap"} <= set(
        by[("haea.mutation", "nn-dependent")]["metrics"]
    )
    assert {"best_fitness", "grid_gap", "f_min_feasible"} <= set(by[("haea.mutation", "haea-robots")]["metrics"])
    md = (tmp_path / "local" / "ABLATIONS.md").read_text()
    assert "| field | value (default) | cell | metric |" in md and "`haea.mutation`" in md
    assert "`training.size=5`" in md and "not the source's parameters" in md

    out = tmp_path / "service"
    first = invoke(*args, "--out", str(out), "--num-cpus", "2")
    assert first.exit_code == 0, first.output + (out / "serve.log").read_text()[-3000:]
    doc = json.loads((out / "ablations.json").read_text())
    assert doc["ablations"] == local_doc["ablations"]  # the same numbers, run by run
    assert len(doc["experiment_ids"]) == 5 and doc["reused"] == 0  # 2 baselines, 3 sweeps

    ledger = json.loads((out / "finished.json").read_text())
    assert ledger["format"] == "motionlearn.ablate-finished/1" and len(ledger["experiments"]) == 5
    assert {e["experiment_id"] for e in ledger["experiments"]} == set(doc["experiment_ids"].values())
    assert all(len(e["runs"]) == 2 and e["git_commit"] and e["wall_seconds"] > 0 for e in ledger["experiments"])

    start = time.monotonic()
    again = invoke(*args, "--out", str(out), "--num-cpus", "2")
    assert again.exit_code == 0, again.output
    assert "5 of 5 experiments finished earlier" in again.output and "starting the embedded service" not in again.output
    redo = json.loads((out / "ablations.json").read_text())
    assert redo["experiment_ids"] == doc["experiment_ids"] and redo["reused"] == 5
    assert redo["ablations"] == doc["ablations"]
    assert time.monotonic() - start < 120

    # a fresh machine: the service's data gone, one experiment missing from the ledger (the folder committed
    # half-way); a --local rerun computes that one alone and every number is the same
    shutil.rmtree(out / "data")
    dropped = ledger["experiments"].pop(1)
    (out / "finished.json").write_text(json.dumps(ledger))
    partial = invoke(*args, "--out", str(out), "--report-only")
    assert partial.exit_code == 0, partial.output
    assert "1 of 5 experiments pending" in partial.output
    planned = invoke(*args, "--out", str(out), "--plan")  # --plan reads the ledger too, and runs nothing
    assert planned.exit_code == 0, planned.output
    assert "4 of 5 experiments are in" in planned.output and "a run computes the other 1, 2 runs" in planned.output
    md = (out / "ABLATIONS.md").read_text()
    assert "**partial**: 4 of 5 experiments finished" in md and "--report-only" in md
    assert json.loads((out / "ablations.json").read_text())["pending"] == [dropped["name"]]
    resumed = invoke(*args, "--out", str(out), "--local", "--num-cpus", "1")
    assert resumed.exit_code == 0, resumed.output
    assert "4 of 5 experiments finished earlier" in resumed.output
    assert f"{dropped['name']}: " in resumed.output and resumed.output.count(" runs, wall ") == 1
    final = json.loads((out / "ablations.json").read_text())
    assert final["ablations"] == local_doc["ablations"] and final["reused"] == 4
    again_ledger = json.loads((out / "finished.json").read_text())
    assert len(again_ledger["experiments"]) == 5
    redone = next(e for e in again_ledger["experiments"] if e["name"] == dropped["name"])
    assert redone["runs"] == dropped["runs"] and redone["experiment_id"] is None

    # a ledger that is not one: refused naming the file, before any work
    (out / "finished.json").write_text('{"format": "something else"}')
    bad = invoke(*args, "--out", str(out), "--local")
    assert bad.exit_code == 2 and "finished.json: not a ledger of finished experiments" in bad.output
    bad = invoke(*args, "--out", str(out), "--report-only", "--local")
    assert bad.exit_code == 2 and "--report-only runs nothing" in bad.output


def test_a_combination_is_one_alternative_setting_its_fields_together():
    """--fields a=x+b=y: one experiment of one cell with both fields set, against the shared default."""
    plan = ab.make_plan(
        fields=["targets.sampler=front-half-plane+network.init_range=1.0", "targets.sampler"],
        protocols=["nn-dependent"],
        joints=[2],
        runs=3,
    )
    combo = next(a for a in plan.ablations if a.field == "targets.sampler+network.init_range")
    assert combo.values == [{"targets.sampler": "front-half-plane", "network.init_range": 1.0}]
    assert combo.default == {"targets.sampler": "workspace", "network.init_range": 0.5}
    (cell,) = plan_cells(combo.spec)
    assert cell.config.targets.sampler == "front-half-plane" and cell.config.network.init_range == 1.0
    assert len(plan.baselines) == 1  # the default is the plain field's too
    metrics = {
        plan.baselines[combo.cell].to_json(): {(0, r): {"DT_m": 10.0 + r} for r in range(3)},
        combo.spec.to_json(): {(0, r): {"DT_m": 5.0 + 2 * r} for r in range(3)},
    }
    [entry] = [e for e in ab.analyse(plan, metrics) if e["field"] == combo.field]
    assert entry["value"] == combo.values[0] and entry["metrics"]["DT_m"]["diff"] == pytest.approx(-4.0)
    two = ab.make_plan(
        fields=[
            "targets.sampler=front-half-plane+network.init_range=1.0",
            "targets.sampler=joint-space+network.init_range=1.0",
        ],
        protocols=["nn-dependent"],
        joints=[2],
        runs=3,
    )
    assert [a.values for a in two.ablations] == [
        [{"targets.sampler": "front-half-plane", "network.init_range": 1.0}],
        [{"targets.sampler": "joint-space", "network.init_range": 1.0}],
    ]
    assert all(len(plan_cells(a.spec)) == 1 for a in two.ablations)  # two experiments, not a crossed sweep
    for bad, needle in (
        ("targets.sampler=joint-space+targets.sampler=workspace", "given twice"),
        ("targets.sampler=workspace+network.init_range=0.5", "equal the default"),
        ("targets.sampler=joint-space+network.nope=1", "network.nope: unknown field"),
    ):
        with pytest.raises(ab.AblateError, match=needle):
            ab.make_plan(fields=[bad], protocols=["nn-dependent"], joints=[2], runs=3)
