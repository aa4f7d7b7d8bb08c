"""A run's arm, replayed: one movement of the arm of a cell, simulated with the real model.

``replay(cfg, ...)`` simulates one movement of the arm of ``cfg`` (``Simulator``:
plants, fuzzy controller, RK4, ``sim.t``/``sim.dt``) from rest at home. The commands
come from

- ``commands`` (degrees, one per joint): given, with an optional ``target`` that the
  final pose is measured against (``d_T``, fitness);
- a ``target`` [x, y]: the run's trained networks (``networks()``: nn-* protocols),
  chained in joint order, scaled by gamma_m and clipped, as the run's test did; or,
  for a run without networks, the run's own answer when the target is one it solved
  (``recorded()``: the rows of ``records.best`` of HAEA protocols, ``"record"``), else
  (or with ``solver="haea"``) one fresh HAEA search with the run's parameters
  (``ReachProblem`` + ``run_haea`` from ``seed``: the same request gives the same answer);
- ``random``: a target from the run's target sampler (``seed``, or a fresh one), then as above;
- nothing: all commands 0 (the arm stays home), which tells the arm's geometry.

Every movement starts at rest at home, or at ``start_deg`` (level 2: a path's movement from the pose the last
one reached, ``records.path`` of level2-sequence runs).

The answer holds every step, or at most ``frames`` of them evenly spaced (first and
last always): time, normalized references and motor positions, joint angles, joint
positions for drawing, and the end point, ``d_T`` and fitness of the final pose.

The service's ``POST /runs/{id}/trajectory`` is a thin route over this: it reads the
run's config, weights and records from the store and maps ``ReplayError`` to 422/409.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from motionlearn.arm.kinematics import Arm
from motionlearn.search.controller_genes import GeneReachProblem
from motionlearn.search.fitness import ReachProblem, fitness_terms, movement_max
from motionlearn.search.haea import run_haea
from motionlearn.arm.sim import Simulator
from motionlearn.core.spec import RunConfig
from motionlearn.arm.targets import UnreachableTargets, sample_targets

SOLVERS = ("auto", "networks", "record", "haea")
SETTLING_BAND = 0.02
RECORD_MATCH_MU = 1e-6
"""A target is "the run's" when within this of a recorded one (JSON round trips are exact)."""
DEFAULT_MAX_SEARCH_EVALUATIONS = 5_000_000
"""An interactive HAEA search evaluates at most population x (generations + 1) genomes."""


class ReplayError(ValueError):
    """A request the replay cannot answer: ``loc`` names the field; ``conflict``: the run lacks what it needs."""

    def __init__(self, loc: tuple[Any, ...], message: str, kind: str = "value_error", *, conflict: bool = False):
        super().__init__(message)
        self.loc, self.message, self.kind, self.conflict = loc, message, kind, conflict


def sample_indices(samples: int, frames: int) -> np.ndarray:
    """At most ``frames`` indices of ``samples`` evenly spaced, first and last included, increasing."""
    if samples <= frames:
        return np.arange(samples)
    return np.unique(np.linspace(0, samples - 1, frames).round().astype(np.int64))


def settling_time(t: np.ndarray, y: np.ndarray, ref: float) -> float | None:
    """First time after which |y - ref| <= 2 % |ref| until the end (0 reference: 2 % of the full range)."""
    band = SETTLING_BAND * (abs(ref) if ref != 0 else 1.0)
    outside = np.flatnonzero(np.abs(y - ref) > band)
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1] + 1])


def recorded_answer(answers: Sequence[dict[str, Any]] | None, target: np.ndarray) -> dict[str, Any] | None:
    """The run's own HAEA answer (a row of ``records.best``) for ``target``, or None."""
    for answer in answers or ():
        if math.hypot(answer["x"] - target[0], answer["y"] - target[1]) <= RECORD_MATCH_MU:
            return answer
    return None


START_LIMIT_DEG = 180.0
"""A start pose's angles are within +-180 degrees (a movement can end slightly past +-gamma_m)."""


def _start_pose(
    arm: Arm, start_deg: Sequence[float] | None, commands, solver: str, pose_networks: bool = False
) -> np.ndarray | None:
    """The checked start pose, or None (home); ``pose_networks``: the run's networks take the pose as inputs
    (``network.pose_inputs``), so they answer movements from it too."""
    if start_deg is None:
        return None
    if len(start_deg) != arm.joints:
        raise ReplayError(
            ("start_deg",), f"start_deg has {len(start_deg)} angles; the run's arm has robot.joints = {arm.joints}"
        )
    for i, q in enumerate(start_deg):
        if not abs(q) <= START_LIMIT_DEG:
            raise ReplayError(("start_deg", i), f"start_deg[{i}] = {q} is outside +-{START_LIMIT_DEG:g} degrees")
    if commands is None and (solver == "record" or (solver == "networks" and not pose_networks)):
        raise ReplayError(
            ("solver",),
            f"solver {solver!r} answers movements from home only: with start_deg give "
            "commands, or solver 'haea' (a search from that pose)",
        )
    return np.asarray(start_deg, dtype=np.float64)


def fresh_seed() -> int:
    return int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)


def _commands_for_target(
    cfg: RunConfig,
    arm: Arm,
    target: np.ndarray,
    solver: str,
    seed: int | None,
    networks: Callable[[], Any] | None,
    recorded: Callable[[], Any] | None,
    max_search_evaluations: int,
    who: str,
    start: np.ndarray | None = None,
) -> tuple[np.ndarray, str, dict[str, Any] | None, Any]:
    """(commands in degrees, their source, the HAEA summary or None, the controller's (gains, speed scales) per
    motor when they are genes of the run's search (haea-controller), else None) for one target."""
    if start is not None and not (cfg.network.pose_inputs and solver in ("auto", "networks")):
        solver = "haea"  # a movement from a pose: only a search from it, or networks that see it (_start_pose)
    state = networks() if networks is not None and solver in ("auto", "networks") else None
    if solver == "networks" and state is None:
        raise ReplayError(
            (), f"{who} has no trained networks (no weights artifact): give commands, or solver 'haea'", conflict=True
        )
    answer = None
    if state is None and solver in ("auto", "record"):
        answer = recorded_answer(recorded() if recorded is not None else None, target)
        if answer is None and solver == "record":
            raise ReplayError(
                (),
                f"{who} recorded no answer for target {list(map(float, target))} (records.best): "
                "give one of its targets, commands, or solver 'haea'",
                conflict=True,
            )
    if answer is not None:
        best, f_min = float(answer["best_fitness"]), cfg.haea.f_min
        haea = {
            "generations": int(answer["generations"]),
            "best_fitness": best,
            "reached_f_min": f_min is not None and best > f_min,
            "seed": None,
        }  # HAEA's stop rule
        genes = None
        if "gains" in answer:  # a search with the controller as genes answered these too
            genes = (
                np.asarray(answer["gains"], dtype=np.float64),
                np.asarray(answer["speed_scales"], dtype=np.float64),
            )
        return np.asarray(answer["commands_deg"], dtype=np.float64), "record", haea, genes
    if state is not None:
        from motionlearn.learning.training import network_commands  # start-up time: training loads numba

        return network_commands(state, arm, target[None, :], poses=start)[0], "networks", None, None
    size = cfg.haea.population * (cfg.haea.generations + 1)
    if size > max_search_evaluations:
        raise ReplayError(
            ("solver",),
            f"the run's HAEA (haea.population x generations = {size} evaluations) "
            f"exceeds {max_search_evaluations} for one request: give commands",
            "too_large",
        )
    seed = seed if seed is not None else 0
    evolved = cfg.controller_genes.gain_bits or cfg.controller_genes.speed_bits
    problem = GeneReachProblem(cfg, target) if evolved else ReachProblem(cfg, target, start_deg=start)
    result = run_haea(problem, cfg.haea, np.random.default_rng(seed))
    details = problem.details(np.asarray(result.best_genome, dtype=np.uint8)[None, :])
    haea = {
        "generations": int(result.generations),
        "best_fitness": float(result.best_fitness),
        "reached_f_min": bool(result.reached_f_min),
        "seed": int(seed),
    }
    genes = (np.asarray(details["gains"])[0], np.asarray(details["speeds"])[0]) if evolved else None
    return np.asarray(details["commands"], dtype=np.float64).reshape(-1), "haea", haea, genes


def replay(
    cfg: RunConfig,
    *,
    commands: Sequence[float] | None = None,
    target: Sequence[float] | None = None,
    random: bool = False,
    solver: str = "auto",
    seed: int | None = None,
    frames: int = 200,
    start_deg: Sequence[float] | None = None,
    networks: Callable[[], Any] | None = None,
    recorded: Callable[[], Any] | None = None,
    max_search_evaluations: int = DEFAULT_MAX_SEARCH_EVALUATIONS,
    who: str = "the run",
) -> dict[str, Any]:
    """One movement of ``cfg``'s arm; the module doc says where its commands come from. Raises ReplayError.

    ``networks()``: the run's trained ``NetworkState`` or None; ``recorded()``: its ``records.best`` rows;
    both are called only when needed. ``who`` names the run in messages. Floats may be non-finite.
    ``start_deg``: the pose the movement starts from, at rest (level 2, ``motionlearn.learning.sequences``): with
    commands, or a target solved by a fresh HAEA search from that pose; None: home.
    """
    if solver not in SOLVERS:
        raise ReplayError(("solver",), f"solver must be one of {', '.join(SOLVERS)}, not {solver!r}")
    if random and (target is not None or commands is not None):
        other = "target" if target is not None else "commands"
        raise ReplayError(("random",), f"random draws the target: give it without {other}")
    arm = Arm.from_spec(cfg.robot)
    limit = arm.joint_limit
    start = _start_pose(arm, start_deg, commands, solver, cfg.network.pose_inputs)
    goal = None if target is None else np.asarray(target, dtype=np.float64)
    haea = genes = None
    if goal is not None:
        distance = float(np.hypot(goal[0], goal[1]))
        if distance > arm.vision + 1e-9:
            raise ReplayError(
                ("target",),
                f"target {list(map(float, goal))} is {distance:.4g} mu from the base, "
                f"beyond the vision distance V_m = {arm.vision:g}",
            )
    if commands is not None:
        if len(commands) != arm.joints:
            raise ReplayError(
                ("commands",), f"commands has {len(commands)} values; the run's arm has robot.joints = {arm.joints}"
            )
        for i, c in enumerate(commands):
            if abs(c) > limit:
                raise ReplayError(
                    ("commands", i), f"commands[{i}] = {c} is outside the joint range +-{limit:g} degrees"
                )
        moves = np.asarray(commands, dtype=np.float64)
        source = "commands"
    else:
        if random:
            draw = seed if seed is not None else fresh_seed()
            try:
                goal = sample_targets(np.random.default_rng(draw), 1, arm, cfg.targets)[0]
            except UnreachableTargets as exc:
                raise ReplayError(("random",), f"the run's {exc}", conflict=True) from None
        if goal is None:
            moves, source = np.zeros(arm.joints), "home"
        else:
            moves, source, haea, genes = _commands_for_target(
                cfg, arm, goal, solver, seed, networks, recorded, max_search_evaluations, who, start
            )

    sim = Simulator.from_config(cfg, None if start is None else start.tolist())
    ref = moves / limit
    gain, speed = genes if genes is not None else (None, None)
    traj = sim.trajectories(ref, gain=gain, speed=speed)
    t, y, u = np.asarray(traj["t"]), np.asarray(traj["y"]), np.asarray(traj["u"])
    pick = sample_indices(len(t), frames)
    angles = y * limit
    positions = arm.joint_positions(angles[pick])
    final = angles[-1]
    end = arm.forward(final)
    d_T = fit = None
    if goal is not None:
        terms = fitness_terms(
            moves, final, goal, arm, cfg.fitness.alpha, t_mmax=movement_max(arm, cfg.fitness.t_mmax), start_deg=start
        )
        d_T, fit = float(terms["d_T"]), float(terms["fitness"])
    return {
        "source": source,
        "joints": arm.joints,
        "link_lengths": list(arm.lengths),
        "reach": arm.reach,
        "vision": arm.vision,
        "joint_limit": limit,
        "dt": sim.dt,
        "duration": float(cfg.sim.t),
        "steps": sim.steps,
        "step_index": pick.tolist(),
        "t": t[pick].tolist(),
        "commands_deg": moves.tolist(),
        "start_deg": [0.0] * arm.joints if start is None else start.tolist(),
        "reference": ref.tolist(),
        "y": y[pick].tolist(),
        "u": u[pick].tolist(),
        "angles_deg": angles[pick].tolist(),
        "joint_positions": positions.tolist(),
        "end_point": end.tolist(),
        "final_angles_deg": final.tolist(),
        "settling_time": [settling_time(t, y[:, k], float(ref[k])) for k in range(arm.joints)],
        "target": None if goal is None else goal.tolist(),
        "d_T": d_T,
        "fitness": fit,
        "haea": haea,
        "controller": None if genes is None else {"gains": genes[0].tolist(), "speed_scales": genes[1].tolist()},
    }
