"""The diagnostic teachers (MODEL.md section 6) against brute force over a small genome grid.

The references here enumerate the genomes with itertools and score them with ``ReachProblem.evaluate_reference``
(the per-genome pure-Python simulation), independently of ``teachers.grid_fitness``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from motionlearn.search.fitness import ReachProblem
from motionlearn.search.haea import run_haea
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import SpecError, apply_overrides
from motionlearn.search.coherence import make_teacher
from motionlearn.search.teachers import (
    GridCoherentTeacher,
    GridOptimalTeacher,
    HaeaCoherentTeacher,
    coherent_choice,
    grid_fitness,
)
from motionlearn.learning.training import run_training

SMALL = {"robot.joints": 2, "haea.bits": 3, "network.hidden": [4, 4], "training.size": 8, "training.test_targets": 10}


def small(**extra) -> RunConfig:
    return apply_overrides(RunConfig(), {**SMALL, **extra})


_BRUTE: dict = {}


def brute_force(cfg: RunConfig, target) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(genomes [M, L], commands in degrees [M, N], fitness [M]) of every genome, by the reference path."""
    key = (cfg.model_dump_json(), tuple(float(v) for v in target))
    if key not in _BRUTE:
        _BRUTE[key] = _brute_force(cfg, target)
    return _BRUTE[key]


def _brute_force(cfg: RunConfig, target) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    problem = ReachProblem(cfg, target, evaluation="simulate")
    n, b = cfg.robot.joints, cfg.haea.bits
    genomes = np.array(list(itertools.product((0, 1), repeat=n * b)), dtype=np.uint8)
    step = 2 * cfg.robot.joint_limit / (2**b - 1)
    values = genomes.reshape(-1, n, b) @ (2 ** np.arange(b - 1, -1, -1))
    commands = -cfg.robot.joint_limit + values * step
    return genomes, commands, problem.evaluate_reference(genomes)


def test_grid_fitness_is_every_genome_scored_by_the_reference():
    cfg = small()
    target = (95.0, 60.0)
    codes, fitness = grid_fitness(ReachProblem(cfg, target))
    genomes, _, reference = brute_force(cfg, target)
    assert codes.shape == (64, 2)
    np.testing.assert_allclose(fitness, reference, rtol=0, atol=1e-12)  # the same genome order


@pytest.mark.parametrize("target", [(95.0, 60.0), (-40.0, 120.0), (150.0, -5.0)])
def test_grid_optimal_is_the_brute_force_optimum(target):
    cfg = small()
    problem = ReachProblem(cfg, target)
    genomes, _, reference = brute_force(cfg, target)
    chosen = GridOptimalTeacher().answer(problem, None, None)
    assert np.array_equal(chosen, genomes[int(np.argmax(reference))])


@pytest.mark.parametrize("neighbour", [(-90.0, 45.0), (30.0, -100.0), (0.0, 0.0), (120.0, 120.0)])
@pytest.mark.parametrize("tolerance", [0.005, 0.1])
def test_grid_coherent_qualifies_and_no_qualifying_genome_is_nearer(neighbour, tolerance):
    cfg = small(**{"haea.f_min": -0.2, "haea.bits": 4})
    target = (95.0, 60.0)
    genomes, commands, reference = brute_force(cfg, target)
    teacher = GridCoherentTeacher(f_min=-0.2, tolerance=tolerance)
    chosen = teacher.answer(ReachProblem(cfg, target), None, np.array(neighbour))
    k = int(np.flatnonzero((genomes == chosen).all(axis=1))[0])
    bound = max(-0.2, reference.max() - tolerance)
    qualifying = np.flatnonzero(reference >= bound - 1e-12)
    assert reference[k] >= bound - 1e-12
    distance = np.abs(commands - np.array(neighbour)).sum(axis=1)
    assert distance[k] <= distance[qualifying].min() + 1e-9
    if tolerance == 0.1:  # a wide band: several genomes qualify, so the choice is a real one
        assert len(qualifying) > 1


def test_coherent_choice_bound_falls_back_below_f_min_and_breaks_ties():
    commands = np.array([[0.0], [10.0], [-10.0], [50.0]])
    fitness = np.array([-0.50, -0.502, -0.502, -0.501])
    # no genome reaches f_min = -0.1: the bound is best - tolerance, and [10] and [-10] tie on distance to [0]
    # with the same fitness: the first of them
    assert coherent_choice(commands, fitness, np.array([1.0]), -0.1, 0.005) == 0
    assert coherent_choice(commands, fitness, np.array([-20.0]), -0.1, 0.005) == 2
    assert coherent_choice(commands, fitness, np.array([0.0]) + 1000, -0.1, 0.005) == 3
    assert coherent_choice(commands[[1, 2]], fitness[[1, 2]], np.array([0.0]), None, 0.005) == 0
    # f_min above best - tolerance: only genomes at or over f_min qualify
    assert coherent_choice(commands, fitness, np.array([-20.0]), -0.5015, 0.005) == 0
    assert coherent_choice(commands, fitness, None, -0.1, 0.005) == 0


def test_haea_coherent_chooses_among_the_final_population():
    cfg = small(**{"haea.population": 12, "haea.f_min": None, "haea.generations": 3})
    target = (95.0, 60.0)
    problem = ReachProblem(cfg, target)
    result = run_haea(problem, cfg.haea, np.random.default_rng(4))
    teacher = HaeaCoherentTeacher(f_min=None, tolerance=0.05)
    assert np.array_equal(teacher.answer(problem, result, None), result.best_genome)
    neighbour = np.array([-120.0, 120.0])
    chosen = teacher.answer(problem, result, neighbour)
    members = [tuple(g) for g in result.population]
    assert tuple(chosen) in members
    _, commands, reference = brute_force(cfg, target)
    genomes = np.array(list(itertools.product((0, 1), repeat=6)), dtype=np.uint8)
    index = {tuple(g): i for i, g in enumerate(genomes)}
    pop = [index[m] for m in members]
    ok = [i for i in pop if reference[i] >= reference[pop].max() - 0.05 - 1e-12]
    k = index[tuple(chosen)]
    assert k in ok
    distance = np.abs(commands - neighbour).sum(axis=1)
    assert distance[k] == min(distance[i] for i in ok)


def test_a_run_with_the_grid_coherent_teacher_samples_what_brute_force_chooses():
    cfg = small(**{"training.teacher": "grid-coherent", "network.structure": "dependent"})
    result = run_training(cfg, np.random.default_rng(7), seeded=True)
    trained = result.records["trained"]
    in_set: list[dict] = []
    f_min = cfg.haea.f_min
    for record in trained:
        target = (record["x"], record["y"])
        genomes, commands, reference = brute_force(cfg, target)
        chosen = np.array(record["commands"])
        k = int(np.argmin(np.abs(commands - chosen).sum(axis=1)))
        assert np.abs(commands[k] - chosen).max() < 1e-9
        if not in_set:
            assert k == int(np.argmax(reference))
        else:
            xy = np.array([[r["x"], r["y"]] for r in in_set])
            near = in_set[int(np.argmin(np.hypot(*(xy - np.array(target)).T)))]
            bound = reference.max() - cfg.training.teacher_tolerance
            if reference.max() >= f_min:
                bound = max(f_min, bound)
            qualifying = np.flatnonzero(reference >= bound - 1e-12)
            distance = np.abs(commands - np.array(near["commands"])).sum(axis=1)
            assert k in qualifying and distance[k] <= distance[qualifying].min() + 1e-9
        assert record["teacher_fitness"] == pytest.approx(reference[k], abs=1e-12)
        if record["outcome"] == "accepted":
            in_set.append(record)
    assert result.metrics["TS_Total"] == len(in_set)


def test_teachers_leave_haea_alone():
    """HAEA runs as usual: on the new targets of the plain loop, its generations and fitness are the haea
    teacher's, whatever the samples (the search stream does not depend on them)."""
    base = run_training(small(), np.random.default_rng(3)).records["trained"]
    for name in ("grid-optimal", "grid-coherent", "haea-coherent"):
        other = run_training(small(**{"training.teacher": name}), np.random.default_rng(3)).records["trained"]
        new_base = [(r["x"], r["generations"], r["haea_fitness"]) for r in base if r["source"] == "new"]
        new_other = [(r["x"], r["generations"], r["haea_fitness"]) for r in other if r["source"] == "new"]
        assert new_base == new_other


def test_the_grid_teachers_are_refused_over_their_grid_limit():
    with pytest.raises((SpecError, ValueError), match="training.teacher"):
        apply_overrides(RunConfig(), {"robot.joints": 4, "haea.bits": 8, "training.teacher": "grid-coherent"})
    apply_overrides(RunConfig(), {"robot.joints": 4, "haea.bits": 5, "training.teacher": "grid-coherent"})
    apply_overrides(RunConfig(), {"robot.joints": 4, "haea.bits": 8, "training.teacher": "haea-coherent"})
    assert make_teacher(RunConfig()).name == "haea"
