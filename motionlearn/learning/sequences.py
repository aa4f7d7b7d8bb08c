"""Level 2 (MODEL.md section 7: "complex movements performed by executing a sequence of basic movements"):
waypoints reached one after another by level-1 movements, each from the pose the previous one reached.

Level 1 from a pose. The source's movements all start at home (y = 0, at rest). Here a movement starts from the
pose ``q_0`` the arm reached, at rest, with the controller's output holding it (``u = a0 y_0 / num``, the
plant's equilibrium), and the controller then drives each joint to its new command exactly as from home
(``Simulator(start_deg=...)``; home is ``start_deg`` None, the source's loop bit for bit). Each movement ends at
``t_S`` like the source's and the next one starts from the angles reached, at rest [assumption: the residual
velocity at t_S is dropped; at the default gain the joints are within 2 % of gamma_m of their commands
after about 2.6 s of the 4]. HAEA searches the absolute commands (the same genome) from the current pose; its
fitness is the source's with ``T_m = sum |q_cmd - q_0|``, the angle each motor turns (T_mmax unchanged, so
with the joint-limit reading T_n can exceed 1 on a reversal), and the exact response table is tabulated for
the start pose (``ResponseTable`` of that simulator).

Two solvers: HAEA (level 1a, one search a waypoint from the run's stream: ``execute_sequence``,
level2-sequence), or the run's trained networks (level 1b, ``follow_with_networks``, level2-learned): networks
trained from random start poses (``motionlearn.learning.poses``) answer each waypoint with one prediction from the pose
the arm is in, taking it as extra inputs with ``network.pose_inputs`` (without it they ignore it).

Paths (``sequence.path``), in units of the arm's reach R so that one shape suits every arm, all inside the
workspace of the 2-DOF arm with its +-120 degree joints (which cannot reach within 0.5 R of the base):

- ``line``: ``waypoints`` points evenly from (0.9 R, -0.2 R) to (0.2 R, 0.85 R), both ends included;
- ``circle``: ``waypoints`` points on the circle of centre (0.6 R, 0.4 R) and radius 0.15 R, counter-clockwise
  from angle 0 (the last one short of the first);
- ``list``: ``sequence.points``, in mu, each within ``targets.tolerance`` of the reachable set (checked
  before any work).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from motionlearn.arm.kinematics import Arm
from motionlearn.search.fitness import ReachProblem, fitness_terms, movement_max
from motionlearn.search.haea import run_haea
from motionlearn.arm.sim import Simulator
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import SpecError
from motionlearn.arm.targets import reach_distance

__all__ = ["LINE", "CIRCLE", "Movement", "check_path", "execute_sequence", "follow_with_networks", "waypoints"]

LINE = ((0.9, -0.2), (0.2, 0.85))
"""The line's ends, in units of the reach."""
CIRCLE = ((0.6, 0.4), 0.15)
"""The circle's centre and radius, in units of the reach."""


def waypoints(cfg: RunConfig) -> np.ndarray:
    """The path's waypoints [W, 2] in mu (module doc)."""
    seq, reach = cfg.sequence, Arm.from_spec(cfg.robot).reach
    if seq.path == "list":
        return np.array(seq.points, dtype=np.float64).reshape(-1, 2)
    n = seq.waypoints
    if seq.path == "line":
        (x0, y0), (x1, y1) = LINE
        s = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
        return reach * np.stack([x0 + s * (x1 - x0), y0 + s * (y1 - y0)], axis=-1)
    (cx, cy), r = CIRCLE
    angle = 2.0 * math.pi * np.arange(n) / n
    return reach * np.stack([cx + r * np.cos(angle), cy + r * np.sin(angle)], axis=-1)


def check_path(cfg: RunConfig) -> None:
    """Refuse a waypoint the arm cannot reach (SpecError naming ``sequence.points``) before any work."""
    points = waypoints(cfg)
    arm = Arm.from_spec(cfg.robot)
    gap = reach_distance(arm, points)
    bad = np.flatnonzero(gap > cfg.targets.tolerance)
    if bad.size:
        i = int(bad[0])
        raise SpecError(
            "sequence.points" if cfg.sequence.path == "list" else "sequence.path",
            f"waypoint {i} {np.round(points[i], 3).tolist()} is {gap[i]:.3g} mu from what the "
            f"{arm.joints}-joint arm can reach (limit targets.tolerance = {cfg.targets.tolerance:g})",
        )


@dataclass(frozen=True)
class Movement:
    """One level-1 movement of a sequence: from ``start_deg`` to the pose reached for ``target``."""

    target: np.ndarray
    start_deg: np.ndarray
    commands_deg: np.ndarray
    achieved_deg: np.ndarray
    end_point: np.ndarray
    distance: float
    movement_deg: float
    movement_time: float
    generations: int
    best_fitness: float

    def record(self, index: int) -> dict:
        """The movement as a ``records.path`` row (every number a run needs to replay it)."""
        return {
            "waypoint": index,
            "x": float(self.target[0]),
            "y": float(self.target[1]),
            "start_deg": self.start_deg.tolist(),
            "commands_deg": self.commands_deg.tolist(),
            "achieved_deg": self.achieved_deg.tolist(),
            "end_point": self.end_point.tolist(),
            "distance": self.distance,
            "movement_deg": self.movement_deg,
            "movement_time": self.movement_time,
            "generations": self.generations,
            "best_fitness": self.best_fitness,
        }


def execute_sequence(
    cfg: RunConfig,
    points: np.ndarray,
    rng: np.random.Generator,
    start_deg: np.ndarray | None = None,
    wrap=None,
    on_move: Callable[[int], None] | None = None,
) -> list[Movement]:
    """The waypoints in order, each by one HAEA search from the pose the previous movement reached (home first,
    or ``start_deg``), drawing from ``rng`` in order: a one-waypoint sequence from home is one haea-robots
    search (a test). ``wrap``: ``RunContext.problem`` (the same numbers); ``on_move(done)`` after each
    movement (progress)."""
    pose = None if start_deg is None else np.asarray(start_deg, dtype=np.float64)
    limit = cfg.robot.joint_limit
    moves = []
    for target in np.asarray(points, dtype=np.float64).reshape(-1, 2):
        problem = ReachProblem(cfg, target, start_deg=pose)
        problem = problem if wrap is None else wrap(problem)
        result = run_haea(problem, cfg.haea, rng)
        d = problem.details(result.best_genome[None, :])
        commands, achieved = np.asarray(d["commands"])[0], np.asarray(d["achieved"])[0]
        _, times = problem.simulator.movement_times(commands / limit)  # the search's own arm, at its pose
        start = np.zeros(cfg.robot.joints) if pose is None else pose
        moves.append(
            Movement(
                target=target,
                start_deg=start,
                commands_deg=commands,
                achieved_deg=achieved,
                end_point=np.asarray(d["end_point"])[0],
                distance=float(np.asarray(d["d_T"])[0]),
                movement_deg=float(np.asarray(d["T_m"])[0]),
                movement_time=float(times.max()),
                generations=int(result.generations),
                best_fitness=float(result.best_fitness),
            )
        )
        pose = achieved
        if on_move is not None:
            on_move(len(moves))
    return moves


def follow_with_networks(
    cfg: RunConfig, points: np.ndarray, state, on_move: Callable[[int], None] | None = None
) -> list[Movement]:
    """The waypoints in order, each by the networks' commands (``training.network_commands``, given the pose the
    arm is in: networks with pose inputs read it) from the pose the previous movement reached, home first;
    simulated from that pose. ``generations`` is 0 (no search) and ``best_fitness`` the movement's fitness."""
    from motionlearn.learning.training import network_commands  # start-up time: training loads numba's kernels

    arm, limit = Arm.from_spec(cfg.robot), cfg.robot.joint_limit
    t_mmax = movement_max(arm, cfg.fitness.t_mmax)
    pose = np.zeros(cfg.robot.joints)
    moves = []
    for target in np.asarray(points, dtype=np.float64).reshape(-1, 2):
        commands = np.nan_to_num(network_commands(state, arm, target[None, :], poses=pose)[0], nan=0.0)
        sim = Simulator.from_config(cfg, None if not pose.any() else pose.tolist())
        final, times = sim.movement_times(commands / limit)
        achieved = final * limit
        terms = fitness_terms(commands, achieved, target, arm, cfg.fitness.alpha, t_mmax=t_mmax, start_deg=pose)
        moves.append(
            Movement(
                target=target,
                start_deg=pose,
                commands_deg=commands,
                achieved_deg=achieved,
                end_point=arm.forward(achieved),
                distance=float(terms["d_T"]),
                movement_deg=float(terms["T_m"]),
                movement_time=float(times.max()),
                generations=0,
                best_fitness=float(terms["fitness"]),
            )
        )
        pose = achieved
        if on_move is not None:
            on_move(len(moves))
    return moves
