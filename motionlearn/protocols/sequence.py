"""level2-sequence (MODEL.md section 7, level 2): a path of waypoints drawn by the end point, each waypoint one
level-1 movement (a HAEA search) from the pose the previous one reached (``motionlearn.sequences``).

Cells: a line and a circle of 8 waypoints each (``sequence.path``; the shapes scale with the reach), at 2 and 3
DOF, with haea-robots' search (G 20, P 12, B 5, f_min -0.08). Per waypoint (a group): the distance from the end
point to the waypoint, the angle turned, the movement's time, generations and fitness. Per run: the path error
(mean and largest distance over the waypoints), the total movement and the total time.
"""

from __future__ import annotations

import numpy as np

from motionlearn import costs
from motionlearn.arm import Arm
from motionlearn.costs import Work
from motionlearn.plotting import legend_outside, save, subplots
from motionlearn.protocols.base import Protocol, RunContext
from motionlearn.protocols.haea import NOT_READ
from motionlearn.results import RunResult
from motionlearn.sequences import check_path, execute_sequence, waypoints
from motionlearn.spec import RunConfig

__all__ = ["LEVEL2_SEQUENCE", "SEQUENCE_PROTOCOLS"]

SEQUENCE_METRICS = ("path_error", "path_error_max", "movement_total", "time_total", "generations", "best_fitness")
WAYPOINT_METRICS = ("distance", "movement_deg", "movement_time", "generations", "best_fitness")


def run_sequence(ctx: RunContext) -> RunResult:
    points = waypoints(ctx.config)
    moves = execute_sequence(ctx.config, points, ctx.rng(), wrap=ctx.problem, on_move=lambda done: ctx.report(
        done, len(points), targets_done=done, targets_total=len(points)))
    groups = [{"key": {"waypoint": i, "x": round(float(m.target[0]), 3), "y": round(float(m.target[1]), 3)},
               "metrics": {k: float(getattr(m, k)) for k in WAYPOINT_METRICS}} for i, m in enumerate(moves)]
    distances = [m.distance for m in moves]
    metrics = {"path_error": float(np.mean(distances)), "path_error_max": float(np.max(distances)),
               "movement_total": float(sum(m.movement_deg for m in moves)),
               "time_total": float(sum(m.movement_time for m in moves)),
               "generations": float(np.mean([m.generations for m in moves])),
               "best_fitness": float(np.mean([m.best_fitness for m in moves]))}
    return RunResult(metrics=metrics, groups=groups, records={"path": [m.record(i) for i, m in enumerate(moves)]})


def cost_sequence(cfg: RunConfig) -> Work:
    """Per waypoint: one search at most (``costs.search_seconds``) and a response table for its start pose."""
    count = len(waypoints(cfg))
    width = (2 ** cfg.haea.bits) * cfg.robot.joints   # every joint its own start: a row each
    ev, st, sec = costs.search_seconds(cfg, cfg.haea.population, cfg.haea.generations)
    table_steps = cfg.sim.steps * width if cfg.haea.evaluation == "table" else 0
    seconds = count * (sec + costs.PROBLEM_SETUP + costs.sim_seconds(cfg.sim.steps, width)
                       + costs.sim_seconds(cfg.sim.steps, cfg.robot.joints))   # the movement-time simulation
    return Work(evaluations=ev * count, simulated_steps=count * (st + table_steps + cfg.sim.steps * cfg.robot.joints),
                result_rows=2 * count, seconds=seconds)


def figures_sequence(summary, results, cells, out_dir) -> list[str]:
    """Per cell: the waypoints, run 0's end points joined in order with its arm at the last pose, and every
    other run's end points."""
    drawn = [(cell, [res for (c, _), res in sorted(results.items()) if c == cell.index]) for cell in cells]
    drawn = [(cell, runs) for cell, runs in drawn if runs and runs[0].records.get("path")]
    if not drawn:
        return []
    fig, axes = subplots(1, len(drawn), 3.6 * len(drawn) + 1.8, 3.8)
    for ax, (cell, runs) in zip(axes[0], drawn):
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
        ax.set_title(f"{cell.config.robot.joints} DOF, {cell.config.sequence.path}, {len(points)} waypoints, "
                     f"{len(runs)} runs", fontsize=9)
    legend_outside(axes[0][-1])
    fig.suptitle("level2-sequence: the path drawn by successive HAEA movements", fontsize=10)
    return [save(fig, out_dir, "level2_sequence")]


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
    ignores=(*NOT_READ, "controller_genes", "sensors", "targets.count", "targets.sampler"),
    cost=cost_sequence,
    family="haea",
    traits=frozenset({"reaching", "searching"}),
    source_study=False,
)

SEQUENCE_PROTOCOLS = (LEVEL2_SEQUENCE,)
