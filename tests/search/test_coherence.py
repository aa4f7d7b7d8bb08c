"""The model-free coherent teachers (MODEL.md section 7, ``nn-coherent``) against brute force on a small grid.

Every genome of a 2-joint, 4-bit arm is scored by ``ReachProblem.evaluate_reference`` (the per-genome pure-Python
simulation); the teachers' choices, the climb's end and the archive's contents are checked against that table.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from motionlearn.search.coherence import (
    Archive,
    ArchiveTeacher,
    DescentTeacher,
    RefineTeacher,
    _CoherenceTerm,
    climb,
    make_teacher,
    refine_population,
)
from motionlearn.search.fitness import ReachProblem, codes_from_commands, genomes_from_codes
from motionlearn.search.haea import run_haea
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import apply_overrides
from motionlearn.learning.training import run_training

SMALL = {
    "robot.joints": 2,
    "haea.bits": 4,
    "network.hidden": [4, 4],
    "training.size": 8,
    "training.test_targets": 10,
    "haea.f_min": -0.2,
}
TARGET = (95.0, 60.0)


def small(**extra) -> RunConfig:
    return apply_overrides(RunConfig(), {**SMALL, **extra})


_TABLE: dict = {}


def table(cfg: RunConfig, target=TARGET):
    """{codes tuple: reference fitness} and the commands (degrees) of every code pair, by the reference path."""
    key = (cfg.model_dump_json(), target)
    if key not in _TABLE:
        n, b = cfg.robot.joints, cfg.haea.bits
        codes = np.array(list(itertools.product(range(2**b), repeat=n)))
        fitness = ReachProblem(cfg, target, evaluation="simulate").evaluate_reference(genomes_from_codes(codes, b))
        step = 2 * cfg.robot.joint_limit / (2**b - 1)
        _TABLE[key] = (
            {tuple(c): float(f) for c, f in zip(codes, fitness)},
            codes,
            -cfg.robot.joint_limit + codes * step,
            fitness,
        )
    return _TABLE[key]


def steepest_ascent_reference(scores: dict, start, top: int, max_steps: int, pairs: bool = False):
    """A second implementation of the climb over the brute-force table: plain loops, same tie rule (the first
    fittest in the order: one joint down, up; then, with pairs, joints i < j by (-1 -1, -1 +1, +1 -1, +1 +1))."""
    here = tuple(int(c) for c in start)
    n = len(here)
    moves = [{j: d} for j in range(n) for d in (-1, 1)]
    if pairs:
        moves += [{i: a, j: b} for i in range(n) for j in range(i + 1, n) for a in (-1, 1) for b in (-1, 1)]
    for _ in range(max_steps):
        best, best_fit = None, scores[here]
        for move in moves:
            c = list(here)
            for j, d in move.items():
                c[j] += d
            if all(0 <= x <= top for x in c) and scores[tuple(c)] > best_fit:
                best, best_fit = tuple(c), scores[tuple(c)]
        if best is None:
            return here
        here = best
    return here


@pytest.mark.parametrize("start", [(0, 0), (15, 15), (3, 12), (8, 7), (15, 0)])
def test_climb_ends_where_a_second_implementation_does_at_a_local_optimum(start):
    cfg = small()
    scores, _, _, _ = table(cfg)
    problem = ReachProblem(cfg, TARGET, evaluation="simulate")
    end = tuple(int(c) for c in climb(problem, np.array(start), max_steps=100))
    assert end == steepest_ascent_reference(scores, start, 15, 100)
    for j in range(2):  # a local optimum: no one-step move is strictly fitter
        for step in (-1, 1):
            c = list(end)
            c[j] += step
            if 0 <= c[j] <= 15:
                assert scores[tuple(c)] <= scores[end] + 1e-12
    assert scores[end] >= scores[tuple(start)]


def test_the_ridge_climb_ends_where_a_second_implementation_does_and_goes_past_single_joint_optima():
    """neighbour-ridge's climb (pairs of joints moved at once as well) against the plain-loop reference, from
    every code of the 2-DOF grid: the same end, a local optimum of the pair moves too; from some starts the
    single-joint climb stops on a ridge that the pair moves follow further up."""
    cfg = small()
    scores, _, _, _ = table(cfg)
    problem = ReachProblem(cfg, TARGET, evaluation="simulate")
    further = 0
    for start in scores:
        end = tuple(int(c) for c in climb(problem, np.array(start), max_steps=100, pairs=True))
        assert end == steepest_ascent_reference(scores, start, 15, 100, pairs=True), start
        for a in (-1, 0, 1):
            for b in (-1, 0, 1):
                c = (end[0] + a, end[1] + b)
                if 0 <= min(c) and max(c) <= 15:
                    assert scores[c] <= scores[end] + 1e-12
        single = steepest_ascent_reference(scores, start, 15, 100)
        further += scores[end] > scores[single] + 1e-12
    assert further > 0


def test_climb_stops_after_max_steps():
    cfg = small()
    scores, _, _, _ = table(cfg)
    problem = ReachProblem(cfg, TARGET, evaluation="simulate")
    start = next(
        s for s in scores if sum(abs(a - b) for a, b in zip(steepest_ascent_reference(scores, s, 15, 100), s)) >= 2
    )
    full = steepest_ascent_reference(scores, start, 15, 100)
    one = tuple(int(c) for c in climb(problem, np.array(start), max_steps=1))  # a climb of two moves or more
    assert one == steepest_ascent_reference(scores, start, 15, 1)
    assert sum(abs(a - b) for a, b in zip(one, start)) == 1 and one != full


def test_the_archive_keeps_every_evaluation_once_with_its_fitness():
    cfg = small()
    scores, _, _, _ = table(cfg)
    archive = Archive(ReachProblem(cfg, TARGET, evaluation="simulate"))
    first = genomes_from_codes(np.array([[1, 2], [3, 4], [1, 2]]), 4)
    archive.evaluate(first)
    archive.evaluate(genomes_from_codes(np.array([[3, 4], [5, 6]]), 4))
    assert archive.count == 5
    genomes, fitness = archive.distinct()
    assert np.array_equal(genomes, genomes_from_codes(np.array([[1, 2], [3, 4], [5, 6]]), 4))
    np.testing.assert_allclose(fitness, [scores[(1, 2)], scores[(3, 4)], scores[(5, 6)]], atol=1e-12)
    assert archive.bits == 4 and archive.arm is archive.inner.arm


def _index(codes, genome, bits=4):
    value = genome.reshape(-1, bits) @ (2 ** np.arange(bits - 1, -1, -1))
    return int(np.flatnonzero((codes == value).all(axis=1))[0])


def _qualifies_and_is_nearest(cfg, pool, chosen, neighbour, tolerance, f_min):
    """``chosen`` (a genome) is in ``pool`` (table indices), meets the bound over the pool, and no qualifying
    pool member is nearer the neighbour's commands."""
    _, codes, commands, fitness = table(cfg)
    k = _index(codes, chosen)
    assert k in pool
    best = fitness[pool].max()
    bound = max(f_min, best - tolerance) if f_min is not None and best >= f_min else best - tolerance
    ok = [i for i in pool if fitness[i] >= bound - 1e-12]
    assert k in ok
    distance = np.abs(commands - neighbour).sum(axis=1)
    assert distance[k] <= min(distance[i] for i in ok) + 1e-9


@pytest.mark.parametrize("neighbour", [(-120.0, 120.0), (40.0, -60.0)])
def test_the_archive_teacher_chooses_among_every_genome_haea_evaluated(neighbour):
    cfg = small(**{"haea.f_min": None, "haea.generations": 4, "haea.population": 10})
    _, codes, _, _ = table(cfg)
    archive = Archive(ReachProblem(cfg, TARGET, evaluation="simulate"))
    result = run_haea(archive, cfg.haea, np.random.default_rng(5))
    genomes, _ = archive.distinct()
    pool = sorted({_index(codes, g) for g in genomes})
    assert len(pool) > len({tuple(g) for g in result.population})  # more than the final population
    teacher = ArchiveTeacher(f_min=None, tolerance=0.05)
    chosen = teacher.answer(archive, result, np.array(neighbour))
    _qualifies_and_is_nearest(cfg, pool, chosen, np.array(neighbour), 0.05, None)
    assert np.array_equal(teacher.answer(archive, result, None), result.best_genome)


def test_the_refinement_starts_from_haea_and_the_neighbour_and_never_loses_haeas_best():
    cfg = small(**{"haea.f_min": -0.3, "haea.generations": 3, "haea.population": 6})
    _, codes, _, fitness = table(cfg)
    problem = ReachProblem(cfg, TARGET, evaluation="simulate")
    result = run_haea(problem, cfg.haea, np.random.default_rng(2))
    neighbour = np.array([-120.0, 120.0])
    pop = refine_population(result.best_genome, neighbour, 12, np.random.default_rng(0), problem)
    assert np.array_equal(pop[0], result.best_genome)
    assert _index(codes, pop[1]) == _index(codes, genomes_from_codes(np.array([[0, 15]]), 4)[0])
    flipped = (pop[2:] != pop[1]).sum(axis=1)
    assert flipped.max() <= pop.shape[1] and (flipped > 0).any()
    teacher = make_teacher(small(**{"training.teacher": "neighbour-refine", "haea.f_min": -0.3}))
    assert isinstance(teacher, RefineTeacher) and teacher.weight == 0 and not teacher.wraps
    chosen = teacher.answer(problem, result, neighbour, np.random.default_rng(1))
    assert fitness[_index(codes, chosen)] >= fitness[_index(codes, result.best_genome)] - 1e-12
    assert teacher.evaluations > 0
    with pytest.raises(ValueError, match="search stream"):
        teacher.answer(problem, result, neighbour, None)


def test_the_coherence_term_is_fitness_minus_the_weighted_normalized_command_distance():
    cfg = small()
    scores, _, _, _ = table(cfg)
    problem = ReachProblem(cfg, TARGET, evaluation="simulate")
    neighbour = np.array([10.0, -30.0])
    term = _CoherenceTerm(problem, neighbour, 0.2)
    codes = np.array([[0, 15], [7, 8], [12, 3]])
    got = term.evaluate(genomes_from_codes(codes, 4))
    step = 240.0 / 15
    for c, value in zip(codes, got):
        commands = -120.0 + c * step
        expected = scores[tuple(c)] - 0.2 * np.abs(commands - neighbour).sum() / (2 * 2 * 120.0)  # full range
        assert value == pytest.approx(expected, abs=1e-12)
    plain = _CoherenceTerm(problem, None, 0.2).evaluate(genomes_from_codes(codes, 4))
    np.testing.assert_allclose(plain, [scores[tuple(c)] for c in codes], atol=1e-12)


def test_the_descent_teacher_climbs_from_both_starts_and_chooses_over_the_archive():
    cfg = small(**{"haea.f_min": None, "haea.generations": 2, "haea.population": 6})
    scores, codes, _, _ = table(cfg)
    archive = Archive(ReachProblem(cfg, TARGET, evaluation="simulate"))
    result = run_haea(archive, cfg.haea, np.random.default_rng(9))
    neighbour = np.array([-104.0, 88.0])
    teacher = DescentTeacher(f_min=None, tolerance=0.01, max_steps=100)
    chosen = teacher.answer(archive, result, neighbour)
    genomes, _ = archive.distinct()
    pool = sorted({_index(codes, g) for g in genomes})
    _qualifies_and_is_nearest(cfg, pool, chosen, neighbour, 0.01, None)
    start = tuple(codes_from_commands(neighbour[None, :], 4, 120.0)[0])
    end = steepest_ascent_reference(scores, start, 15, 100)  # the neighbour's climb's end was evaluated
    assert _index(codes, genomes_from_codes(np.array([end]), 4)[0]) in pool
    assert teacher.evaluations == archive.count - result.evaluations


@pytest.mark.parametrize(
    "name",
    [
        "archive",
        "neighbour-refine",
        "neighbour-refine-archive",
        "coherence-term",
        "neighbour-descent",
        "neighbour-ridge",
    ],
)
def test_a_run_with_each_model_free_teacher_is_reproducible_and_records_its_answers(name):
    cfg = small(**{"training.teacher": name, "network.structure": "dependent"})
    one = run_training(cfg, np.random.default_rng(11), seeded=True)
    two = run_training(cfg, np.random.default_rng(11), seeded=True)
    assert one.records == two.records and one.metrics == two.metrics
    trained = one.records["trained"]
    assert trained and all("teacher_fitness" in r for r in trained)
    if name != "archive":
        assert any(r.get("teacher_evaluations", 0) > 0 for r in trained)
    scores, _, commands, _ = table(cfg, (trained[0]["x"], trained[0]["y"]))
    chosen = np.array(trained[0]["commands"])
    k = int(np.argmin(np.abs(commands - chosen).sum(axis=1)))
    assert trained[0]["teacher_fitness"] == pytest.approx(list(scores.values())[k], abs=1e-12)


def test_nn_coherent_haea_cell_is_nn_seeded_and_the_coherent_cell_shares_its_targets():
    import json

    from motionlearn.study.experiment import execute_run, plan
    from motionlearn.study.protocols.coherent import COHERENT_TEACHER
    from motionlearn.core.spec import ExperimentSpec

    tiny = {"training.size": 3, "training.test_targets": 4, "network.max_iterations": 300}
    coherent = ExperimentSpec(protocol="nn-coherent", runs=1, seed=6, set=tiny)
    seeded = ExperimentSpec(protocol="nn-seeded", runs=1, seed=6, set=tiny)
    cells = plan(coherent)
    assert [(c.config.robot.joints, c.config.training.teacher) for c in cells] == [
        (j, t) for j in (2, 3, 4) for t in ("haea", COHERENT_TEACHER)
    ]
    base, twin = execute_run(coherent, 0, 0, cells=cells), execute_run(seeded, 0, 0)
    assert json.dumps(base.metrics, sort_keys=True) == json.dumps(twin.metrics, sort_keys=True)  # NaN alike
    assert base.artifacts["weights"] == twin.artifacts["weights"]
    assert "teacher_gain" not in base.metrics
    other = execute_run(coherent, 1, 0, cells=cells)
    assert [(r["x"], r["y"]) for r in other.records["tested"]] == [(r["x"], r["y"]) for r in base.records["tested"]]
    assert other.records["trained"][0]["x"] == base.records["trained"][0]["x"]
    gains = [r["teacher_fitness"] - r["haea_fitness"] for r in other.records["trained"]]
    assert other.metrics["teacher_gain"] == pytest.approx(np.mean(gains), abs=1e-12)


def test_the_jump_figure_pairs_each_sample_with_its_nearest_neighbour(tmp_path):
    import json

    from PIL import Image

    from motionlearn.learning.diagnostics import neighbour_jump_deg, sample_jumps
    from motionlearn.study.experiment import plan
    from motionlearn.study.protocols.nn import _figure_jumps
    from motionlearn.core.results import RunResult
    from motionlearn.core.spec import ExperimentSpec

    trained = [
        {"x": 0.0, "y": 0.0, "commands": [0.0, 10.0], "outcome": "accepted"},
        {"x": 1.0, "y": 0.0, "commands": [30.0, -10.0], "outcome": "accepted"},
        {"x": 9.0, "y": 0.0, "commands": [100.0, 0.0], "outcome": "accepted"},
        {"x": 0.5, "y": 0.0, "commands": [90.0, 90.0], "outcome": "failed"},
    ]
    mine, theirs = sample_jumps(trained)
    # nearest by target position: 0 <-> 1 (1 mu), 2 -> 1 (8 mu); the failed sample is not in the set
    np.testing.assert_array_equal(theirs, [[30.0, -10.0], [0.0, 10.0], [30.0, -10.0]])
    assert neighbour_jump_deg(trained) == pytest.approx((50 + 50 + 80) / 3)
    cell = plan(ExperimentSpec(protocol="nn-coherent", runs=1, set={"training.size": 3}))[0]
    runs = [
        (r, RunResult(metrics={"DT_m": dt}, records={"trained": trained})) for r, dt in ((0, 9.0), (1, 3.0), (2, 5.0))
    ]
    path = _figure_jumps(cell, runs, tmp_path, "nn-coherent")
    info = Image.open(path).info
    assert "run 2 (median of 3, DT_m 5.0 mu)" in info["Title"]
    labels = json.loads(info["Description"])["axes"]
    assert [a["xlabel"] for a in labels][:2] == ["nearest sample's q1 (deg)", "nearest sample's q2 (deg)"]
    assert _figure_jumps(cell, [(0, RunResult(metrics={}, records={"trained": trained[:1]}))], tmp_path, "x") is None
