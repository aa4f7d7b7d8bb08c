"""level2-sequence (MODEL.md section 7, level 2): a path of waypoints drawn by the end point, each waypoint one
level-1 movement (a HAEA search) from the pose the previous one reached (``motionlearn.learning.sequences``).

Cells: a line and a circle of 8 waypoints each (``sequence.path``; the shapes scale with the reach), at 2 and 3
DOF, with haea-robots' search (G 20, P 12, B 5, f_min -0.08). Per waypoint (a group): the distance from the end
point to the waypoint, the angle turned, the movement's time, generations and fitness. Per run: the path error
(mean and largest distance over the waypoints), the total movement and the total time.

level2-learned: the same paths followed by learned level-1 movements. A run first trains nn-dependent's networks
(the training process of MODEL.md section 3) from random start poses (``training.start = random``), then follows
the line with one prediction per waypoint from the pose the arm is in (``sequences.follow_with_networks``).
Cells: 2 and 3 DOF, networks with the pose as inputs (``network.pose_inputs``) and without it (the same samples
and random numbers). Its table adds the trained networks' test figures (DT_m, turned_m, TS_Total).
"""

from __future__ import annotations

import numpy as np

from motionlearn.study import cost_model
from motionlearn.arm.kinematics import Arm
from motionlearn.study.cost_model import Work
from motionlearn.study.plotting import figure_legend, save, subplots
from motionlearn.study.protocols.base import Protocol, RunContext
from motionlearn.study.protocols.haea import READ_BY_SEARCH
from motionlearn.study.protocols.nn import (
    HAEA_AS_ROBOTS,
    NN_TRAITS,
    READ_BY_NN,
    ROBOT_CELLS,
    check_fixed_stop,
    cost_training,
)
from motionlearn.core.results import RunResult
from motionlearn.learning.sequences import check_path, execute_sequence, follow_with_networks, waypoints
from motionlearn.core.spec import RunConfig

__all__ = ["LEVEL2_SEQUENCE", "LEVEL2_LEARNED", "SEQUENCE_PROTOCOLS"]

SEQUENCE_METRICS = ("path_error", "path_error_max", "movement_total", "time_total", "generations", "best_fitness")
WAYPOINT_METRICS = ("distance", "movement_deg", "movement_time", "generations", "best_fitness")


def _path_result(moves) -> RunResult:
    """The path's metrics, one group per waypoint and ``records.path`` (both solvers)."""
    groups = [
        {
            "key": {"waypoint": i, "x": round(float(m.target[0]), 3), "y": round(float(m.target[1]), 3)},
            "metrics": {k: float(getattr(m, k)) for k in WAYPOINT_METRICS},
        }
        for i, m in enumerate(moves)
    ]
    distances = [m.distance for m in moves]
    metrics = {
        "path_error": float(np.mean(distances)),
        "path_error_max": float(np.max(distances)),
        "movement_total": float(sum(m.movement_deg for m in moves)),
        "time_total": float(sum(m.movement_time for m in moves)),
        "generations": float(np.mean([m.generations for m in moves])),
        "best_fitness": float(np.mean([m.best_fitness for m in moves])),
    }
    return RunResult(metrics=metrics, groups=groups, records={"path": [m.record(i) for i, m in enumerate(moves)]})


def run_sequence(ctx: RunContext) -> RunResult:
    points = waypoints(ctx.config)
    return _path_result(
        execute_sequence(
            ctx.config,
            points,
            ctx.rng(),
            wrap=ctx.problem,
            on_move=lambda done: ctx.report(done, len(points), targets_done=done, targets_total=len(points)),
        )
    )


def run_learned(ctx: RunContext) -> RunResult:
    """nn-dependent's training run (resumable from its checkpoints), then the path by the trained networks."""
    from motionlearn.learning.training import load_weights, run_training  # start-up time: numba's kernels

    cfg = ctx.config
    trained = run_training(
        cfg,
        ctx.rng(),
        progress=ctx.report,
        checkpoint=ctx.checkpoint,
        save_checkpoint=ctx.save_checkpoint,
        train_fn=ctx.train_fn,
    )
    path = _path_result(follow_with_networks(cfg, waypoints(cfg), load_weights(trained.artifacts["weights"], cfg)))
    metrics = {**path.metrics, **{k: trained.metrics[k] for k in LEARNED_TRAINING_METRICS}}
    metrics.pop("generations")
    return RunResult(
        metrics=metrics,
        groups=path.groups,
        histories=trained.histories,
        records={**trained.records, **path.records},
        artifacts=trained.artifacts,
    )


def cost_learned(cfg: RunConfig) -> Work:
    """The training run (``cost_training``) and the path's simulations, one movement a waypoint."""
    count, work = len(waypoints(cfg)), cost_training(cfg)
    return Work(
        evaluations=work.evaluations,
        pattern_updates=work.pattern_updates,
        simulated_steps=work.simulated_steps + count * cfg.sim.steps * cfg.robot.joints,
        result_rows=work.result_rows + 2 * count,
        seconds=work.seconds + count * cost_model.sim_seconds(cfg.sim.steps, cfg.robot.joints),
    )


def check_learned(cfg: RunConfig) -> None:
    check_fixed_stop(cfg)
    check_path(cfg)


def cost_sequence(cfg: RunConfig) -> Work:
    """Per waypoint: one search at most (``cost_model.search_seconds``) and a response table for its start pose."""
    count = len(waypoints(cfg))
    width = (2**cfg.haea.bits) * cfg.robot.joints  # every joint its own start: a row each
    ev, st, sec = cost_model.search_seconds(cfg, cfg.haea.population, cfg.haea.generations)
    table_steps = cfg.sim.steps * width if cfg.haea.evaluation == "table" else 0
    seconds = count * (
        sec
        + cost_model.PROBLEM_SETUP
        + cost_model.sim_seconds(cfg.sim.steps, width)
        + cost_model.sim_seconds(cfg.sim.steps, cfg.robot.joints)
    )  # the movement-time simulation
    return Work(
        evaluations=ev * count,
        simulated_steps=count * (st + table_steps + cfg.sim.steps * cfg.robot.joints),
        result_rows=2 * count,
        seconds=seconds,
    )


def figures_sequence(summary, results, cells, out_dir) -> list[str]:
    """Per cell: the waypoints, run 0's end points joined in order with its arm at the last pose, and every
    other run's end points."""
    return _figure_paths(results, cells, out_dir, "level2-sequence", "HAEA")


def figures_learned(summary, results, cells, out_dir) -> list[str]:
    """As level2-sequence's, for the learned movements."""
    return _figure_paths(results, cells, out_dir, "level2-learned", "learned")


def _figure_paths(results, cells, out_dir, name: str, solver: str) -> list[str]:
    drawn = [(cell, [res for (c, _), res in sorted(results.items()) if c == cell.index]) for cell in cells]
    drawn = [(cell, runs) for cell, runs in drawn if runs and runs[0].records.get("path")]
    if not drawn:
        return []
    cols = min(2, len(drawn))
    nrows = -(-len(drawn) // cols)
    fig, axes = subplots(nrows, cols, 4.2 * cols + 0.4, 3.9 * nrows + 0.9)
    for k in range(len(drawn), nrows * cols):
        axes[k // cols][k % cols].set_visible(False)
    for k, (cell, runs) in enumerate(drawn):
        ax = axes[k // cols][k % cols]
        arm = Arm.from_spec(cell.config.robot)
        points = waypoints(cell.config)
        for res in runs[1:]:
            ends = np.array([row["end_point"] for row in res.records["path"]])
            ax.scatter(ends[:, 0], ends[:, 1], s=6, color="C0", alpha=0.25, lw=0)
        path = runs[0].records["path"]
        ends = np.array([row["end_point"] for row in path])
        ax.plot(ends[:, 0], ends[:, 1], "-o", ms=3, lw=1.2, color="C0", label="end points, run 0 (other runs: dots)")
        ax.plot(points[:, 0], points[:, 1], "x--", ms=6, lw=0.8, color="C3", label="waypoints")
        joints = arm.joint_positions(np.array(path[-1]["achieved_deg"]))
        ax.plot(joints[:, 0], joints[:, 1], "-o", ms=3, lw=2, color="0.35", label="arm at the last pose, run 0")
        ax.set_aspect("equal")
        ax.set_xlabel("x (mu)")
        ax.set_ylabel("y (mu)")
        pose = ", pose inputs" if cell.config.network.pose_inputs else ""
        ax.set_title(
            f"{cell.config.robot.joints} DOF{pose}, {cell.config.sequence.path}, {len(points)} waypoints, "
            f"{len(runs)} runs",
            fontsize=9,
        )
    figure_legend(fig, axes, ncol=3)
    fig.suptitle(f"{name}: the path drawn by successive {solver} movements", fontsize=10)
    return [save(fig, out_dir, name.replace("-", "_"))]


LEVEL2_SEQUENCE = Protocol(
    name="level2-sequence",
    description="Section 7, level 2: a line and a circle of 8 waypoints drawn by successive HAEA movements, each "
    "from the pose the last one reached (2 and 3 DOF; haea-robots' search); path error, movement, time.",
    run=run_sequence,
    metrics=SEQUENCE_METRICS,
    defaults={"haea.generations": 20, "haea.population": 12, "haea.bits": 5, "haea.f_min": -0.08},
    cells=tuple({"robot.joints": n, "sequence.path": path} for n in (2, 3) for path in ("line", "circle")),
    figures=figures_sequence,
    group_label="waypoint",
    check=check_path,
    reads=(*(key for key in READ_BY_SEARCH if key != "targets"), "targets.tolerance", "sequence"),
    cost=cost_sequence,
    family="haea",
    traits=frozenset({"reaching", "searching"}),
    source_study=False,
)

LEARNED_TRAINING_METRICS = ("DT_m", "turned_m", "TS_Total")
LEARNED_METRICS = (
    "path_error",
    "path_error_max",
    "movement_total",
    "time_total",
    "best_fitness",
    *LEARNED_TRAINING_METRICS,
)

LEVEL2_LEARNED = Protocol(
    name="level2-learned",
    description="Section 7, level 2 by level 1b: networks trained from random start poses follow a line of 8 "
    "waypoints, each movement from the pose the last one reached; with and without the pose as "
    "inputs, 2 and 3 DOF (nn-dependent's training).",
    run=run_learned,
    metrics=LEARNED_METRICS,
    defaults={**HAEA_AS_ROBOTS, "network.structure": "dependent", "training.start": "random"},
    cells=tuple({**robot, "network.pose_inputs": pose} for robot in ROBOT_CELLS[:2] for pose in (True, False)),
    figures=figures_learned,
    group_label="waypoint",
    check=check_learned,
    reads=(*READ_BY_NN, "sequence"),
    cost=cost_learned,
    family="nn",
    traits=NN_TRAITS,
    source_study=False,
)

SEQUENCE_PROTOCOLS = (LEVEL2_SEQUENCE, LEVEL2_LEARNED)
