"""haea-controller (MODEL.md section 7): the fuzzy controller's gain and speed-input scale per motor as HAEA genes.

Checked against independent references: the faithful ``ReachProblem`` (no gene: the same numbers bit for
bit), the batched simulator (the table equals simulating every candidate), the scalar pure-Python loop of
``sim.simulate_reference`` (one candidate, RK4 stages: final positions and movement times), the genome layout
written out by hand, and the stability bounds re-proven with the scalar loop at the corners of the ranges.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from motionlearn.search.controller_genes import (
    OSCILLATION_TOLERANCE,
    STABILITY_HORIZON,
    GeneReachProblem,
    check_stable,
    gene_values,
    stability_margins,
)
from motionlearn.study.experiment import execute_run, plan
from motionlearn.search.fitness import ReachProblem, genomes_from_codes
from motionlearn.study.protocols.controller import VARIANTS
from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.arm.sim import MOVEMENT_BAND, simulate_reference
from motionlearn.core.spec import ControllerSpec, ExperimentSpec, RunConfig, SimSpec
from motionlearn.core.paths import SpecError, apply_overrides

GENES = {"controller_genes.gain_bits": 4, "controller_genes.speed_bits": 3}


def config(joints: int = 3, **extra) -> RunConfig:
    return apply_overrides(RunConfig(), {"robot.joints": joints, "haea.bits": 5, **extra})


def random_genomes(problem, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 2, size=(n, problem.genome_length), dtype=np.uint8)


@pytest.mark.parametrize("joints", [2, 3])
@pytest.mark.parametrize("evaluation", ["table", "simulate"])
def test_no_gene_is_the_faithful_problem_bit_for_bit(joints, evaluation):
    cfg = config(joints)
    target = np.array([60.0, 70.0])
    genes, faithful = GeneReachProblem(cfg, target, evaluation), ReachProblem(cfg, target, evaluation)
    assert genes.genome_length == faithful.genome_length == joints * 5
    genomes = random_genomes(genes, 300)
    assert genes.evaluate(genomes).tobytes() == faithful.evaluate(genomes).tobytes()


@pytest.mark.parametrize(
    "extra", [GENES, {**GENES, "controller_genes.time_weight": 0.3}, {"controller_genes.speed_bits": 2}]
)
def test_the_table_is_simulating_every_candidate(extra):
    cfg = config(3, **extra)
    target = np.array([-40.0, 120.0])
    table, simulate = GeneReachProblem(cfg, target, "table"), GeneReachProblem(cfg, target, "simulate")
    genomes = random_genomes(table, 64, seed=1)
    a, b = table.details(genomes), simulate.details(genomes)
    for key in ("fitness", "achieved", "movement_time", "gains", "speeds", "d_T"):
        assert np.asarray(a[key]).tobytes() == np.asarray(b[key]).tobytes(), key


def test_the_genome_layout_by_hand():
    cfg = config(2, **GENES)
    problem = GeneReachProblem(cfg, [50.0, 50.0])
    assert problem.genome_length == 2 * (5 + 4 + 3)
    commands, gains, speeds = [3, 30], [0, 15], [7, 2]
    genome = np.concatenate([genomes_from_codes(np.array(c), b) for c, b in ((commands, 5), (gains, 4), (speeds, 3))])
    d = problem.details(genome[None, :])
    assert np.allclose(d["commands"][0], [-120 + 3 * 240 / 31, -120 + 30 * 240 / 31], rtol=0, atol=1e-12)
    assert np.allclose(d["gains"][0], [0.05, 2.0], rtol=0, atol=1e-15)
    assert np.allclose(d["speeds"][0], [4.0, 0.5 + 2 * 3.5 / 7], rtol=0, atol=1e-15)


def test_positions_and_movement_times_against_the_scalar_loop():
    cfg = config(3, **GENES)
    target = np.array([30.0, 150.0])
    problem = GeneReachProblem(cfg, target)
    d = problem.details(random_genomes(problem, 6, seed=2))
    dt = cfg.sim.dt
    for i in range(6):
        refs = d["commands"][i] / cfg.robot.joint_limit
        times = []
        for j in range(3):
            controller = ControllerSpec(gain=float(d["gains"][i, j]), speed_scale=float(d["speeds"][i, j]))
            path = simulate_reference([float(refs[j])], cfg.robot.plant, controller, cfg.sim, trajectory=True)[0]
            assert path[-1] * cfg.robot.joint_limit == pytest.approx(d["achieved"][i, j], abs=1e-9)
            outside = [k for k, y in enumerate(path) if abs(y - refs[j]) > MOVEMENT_BAND]
            times.append(min(outside[-1] + 1, len(path) - 1) * dt if outside else 0.0)
        assert d["movement_time"][i] == pytest.approx(max(times), abs=dt + 1e-12)  # one step of rounding at the edge


def test_the_time_weight_is_subtracted_exactly():
    base, timed = config(2, **GENES), config(2, **GENES, **{"controller_genes.time_weight": 0.25})
    target = np.array([100.0, 20.0])
    p, q = GeneReachProblem(base, target), GeneReachProblem(timed, target)
    genomes = random_genomes(p, 50, seed=3)
    a, b = p.details(genomes), q.details(genomes)
    assert np.array_equal(b["fitness"], a["fitness"] - 0.25 * (a["movement_time"] / base.sim.t))
    assert np.array_equal(a["fitness"], -(0.9 * a["d_n"] + (1.0 - 0.9) * a["T_n"]))  # the source's fitness


def test_the_default_gene_ranges_are_stable_and_the_proof_holds_at_their_corners():
    cfg = config(3, **GENES)
    check_stable(cfg)  # every one of the 16 x 8 x 32 combinations, batched
    margins = stability_margins(cfg)
    assert margins["max_offset"] <= 0.02 and margins["max_swing"] <= OSCILLATION_TOLERANCE
    assert 0 < margins["slowest_settling"] < STABILITY_HORIZON
    # an independent check with the scalar loop: each corner of the box, the largest and the smallest command
    gains, speeds = gene_values(cfg.controller_genes, 0.175, 1.0)
    long = SimSpec(t=STABILITY_HORIZON, dt=cfg.sim.dt)
    for gain in (gains[0], gains[-1]):
        for speed in (speeds[0], speeds[-1]):
            for ref in (1.0, 1 / 31):
                path = np.array(
                    simulate_reference(
                        [ref], cfg.robot.plant, ControllerSpec(gain=gain, speed_scale=speed), long, trajectory=True
                    )[0]
                )
                tail = path[-len(path) // 4 :]
                assert np.abs(tail - ref).max() <= 0.02 * ref, (gain, speed, ref)
                assert tail.max() - tail.min() <= OSCILLATION_TOLERANCE * ref, (gain, speed, ref)


@pytest.mark.parametrize(
    "extra, field",
    [
        ({"controller_genes.gain_bits": 2, "controller_genes.gain_range": [3.0, 50.0]}, "controller_genes.gain_range"),
        ({**GENES, "controller_genes.speed_range": [10.0, 40.0]}, "controller_genes.speed_range"),
        (
            {"controller_genes.speed_bits": 2, "controller_genes.speed_range": [0.05, 0.2]},
            "controller_genes.speed_range",
        ),
    ],
)
def test_an_unstable_gene_range_is_refused_before_any_work(extra, field):
    with pytest.raises(SpecError) as err:
        plan(ExperimentSpec(protocol="haea-controller", runs=1, set=extra))
    assert err.value.path == field
    assert "not every gene value is stable" in err.value.message
    # the limit cycle is real: the worst named pair keeps swinging in the scalar loop too
    cfg = config(3, **extra)
    m = stability_margins(cfg)
    path = np.array(
        simulate_reference(
            [1.0],
            cfg.robot.plant,
            ControllerSpec(gain=m["worst_gain"], speed_scale=m["worst_speed"]),
            SimSpec(t=STABILITY_HORIZON, dt=0.01),
            trajectory=True,
        )[0]
    )
    tail = path[-len(path) // 4 :]
    assert tail.max() - tail.min() > 10 * OSCILLATION_TOLERANCE or np.abs(tail - 1.0).max() > 0.02


@pytest.mark.parametrize(
    "sets, field",
    [
        ({"controller_genes.gain_range": [2.0, 0.5]}, "controller_genes.gain_range"),
        ({"controller_genes.speed_range": [1.0, 1.0]}, "controller_genes.speed_range"),
        ({"controller_genes.gain_bits": 9}, "controller_genes.gain_bits"),
        ({"controller_genes.time_weight": 1.5}, "controller_genes.time_weight"),
        ({"controller.speed_scale": 0}, "controller.speed_scale"),
        ({"controller_genes.gain_bits": 8, "controller_genes.speed_bits": 8}, "controller_genes"),
    ],
)
def test_bad_gene_fields_are_named(sets, field):
    with pytest.raises(SpecError) as err:
        plan(ExperimentSpec(protocol="haea-controller", runs=1, set=sets))
    assert err.value.path.removeprefix("set.") == field, err.value  # the spec's own fields come as set.<path>


def test_the_fixed_cell_is_haea_robots_and_the_cells_share_targets():
    controller = ExperimentSpec(protocol="haea-controller", runs=2, seed=4, set={"targets.count": 4})
    robots = ExperimentSpec(protocol="haea-robots", runs=2, seed=4, set={"targets.count": 4})
    cells, robot_cells = plan(controller), plan(robots)
    assert len(cells) == 3 * len(VARIANTS) and PROTOCOLS["haea-controller"].source_study is False
    for joints in (2, 3):
        fixed = next(c for c in cells if c.config.robot.joints == joints and not c.config.controller_genes.gain_bits)
        twin = next(c for c in robot_cells if c.config.robot.joints == joints)
        mine, theirs = (
            execute_run(controller, fixed.index, 1, cells=cells),
            execute_run(robots, twin.index, 1, cells=robot_cells),
        )
        for key in ("best_fitness", "distance", "generations"):
            assert mine.metrics[key] == theirs.metrics[key]
        assert mine.records["best"][2]["genome"] == theirs.records["best"][2]["genome"]
        assert mine.metrics["gain_mean"] == pytest.approx(0.175) and mine.metrics["speed_scale_mean"] == 1.0
        evolved = next(c for c in cells if c.config.robot.joints == joints and c.config.controller_genes.speed_bits)
        other = execute_run(controller, evolved.index, 1, cells=cells)
        assert [(r["x"], r["y"]) for r in other.records["best"]] == [(r["x"], r["y"]) for r in mine.records["best"]]
        assert all(len(r["gains"]) == joints and len(r["speed_scales"]) == joints for r in other.records["best"])
        assert all(math.isfinite(v) for v in other.metrics.values())


def test_the_replay_uses_the_recorded_gains():
    from motionlearn.study.replay import replay

    spec = ExperimentSpec(protocol="haea-controller", runs=1, seed=2, set={"targets.count": 2})
    cells = plan(spec)
    cell = next(c for c in cells if c.config.controller_genes.speed_bits and c.config.robot.joints == 2)
    result = execute_run(spec, cell.index, 0, cells=cells)
    answer = result.records["best"][0]
    body = replay(cell.config, target=[answer["x"], answer["y"]], recorded=lambda: result.records["best"])
    assert body["source"] == "record"
    assert body["controller"] == {"gains": answer["gains"], "speed_scales": answer["speed_scales"]}
    assert body["d_T"] == pytest.approx(answer["distance"], abs=1e-9)
