"""The diagnostics of MODEL.md section 4 and the genome grid's optimum (motionlearn/learning/diagnostics.py):
hand-checked values, brute-force reimplementations, a spy on real runs, and the stored-result path."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from motionlearn.learning import diagnostics, training
from motionlearn.learning.diagnostics import (
    grid_optimum,
    neighbour_jump_deg,
    search_diagnostics,
    seeded_diagnostics,
    training_diagnostics,
)
from motionlearn.search.fitness import ReachProblem
from motionlearn.study.protocols import PROTOCOLS
from motionlearn.study.experiment import summarize
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides
from motionlearn.learning.training import TrainingProcess, run_training

TINY = {
    "robot.joints": 2,
    "network.hidden": [3, 3],
    "training.size": 8,
    "training.test_targets": 15,
    "network.max_iterations": 150,
    "network.learning_rate": 0.05,
    "network.structure": "dependent",
}
NEW_METRICS = ("generations_seeded", "restart_share", "neighbour_jump_deg", "grid_gap", "f_min_feasible")


def config(**overrides) -> RunConfig:
    return apply_overrides(RunConfig(), {**TINY, **overrides})


def rec(generations, seeded=False, met=None, x=0.0, y=0.0, commands=(0.0, 0.0), outcome="accepted", fit=-0.1):
    return {
        "x": x,
        "y": y,
        "generations": generations,
        "seeded": seeded,
        "seed_met_f_min": met,
        "commands": list(commands),
        "outcome": outcome,
        "haea_fitness": fit,
    }


# ------------------------------------------------------------------ hand-checked


def test_seeded_diagnostics_hand_checked():
    records = [rec(10), rec(3, True, True), rec(17, True, False), rec(20)]  # G_p = 5: 5 seeded + 12 restart
    d = seeded_diagnostics(records, g_p=5)
    assert d == {
        "generations_seeded": 4.0,
        "generations_mean": 12.5,
        "seeded_fraction": 0.5,
        "seeded_success": 0.5,
        "restart_share": 12 / 50,
    }


def test_every_seeded_search_succeeding_has_restart_share_zero():
    d = seeded_diagnostics([rec(9), rec(2, True, True), rec(0, True, True), rec(4, True, True)], g_p=5)
    assert d["restart_share"] == 0.0 and d["seeded_success"] == 1.0 and d["generations_seeded"] == 2.0


def test_seeded_diagnostics_without_seeded_searches_or_generations():
    d = seeded_diagnostics([rec(7), rec(3)], g_p=5)
    assert math.isnan(d["generations_seeded"]) and math.isnan(d["seeded_success"])
    assert d["seeded_fraction"] == 0.0 and d["restart_share"] == 0.0 and d["generations_mean"] == 5.0
    d = seeded_diagnostics([rec(0, True, True)], g_p=5)
    assert math.isnan(d["restart_share"]) and d["generations_seeded"] == 0.0
    assert all(math.isnan(v) for v in seeded_diagnostics([], g_p=5).values())


def test_seeded_records_of_another_config_are_refused():
    with pytest.raises(ValueError, match="G_p = 5"):
        seeded_diagnostics([rec(4, True, False)], g_p=5)


def test_neighbour_jump_two_and_three_samples():
    two = [rec(1, x=0, y=0, commands=(10, -20)), rec(1, x=5, y=0, commands=(40, 10))]
    assert neighbour_jump_deg(two) == 60.0
    three = [
        rec(1, x=0, y=0, commands=(0, 0)),
        rec(1, x=1, y=0, commands=(10, 0)),
        rec(1, x=10, y=0, commands=(10, 90)),
        rec(1, x=0.5, y=0, commands=(-90, 90), outcome="queued"),
    ]
    # A -> B: 10, B -> A (1 mu, not C at 9 mu): 10, C -> B: 90; the queued sample is not in the set
    assert neighbour_jump_deg(three) == pytest.approx(110 / 3, abs=1e-12)
    assert math.isnan(neighbour_jump_deg(two[:1])) and math.isnan(neighbour_jump_deg([]))


def _jump_brute_force(records):
    kept = [r for r in records if r["outcome"] == "accepted"]
    total = 0.0
    for i, a in enumerate(kept):
        best, best_d = None, math.inf
        for j, b in enumerate(kept):
            d = math.hypot(a["x"] - b["x"], a["y"] - b["y"])
            if j != i and d < best_d:
                best, best_d = b, d
        total += sum(abs(p - q) for p, q in zip(a["commands"], best["commands"]))
    return total / len(kept)


def test_neighbour_jump_against_brute_force():
    rng = np.random.default_rng(5)
    for n in (2, 3, 17, 40):
        records = [
            rec(
                1,
                x=float(x),
                y=float(y),
                commands=[float(c) for c in cmd],
                outcome=str(rng.choice(["accepted", "accepted", "queued", "dropped"])),
            )
            for (x, y), cmd in zip(rng.uniform(-200, 200, (n, 2)), rng.uniform(-120, 120, (n, 3)))
        ]
        records[0]["outcome"] = records[1]["outcome"] = "accepted"
        assert neighbour_jump_deg(records) == pytest.approx(_jump_brute_force(records), rel=1e-12)


# ------------------------------------------------------------------ the genome grid


def _grid_brute_force(cfg: RunConfig, target, reference: bool = False):
    """Every genome through ReachProblem: the simulator on all of them (and the slow pure-Python reference loop
    when asked); (best simulated, best reference or None, the first best genome)."""
    length = cfg.robot.joints * cfg.haea.bits
    genomes = np.array(list(itertools.product((0, 1), repeat=length)), dtype=np.uint8)
    simulated = ReachProblem(cfg, target, evaluation="simulate").evaluate(genomes)
    ref = float(ReachProblem(cfg, target).evaluate_reference(genomes).max()) if reference else None
    return float(simulated.max()), ref, genomes[int(np.argmax(simulated))]


@pytest.mark.parametrize(
    "overrides",
    [
        {"robot.joints": 2, "haea.bits": 3},
        {"robot.joints": 3, "haea.bits": 2},
        {"robot.joints": 2, "haea.bits": 3, "fitness.t_mmax": "full-range"},
        {"robot.joints": 2, "haea.bits": 3, "robot.vision": 240, "fitness.alpha": 0.6},
    ],
)
def test_grid_optimum_equals_brute_force(overrides):
    cfg = apply_overrides(RunConfig(), overrides)
    for target in ((100.0, 40.0), (-30.0, 120.0), (150.0, -5.0)):
        best, genome = grid_optimum(cfg, target)
        simulated, reference, brute_genome = _grid_brute_force(cfg, target, reference=True)
        assert best == simulated  # same arithmetic as ReachProblem, bit for bit
        assert best == pytest.approx(reference, abs=1e-12)
        assert np.array_equal(genome, brute_genome)  # ties: the first genome in binary order


def test_grid_limit_is_stated_and_enforced():
    assert diagnostics.GRID_LIMIT == 65536
    cfg = apply_overrides(RunConfig(), {"robot.joints": 4, "haea.bits": 5})
    with pytest.raises(ValueError, match="1048576 genomes, more than the limit 65536"):
        grid_optimum(cfg, (100.0, 0.0))
    assert diagnostics.grid_best(cfg, (100.0, 0.0)) is None
    assert search_diagnostics(cfg, [{"target": 0, "x": 100.0, "y": 0.0, "best_fitness": -0.1}]) == {}


def test_search_diagnostics_on_a_haea_robots_run():
    spec = ExperimentSpec(protocol="haea-robots", runs=2, seed=3, set={"robot.joints": 2, "targets.count": 5})
    from motionlearn.study.runner import run_experiment

    outcome = run_experiment(spec, workers=1)
    cfg = outcome.cells[0].config
    row_metrics = [row["metrics"] for row in outcome.summary["rows"]]
    assert len(row_metrics) == 5
    for (_, _), res in outcome.results.items():
        per_target = search_diagnostics(cfg, res.records["best"])
        for answer in res.records["best"]:
            m = per_target[answer["target"]]
            best, _, _ = _grid_brute_force(cfg, (answer["x"], answer["y"]))
            assert m["grid_best_fitness"] == best and m["grid_gap"] >= 0.0
            assert m["grid_gap"] == best - answer["best_fitness"]
            assert m["f_min_feasible"] == float(best > -0.08)
    for metrics in row_metrics:  # the table: every target's optimum is the same in every run
        assert metrics["grid_best_fitness"]["std"] == 0.0 and set(metrics["f_min_feasible"]["values"]) <= {0.0, 1.0}
        assert {"grid_best_fitness", "grid_gap", "f_min_feasible"} <= set(metrics)


# ------------------------------------------------------------------ real runs: a spy on HAEA


def _spied_run(cfg, seed, monkeypatch, seeded=True):
    calls = []
    real = training.run_haea

    def spy(problem, spec, rng, **kw):
        res = real(problem, spec, rng, **kw)
        calls.append(
            {
                "seeded": kw.get("initial_population") is not None,
                "generations": int(res.generations),
                "met": bool(res.reached_f_min),
                "target": tuple(problem.target),
            }
        )
        return res

    monkeypatch.setattr(training, "run_haea", spy)
    proc = TrainingProcess.start(cfg, np.random.default_rng(seed), seeded=seeded)
    while not proc.done:
        proc.step()
    return proc, proc.finish(with_weights=False), calls


def test_seeded_run_diagnostics_against_the_searches_themselves(monkeypatch):
    cfg = config(**{"training.size": 10})
    proc, result, calls = _spied_run(cfg, 2, monkeypatch)
    m = result.metrics
    seeded = [c for c in calls if c["seeded"]]
    assert seeded, "the run must seed some searches"
    restarts = sum(
        after["generations"] for before, after in zip(calls, calls[1:]) if before["seeded"] and not before["met"]
    )
    total = sum(c["generations"] for c in calls)
    assert m["generations_seeded"] == pytest.approx(np.mean([c["generations"] for c in seeded]), abs=1e-12)
    assert m["seeded_success"] == pytest.approx(np.mean([c["met"] for c in seeded]), abs=1e-12)
    assert m["restart_share"] == pytest.approx(restarts / total, abs=1e-12)
    assert m["seeded_fraction"] == pytest.approx(len(seeded) / m["targets_tried"], abs=1e-12)
    c = proc.counters  # the counters' figures are the records' figures, bit for bit
    assert m["generations_mean"] == c.generations_sum / c.processed
    assert m["generations_mean"] == seeded_diagnostics(result.records["trained"], 5)["generations_mean"]
    # neighbour_jump_deg over the final training set, as the process holds it
    xy, cmds = proc.set_xy, proc.set_commands * cfg.robot.joint_limit
    jumps = []
    for i in range(len(xy)):
        d = np.hypot(*(xy - xy[i]).T)
        d[i] = np.inf
        jumps.append(np.abs(cmds[i] - cmds[int(np.argmin(d))]).sum())
    assert m["neighbour_jump_deg"] == pytest.approx(float(np.mean(jumps)), rel=1e-9)
    # the grid: each record's optimum by brute force
    gaps, feasible = [], {}
    for r in result.records["trained"]:
        best, _, _ = _grid_brute_force(cfg, (r["x"], r["y"]))
        gaps.append(best - r["haea_fitness"])
        feasible[(r["x"], r["y"])] = best > cfg.haea.f_min
    assert min(gaps) >= 0.0
    assert m["grid_gap"] == pytest.approx(np.mean(gaps), abs=1e-12)
    assert m["f_min_feasible"] == pytest.approx(np.mean(list(feasible.values())), abs=1e-12)


def test_a_real_run_whose_seeded_searches_all_succeed(monkeypatch):
    # D = 1: a seeded search gets the full G, and a lenient f_min is met by every one of them
    cfg = config(**{"seeded.D": 1, "haea.f_min": -0.2, "training.size": 10})
    _, result, calls = _spied_run(cfg, 0, monkeypatch)
    seeded = [c for c in calls if c["seeded"]]
    assert seeded and all(c["met"] for c in seeded) and sum(c["generations"] for c in calls) > 0
    assert result.metrics["restart_share"] == 0.0 and result.metrics["seeded_success"] == 1.0


def test_plain_runs_report_neighbour_jump_but_not_the_seeded_figures():
    result = run_training(config(**{"network.structure": "independent"}), np.random.default_rng(1))
    assert "neighbour_jump_deg" in result.metrics and "grid_gap" in result.metrics
    assert not {"generations_seeded", "restart_share", "seeded_fraction"} & set(result.metrics)


# ------------------------------------------------------------------ stored results without the diagnostics


def test_summaries_of_stored_results_lacking_the_diagnostics_derive_them():
    from motionlearn.study.runner import run_experiment

    spec = ExperimentSpec(
        protocol="nn-seeded", runs=2, seed=4, set={k: v for k, v in TINY.items() if k != "network.structure"}
    )
    outcome = run_experiment(spec, workers=1)
    old = {
        key: dataclasses.replace(
            res, metrics={k: v for k, v in res.metrics.items() if k not in (*NEW_METRICS, "generations_seeded")}
        )
        for key, res in outcome.results.items()
    }
    assert all("restart_share" not in r.metrics for r in old.values())
    derived = summarize(spec, old, outcome.cells)
    assert derived == outcome.summary
    for name in (
        "generations_seeded",
        "seeded_success",
        "restart_share",
        "neighbour_jump_deg",
        "grid_gap",
        "f_min_feasible",
    ):
        assert name in outcome.summary["metrics"] and outcome.summary["rows"][0]["metrics"][name]["n"] == 2
    # the same pure function, called directly on the stored records and the cell's config
    (_key, res), cfg = next(iter(outcome.results.items())), outcome.cells[0].config
    direct = training_diagnostics(cfg, res.records["trained"], seeded=True)
    assert all(res.metrics[k] == v or (math.isnan(v) and math.isnan(res.metrics[k])) for k, v in direct.items())


def test_tables_name_the_metrics_as_model_md_does():
    assert PROTOCOLS["nn-seeded"].metrics[:5] == (
        "generations_seeded",
        "generations_mean",
        "seeded_fraction",
        "seeded_success",
        "restart_share",
    )
    for name in ("nn-independent", "nn-dependent", "nn-seeded"):
        assert "neighbour_jump_deg" in PROTOCOLS[name].metrics
    for name in ("haea-robots", "nn-seeded"):
        assert {"grid_gap", "f_min_feasible"} <= set(PROTOCOLS[name].metrics)


# ------------------------------------------------------------------ the V_m and T_mmax readings


def test_vision_below_the_reach_is_refused_naming_the_field():
    with pytest.raises(SpecError) as err:
        apply_overrides(RunConfig(), {"robot.vision": 200})
    assert err.value.path == "robot.vision" and "below the arm's reach 240" in err.value.message
    assert apply_overrides(RunConfig(), {"robot.joints": 2, "robot.vision": 240}).robot.vision_distance == 240


def test_full_range_reading_halves_the_normalized_movement():
    target = (90.0, 60.0)
    genomes = np.random.default_rng(0).integers(0, 2, (50, 15), dtype=np.uint8)
    # joint-limit is the named alternative (the default until MODEL.md section 2 made full-range the default)
    limit = ReachProblem(apply_overrides(RunConfig(), {"fitness.t_mmax": "joint-limit"}), target).details(genomes)
    full_cfg = RunConfig()
    assert full_cfg.fitness.t_mmax == "full-range"
    full = ReachProblem(full_cfg, target).details(genomes)
    assert np.allclose(full["T_n"], limit["T_n"] / 2, rtol=1e-15, atol=0)
    assert np.array_equal(full["d_T"], limit["d_T"])
    assert np.allclose(full["fitness"], -(0.9 * full["d_n"] + 0.1 * full["T_m"] / 720.0), rtol=1e-14)
    assert np.allclose(ReachProblem(full_cfg, target).evaluate_reference(genomes[:8]), full["fitness"][:8], rtol=1e-12)
