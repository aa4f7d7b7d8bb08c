"""Genome decoding and the fitness, by hand and against the scalar reference loop."""

import numpy as np
import pytest

from motionlearn.arm.kinematics import Arm
from motionlearn.search.fitness import (
    ReachProblem,
    movement_max,
    codes_from_commands,
    codes_from_genomes,
    decode,
    fitness_terms,
    genomes_from_codes,
    genomes_from_commands,
)
from motionlearn.core.spec import HaeaSpec, Plant, RobotSpec, RunConfig


def bits(text):
    return np.array([int(c) for c in text.replace(" ", "")], dtype=np.uint8)


def test_model_decoding_example():
    genome = bits("01110100 10111011 10100110")
    np.testing.assert_array_equal(codes_from_genomes(genome, 3, 8), [116, 187, 166])
    np.testing.assert_allclose(decode(genome, 3, 8, 120.0), [-10.82, 56.00, 36.23], atol=0.01)


def test_decoding_ends_and_batches():
    g = np.array([[0] * 5 + [1] * 5, [1, 0, 0, 0, 0, 0, 0, 0, 0, 1]], dtype=np.uint8)
    np.testing.assert_array_equal(codes_from_genomes(g, 2, 5), [[0, 31], [16, 1]])
    np.testing.assert_allclose(decode(g, 2, 5, 120.0), [[-120, 120], [-120 + 16 * 240 / 31, -120 + 240 / 31]])
    with pytest.raises(ValueError):
        codes_from_genomes(g, 3, 5)


def test_genome_round_trips():
    rng = np.random.default_rng(4)
    for b in (1, 3, 5, 8, 12):
        codes = rng.integers(0, 2**b, (6, 4))
        g = genomes_from_codes(codes, b)
        assert g.dtype == np.uint8 and g.shape == (6, 4 * b) and set(np.unique(g)) <= {0, 1}
        np.testing.assert_array_equal(codes_from_genomes(g, 4, b), codes)
        commands = decode(g, 4, b, 120.0)
        np.testing.assert_array_equal(genomes_from_commands(commands, b, 120.0), g)


def test_nearest_code_and_clipping():
    step = 240 / 31
    cmds = np.array([-500.0, -120.0, -120 + 0.49 * step, -120 + 0.51 * step, 0.0, 119.0, 300.0])
    # 0 degrees lies halfway between codes 15 and 16 (-3.87 and +3.87): ties go to the even code
    np.testing.assert_array_equal(codes_from_commands(cmds, 5, 120.0), [0, 0, 0, 1, 16, 31, 31])


def test_fitness_by_hand():
    arm = Arm((80.0, 80.0), 120.0, 160.0)
    # T_mmax by default the motors' full ranges, 2 x 240 = 480 degrees (MODEL.md section 2); the joint-limit
    # reading (the default before 2026-12-24) 2 x 120 = 240.
    assert movement_max(arm) == 480.0 and movement_max(arm, "joint-limit") == 240.0
    # End point (80, 80) exactly on the target; T_n = 90 / 480 (90 / 240 under the joint-limit reading).
    t = fitness_terms(np.array([0.0, 90.0]), np.array([0.0, 90.0]), np.array([80.0, 80.0]), arm, 0.9)
    assert t["d_T"] == pytest.approx(0.0, abs=1e-12)
    assert t["T_n"] == pytest.approx(0.1875)
    assert t["fitness"] == pytest.approx(-0.1 * 0.1875)
    old = fitness_terms(np.array([0.0, 90.0]), np.array([0.0, 90.0]), np.array([80.0, 80.0]), arm, 0.9, t_mmax=240.0)
    assert old["T_n"] == pytest.approx(0.375) and old["fitness"] == pytest.approx(-0.1 * 0.375)
    # Commands (60, -30), achieved (60, -30): |A_p| = 160 cos 15 deg; target at the origin.
    t = fitness_terms(np.array([60.0, -30.0]), np.array([60.0, -30.0]), np.zeros(2), arm, 0.9)
    d = 160 * np.cos(np.radians(15))
    assert t["d_T"] == pytest.approx(d, rel=1e-12)
    assert t["d_n"] == pytest.approx(d / 160)
    assert t["fitness"] == pytest.approx(-(0.9 * d / 160 + 0.1 * 90 / 480), rel=1e-12)
    # Movement counts the commands, distance the achieved angles.
    t = fitness_terms(np.array([0.0, 0.0]), np.array([0.0, 90.0]), np.array([160.0, 0.0]), arm, 0.5)
    assert t["T_n"] == 0.0
    assert t["d_T"] == pytest.approx(np.hypot(80.0, 80.0))
    assert t["fitness"] == pytest.approx(-0.5 * np.hypot(80.0, 80.0) / 160)


def make_cfg(**haea):
    robot = RobotSpec(joints=3, plants=(Plant(), Plant(a1=5.0), Plant(num=9.0, a1=3.0, a0=9.0)))
    return RunConfig(robot=robot, haea=HaeaSpec(**haea))


def test_problem_table_equals_simulate_and_details():
    cfg = make_cfg(bits=6)
    target = np.array([120.0, 85.0])
    genomes = np.random.default_rng(9).integers(0, 2, (40, 18)).astype(np.uint8)
    table = ReachProblem(cfg, target)
    simulate = ReachProblem(cfg, target, evaluation="simulate")
    assert table.evaluation == "table" and table.genome_length == 18 and table.joints == 3 and table.bits == 6
    f_table = table.evaluate(genomes)
    assert f_table.shape == (40,) and f_table.dtype == np.float64
    assert np.array_equal(f_table, simulate.evaluate(genomes))
    details = table.details(genomes)
    assert np.array_equal(details["fitness"], f_table)
    assert np.array_equal(details["achieved"], simulate.details(genomes)["achieved"])
    np.testing.assert_array_equal(details["commands"], decode(genomes, 3, 6, 120.0))
    # achieved differs from commanded (4 s is not quite settled for the slower plants), but is close
    assert np.abs(details["achieved"] - details["commands"]).max() < 0.05 * 120
    assert table.evaluations == 40 * 2


def test_problem_equals_scalar_reference_loop():
    cfg = make_cfg(bits=5)
    problem = ReachProblem(cfg, np.array([-40.0, 150.0]), evaluation="simulate")
    genomes = np.random.default_rng(10).integers(0, 2, (6, 15)).astype(np.uint8)
    assert np.abs(problem.evaluate(genomes) - problem.evaluate_reference(genomes)).max() < 1e-12


def test_best_genome_reaches_a_reachable_target():
    """Sanity: over the exhaustive 3-bit grid (512 poses), the best one is near a target it can reach."""
    cfg = RunConfig(haea=HaeaSpec(bits=3))
    arm = Arm.from_spec(cfg.robot)
    grid = genomes_from_codes(np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3), 3)
    target = arm.forward(decode(grid[200], 3, 3, 120.0))
    d = ReachProblem(cfg, target).details(grid)
    assert 0 < d["d_T"][200] < 3.0  # close to, not exactly at, the commanded pose: the motor lags
    assert np.argmin(d["d_T"]) == 200


def test_large_batches_are_evaluated_in_blocks_without_changing_a_bit():
    problem = ReachProblem(RunConfig(), np.array([100.0, -60.0]))
    genomes = np.random.default_rng(12).integers(0, 2, (2, 20000, 15)).astype(np.uint8)
    fitness = problem.evaluate(genomes)
    assert fitness.shape == (2, 20000)
    assert np.array_equal(fitness, problem.details(genomes)["fitness"])
    assert np.array_equal(fitness[1, 123:130], problem.evaluate(genomes[1, 123:130]))
