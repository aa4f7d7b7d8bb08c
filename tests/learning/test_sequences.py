"""level2-sequence (MODEL.md section 7, level 2): movements from the pose the last one reached.

Checked against independent references: the plant's equilibrium (commanding the start pose moves nothing),
the scalar pure-Python loop of ``sim.simulate_reference`` from the same start, home as the source's start bit
for bit, a one-waypoint sequence against one haea-robots search, a two-waypoint sequence against its two
movements run by hand, and the shapes' geometry written out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from motionlearn.study.experiment import execute_run, plan, summarize
from motionlearn.report.study_report import markdown_table
from motionlearn.report.tables import summary_csv
from motionlearn.search.fitness import ReachProblem
from motionlearn.search.haea import run_haea
from motionlearn.learning.sequences import CIRCLE, LINE, execute_sequence, waypoints
from motionlearn.arm.sim import Simulator, simulate_reference
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.paths import SpecError, apply_overrides

HAEA = {"haea.generations": 20, "haea.population": 12, "haea.bits": 5, "haea.f_min": -0.08}


def config(joints: int = 3, **extra) -> RunConfig:
    return apply_overrides(RunConfig(), {"robot.joints": joints, **HAEA, **extra})


def test_commanding_the_start_pose_moves_nothing():
    cfg = config(3)
    start = np.array([35.0, -80.0, 110.0])
    sim = Simulator.from_config(cfg, start.tolist())
    traj = sim.trajectories(start / cfg.robot.joint_limit)
    assert np.abs(traj["y"] * cfg.robot.joint_limit - start).max() < 1e-9  # the plant's equilibrium
    assert np.abs(np.diff(traj["u"], axis=0)).max() < 1e-12  # the output holds it, unchanged


def test_movements_from_a_pose_equal_the_scalar_loop():
    cfg = config(3)
    rng = np.random.default_rng(5)
    limit = cfg.robot.joint_limit
    for _ in range(4):
        start, command = rng.uniform(-limit, limit, 3), rng.uniform(-limit, limit, 3)
        batched = Simulator.from_config(cfg, start.tolist()).final_angles(command)
        scalar = simulate_reference(
            (command / limit).tolist(), cfg.robot.plant, cfg.controller, cfg.sim, start=(start / limit).tolist()
        )
        assert np.allclose(batched, np.array(scalar) * limit, rtol=0, atol=1e-9)


def test_home_is_the_sources_start_bit_for_bit():
    cfg = config(2)
    ref = np.random.default_rng(1).uniform(-1, 1, size=(50, 2))
    home = Simulator.from_config(cfg).final_positions(ref)
    zero = Simulator.from_config(cfg, [0.0, 0.0]).final_positions(ref)
    assert home.tobytes() == zero.tobytes()


@pytest.mark.parametrize("joints", [2, 3])
def test_the_search_from_a_pose_table_simulation_and_reference_agree(joints):
    cfg = config(joints)
    start = np.linspace(-60.0, 90.0, joints)
    target = np.array([70.0, 90.0])
    table = ReachProblem(cfg, target, "table", start_deg=start)
    simulate = ReachProblem(cfg, target, "simulate", start_deg=start)
    genomes = np.random.default_rng(2).integers(0, 2, size=(40, table.genome_length), dtype=np.uint8)
    assert table.evaluate(genomes).tobytes() == simulate.evaluate(genomes).tobytes()
    assert np.allclose(table.evaluate(genomes), table.evaluate_reference(genomes), rtol=0, atol=1e-9)
    d = table.details(genomes)
    assert np.array_equal(d["T_m"], np.abs(d["commands"] - start).sum(axis=-1))  # the angle each motor turns


def test_a_one_waypoint_sequence_is_one_haea_robots_search():
    cfg = config(3)
    target = np.array([-50.0, 140.0])
    problem = ReachProblem(cfg, target)
    result = run_haea(problem, cfg.haea, np.random.default_rng(11))
    d = problem.details(result.best_genome[None, :])
    (move,) = execute_sequence(cfg, target[None, :], np.random.default_rng(11))
    assert move.commands_deg.tolist() == d["commands"][0].tolist()
    assert move.best_fitness == result.best_fitness and move.generations == result.generations
    assert move.distance == d["d_T"][0] and move.start_deg.tolist() == [0.0, 0.0, 0.0]


def test_the_second_movement_starts_where_the_first_ended():
    cfg = config(2)
    points = np.array([[120.0, 40.0], [60.0, 110.0]])
    both = execute_sequence(cfg, points, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    (first,) = execute_sequence(cfg, points[:1], rng)
    (second,) = execute_sequence(cfg, points[1:], rng, start_deg=first.achieved_deg)  # the same stream, on
    assert both[1].start_deg.tolist() == first.achieved_deg.tolist()
    assert both[1].commands_deg.tolist() == second.commands_deg.tolist()
    # replayed by hand: the first's final pose, at rest, commanded the second's angles
    again = Simulator.from_config(cfg, first.achieved_deg.tolist()).final_angles(second.commands_deg)
    assert again.tolist() == both[1].achieved_deg.tolist()


def test_the_shapes_by_hand():
    cfg = config(2, **{"sequence.waypoints": 5})
    reach = 160.0
    line = waypoints(cfg)
    assert np.allclose(line[0], np.array(LINE[0]) * reach) and np.allclose(line[-1], np.array(LINE[1]) * reach)
    assert np.allclose(np.diff(line, axis=0), (np.array(LINE[1]) - np.array(LINE[0])) * reach / 4)
    circle = waypoints(config(3, **{"sequence.path": "circle", "sequence.waypoints": 6}))
    (cx, cy), r = CIRCLE
    assert np.allclose(np.hypot(circle[:, 0] - cx * 240, circle[:, 1] - cy * 240), r * 240)
    assert np.allclose(
        np.arctan2(circle[:, 1] - cy * 240, circle[:, 0] - cx * 240) % (2 * math.pi), np.arange(6) * math.pi / 3
    )


@pytest.mark.parametrize(
    "sets, field",
    [
        ({"sequence.path": "list", "sequence.points": [[100.0, 0.0], [500.0, 0.0]]}, "sequence.points"),
        ({"sequence.path": "list", "sequence.points": [[10.0, 5.0]]}, "sequence.points"),  # inside the 2-DOF hole
        ({"sequence.path": "list"}, "sequence.points"),
        ({"sequence.points": [[100.0, 0.0]]}, "sequence.points"),
        ({"sequence.waypoints": 0}, "sequence.waypoints"),
    ],
)
def test_bad_paths_are_refused_before_any_work(sets, field):
    with pytest.raises(SpecError) as err:
        plan(ExperimentSpec(protocol="level2-sequence", runs=1, set={**sets}))
    assert err.value.path.removeprefix("set.") == field, err.value


def test_a_run_reports_its_path():
    spec = ExperimentSpec(protocol="level2-sequence", runs=1, seed=2, set={"sequence.waypoints": 4})
    cells = plan(spec)
    assert [(c.config.robot.joints, c.config.sequence.path) for c in cells] == [
        (2, "line"),
        (2, "circle"),
        (3, "line"),
        (3, "circle"),
    ]
    result = execute_run(spec, 1, 0, cells=cells)
    rows = result.records["path"]
    assert len(rows) == len(result.groups) == 4
    assert result.metrics["path_error"] == pytest.approx(np.mean([r["distance"] for r in rows]))
    assert result.metrics["path_error_max"] == max(r["distance"] for r in rows)
    assert result.metrics["movement_total"] == pytest.approx(sum(r["movement_deg"] for r in rows))
    assert [r["start_deg"] for r in rows[1:]] == [r["achieved_deg"] for r in rows[:-1]]


def test_the_path_metrics_are_in_the_table_over_the_whole_run():
    """A level-2 cell is tabulated per waypoint; its path metrics (over the whole run, in no waypoint's group)
    get a row of their own, first, with every run's value; the table and the CSV show it."""
    spec = ExperimentSpec(protocol="level2-sequence", runs=2, seed=2, set={"sequence.waypoints": 3})
    cells = plan(spec)[:1]
    results = {(0, r): execute_run(spec, 0, r, cells=cells) for r in range(2)}
    summary = summarize(spec, results, cells)
    whole, *per_waypoint = summary["rows"]
    assert whole["group"] is None and len(per_waypoint) == 3 and all(r["group"] for r in per_waypoint)
    assert set(whole["metrics"]) == {"path_error", "path_error_max", "movement_total", "time_total"}
    assert whole["metrics"]["path_error"]["values"] == [results[(0, r)].metrics["path_error"] for r in range(2)]
    assert not set(whole["metrics"]) & {m for r in per_waypoint for m in r["metrics"]}
    table = markdown_table(summary, "waypoint")
    assert "| 0 | " in table and "(whole run)" in table and "path_error" in table.splitlines()[0]
    assert "path_error" in summary_csv(summary)
    # a protocol whose every metric is in its groups (haea-robots, per target) has no such row
    haea = ExperimentSpec(protocol="haea-robots", runs=2, seed=0, set={"haea.generations": 3})
    hcells = plan(haea)[:1]
    hsummary = summarize(haea, {(0, r): execute_run(haea, 0, r, cells=hcells) for r in range(2)}, hcells)
    assert all(r["group"] is not None for r in hsummary["rows"])
