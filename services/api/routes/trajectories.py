"""A run's arm, replayed: the level-0 simulation of one movement, for the dashboard's arm window.

``POST /runs/{id}/trajectory`` (or ``GET /runs/{id}/trajectory?target=x,y`` / ``?commands=a,b,c``)
simulates one movement of the arm of the run's cell with the real model (``Simulator`` of the run's
``RunConfig``: plants, fuzzy controller, RK4, ``sim.t``/``sim.dt``), from rest at home. The
commands come from

- ``{"commands": [deg, ...]}``: given (any run: HAEA protocols, the best genome, a hand-made pose), with an
  optional ``"target"`` that the final pose is measured against (``d_T``, fitness);
- ``{"target": [x, y]}``: the run's trained networks (its ``weights`` artifact: nn-* protocols),
  chained in joint order, scaled by gamma_m and clipped to +-gamma_m, as the run's test did; or, for a
  run without networks, the run's own answer when the target is one it solved (HAEA protocols record
  each target's best commands in ``records.best``: ``"solver": "record"``), else (or with
  ``"solver": "haea"``) one fresh HAEA search with the run's parameters (``ReachProblem`` +
  ``run_haea``, from ``seed``: the same request gives the same answer);
- ``{"random": true}``: a target from the run's target sampler (``seed`` or a fresh one), then as above;
- nothing (``{}``): all commands 0 (the arm stays home), which tells the arm's geometry.

The answer holds every step, or at most ``frames`` of them evenly spaced (always the first and the
last): time, the normalized reference and motor positions, the joint angles, the joint positions
for drawing, and the end point, ``d_T`` and fitness of the final pose (the last simulated step).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ConfigDict, Field

from motionlearn.protocols.base import plan
from motionlearn.spec import RunConfig, SpecError
from services.api.deps import RunId, StoreDep, require_read
from services.api.schemas import ErrorOut, finite
from services.store.abstract_store import AbstractStore, NotFound

router = APIRouter(prefix="/runs", tags=["runs"], dependencies=[Depends(require_read)])

DEFAULT_FRAMES = 200
MAX_FRAMES = 2000
MAX_SEED = 2**63 - 1
SETTLING_BAND = 0.02
MAX_SEARCH_EVALUATIONS = 5_000_000
"""An interactive HAEA search evaluates at most population x (generations + 1) genomes (one request)."""
_NETWORKS_CACHE_SIZE = 16


# ------------------------------------------------------------------ models


Number = Annotated[float, Field(allow_inf_nan=False, strict=True)]
"""A finite JSON number (an integer too; never a boolean or a string)."""


class TrajectoryRequest(BaseModel):
    """``commands`` (optionally with a ``target`` to measure against), or a ``target``, or ``random``;
    none of them: the arm stays home."""

    model_config = ConfigDict(extra="forbid")

    target: tuple[Number, Number] | None = (
        Field(None, description="[x, y] in mu, within the vision distance V_m; without commands, the commands come "
              "from the networks or HAEA; with commands, d_T and fitness are measured against it")
    )
    commands: list[Number] | None = Field(
        None, description="one command per joint in degrees, each within +-joint_limit"
    )
    random: bool = Field(False, strict=True, description="a target from the run's target sampler")
    solver: Literal["auto", "networks", "record", "haea"] = Field(
        "auto", description="for a target: 'networks' (the run's weights), 'record' (the run's own HAEA answer for "
        "that target, records.best), 'haea' (one fresh search), 'auto': networks if the run has them, else its "
        "record of that target, else a fresh search"
    )
    seed: int | None = Field(None, ge=0, le=MAX_SEED, strict=True, description="HAEA's and the random target's seed (default 0 for "
                             "HAEA; a fresh one for a random target)")
    frames: int = Field(DEFAULT_FRAMES, ge=2, le=MAX_FRAMES, strict=True, description="at most this many samples are returned")


class HaeaOut(BaseModel):
    generations: int
    best_fitness: float | None
    reached_f_min: bool
    seed: int | None = Field(description="the fresh search's seed; null for the run's recorded answer")


class TrajectoryOut(BaseModel):
    run_id: str
    experiment_id: str
    cell_index: int
    source: Literal["commands", "networks", "record", "haea", "home"] = Field(description="where the commands came from")
    joints: int
    link_lengths: list[float]
    reach: float = Field(description="the arm's reach, sum of the link lengths (mu)")
    vision: float = Field(description="V_m (mu)")
    joint_limit: float = Field(description="gamma_m (degrees)")
    dt: float
    duration: float = Field(description="simulated seconds (sim.t)")
    steps: int = Field(description="simulated steps (sim.t / sim.dt); the samples are some of steps + 1")
    step_index: list[int] = Field(description="index of each returned sample among the steps + 1")
    t: list[float]
    commands_deg: list[float]
    reference: list[float] = Field(description="normalized references, commands / gamma_m")
    y: list[list[float]] = Field(description="per sample, per joint: normalized motor position")
    u: list[list[float]] = Field(description="per sample, per joint: the fuzzy controller's output")
    angles_deg: list[list[float]] = Field(description="per sample, per joint: y * gamma_m")
    joint_positions: list[list[list[float]]] = Field(description="per sample: base, joints and end point [N+1][2]")
    end_point: list[float] = Field(description="end point of the final pose")
    final_angles_deg: list[float]
    settling_time: list[float | None] = Field(description="per joint: first time after which it stays within 2 % of "
                                                          "its reference (null: never)")
    target: list[float] | None
    d_T: float | None = Field(description="distance from the final end point to the target (mu)")
    fitness: float | None = Field(description="-(alpha d_T / V_m + (1 - alpha) T_m / T_mmax) of the final pose")
    haea: HaeaOut | None = None


# ------------------------------------------------------------------ errors


def _invalid(loc: tuple[Any, ...], message: str, type_: str = "value_error", where: str = "body") -> RequestValidationError:
    return RequestValidationError([{"loc": (where, *loc), "msg": message, "type": type_}])


# ------------------------------------------------------------------ the run's model


def run_config(store: AbstractStore, run_id: str):
    """(RunInfo, RunConfig of its cell); NotFound (404) for an unknown run."""
    run = store.get_run(run_id)
    info = store.get_experiment(run.experiment_id)
    try:
        cells = plan(info.spec)
        return run, cells[run.cell_index].config
    except (SpecError, KeyError, IndexError) as exc:  # the protocol changed or is not loaded here
        raise HTTPException(status.HTTP_409_CONFLICT, f"the run's experiment no longer plans: {exc}") from None


_networks_cache: OrderedDict[tuple[str, str], Any] = OrderedDict()
_networks_lock = threading.Lock()


def _networks(store: AbstractStore, run_id: str, cfg: RunConfig):
    """The run's trained networks (NetworkState) or None when it has no weights artifact (cached by sha256)."""
    try:
        data, sha256, _fmt = store.get_artifact(run_id, "weights")
    except NotFound:
        return None
    key = (run_id, sha256)
    with _networks_lock:
        if key in _networks_cache:
            _networks_cache.move_to_end(key)
            return _networks_cache[key]
    from motionlearn.training import load_weights

    state = load_weights(data, cfg)
    with _networks_lock:
        _networks_cache[key] = state
        while len(_networks_cache) > _NETWORKS_CACHE_SIZE:
            _networks_cache.popitem(last=False)
    return state


RECORD_MATCH_MU = 1e-6  # a target is "the run's" when within this of a recorded one (JSON round trips are exact)


def _recorded_answer(store: AbstractStore, run_id: str, target: np.ndarray) -> dict[str, Any] | None:
    """The run's own HAEA answer (an entry of ``records.best``) for ``target``, or None."""
    stored = store.get_result(run_id)
    answers = (stored.result.records or {}).get("best") if stored is not None else None
    for answer in answers or ():
        if math.hypot(answer["x"] - target[0], answer["y"] - target[1]) <= RECORD_MATCH_MU:
            return answer
    return None


def _settling(t: np.ndarray, y: np.ndarray, ref: float) -> float | None:
    """First time after which |y - ref| <= 2 % |ref| until the end (0 reference: 2 % of the full range)."""
    band = SETTLING_BAND * (abs(ref) if ref != 0 else 1.0)
    outside = np.flatnonzero(np.abs(y - ref) > band)
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1] + 1])


def sample_indices(samples: int, frames: int) -> np.ndarray:
    """At most ``frames`` indices of ``samples`` evenly spaced, first and last included, increasing."""
    if samples <= frames:
        return np.arange(samples)
    return np.unique(np.linspace(0, samples - 1, frames).round().astype(np.int64))


def trajectory(store: AbstractStore, run_id: str, req: TrajectoryRequest, where: str = "body") -> dict[str, Any]:
    from motionlearn.arm import Arm
    from motionlearn.fitness import fitness_terms
    from motionlearn.sim import Simulator

    if req.random and (req.target is not None or req.commands is not None):
        other = "target" if req.target is not None else "commands"
        raise _invalid(("random",), f"random draws the target: give it without {other}", where=where)
    run, cfg = run_config(store, run_id)
    arm = Arm.from_spec(cfg.robot)
    limit = arm.joint_limit
    target = None if req.target is None else np.asarray(req.target, dtype=np.float64)
    haea_out = None
    if target is not None:
        distance = float(np.hypot(target[0], target[1]))
        if distance > arm.vision + 1e-9:
            raise _invalid(("target",), f"target {list(map(float, target))} is {distance:.4g} mu from the base, "
                                        f"beyond the vision distance V_m = {arm.vision:g}", where=where)

    if req.commands is not None:
        if len(req.commands) != arm.joints:
            raise _invalid(("commands",), f"commands has {len(req.commands)} values; the run's arm has "
                                          f"robot.joints = {arm.joints}", where=where)
        for i, c in enumerate(req.commands):
            if abs(c) > limit:
                raise _invalid(("commands", i), f"commands[{i}] = {c} is outside the joint range +-{limit:g} degrees",
                               where=where)
        commands = np.asarray(req.commands, dtype=np.float64)
        source = "commands"
    else:
        if req.random:
            from motionlearn.targets import sample_targets

            seed = req.seed if req.seed is not None else int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
            target = sample_targets(np.random.default_rng(seed), 1, arm, cfg.targets)[0]
        if target is None:
            commands = np.zeros(arm.joints)
            source = "home"
        else:
            state = _networks(store, run_id, cfg) if req.solver in ("auto", "networks") else None
            if req.solver == "networks" and state is None:
                raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id} has no trained networks (no weights "
                                    f"artifact; status {run.status}): give commands, or solver 'haea'")
            answer = None
            if state is None and req.solver in ("auto", "record"):
                answer = _recorded_answer(store, run_id, target)
                if answer is None and req.solver == "record":
                    raise HTTPException(status.HTTP_409_CONFLICT, f"run {run_id} recorded no answer for target "
                                        f"{list(map(float, target))} (records.best; status {run.status}): give one of "
                                        "its targets, commands, or solver 'haea'")
            if answer is not None:
                commands = np.asarray(answer["commands_deg"], dtype=np.float64)
                source = "record"
                best, f_min = float(answer["best_fitness"]), cfg.haea.f_min
                haea_out = HaeaOut(generations=int(answer["generations"]), best_fitness=finite(best),
                                   reached_f_min=f_min is not None and best > f_min, seed=None)  # HAEA's stop rule
            elif state is not None:
                from motionlearn.training import _network_commands

                commands = _network_commands(state, arm, target[None, :])[0]
                source = "networks"
            else:
                from motionlearn.fitness import ReachProblem
                from motionlearn.haea import run_haea

                size = cfg.haea.population * (cfg.haea.generations + 1)
                if size > MAX_SEARCH_EVALUATIONS:
                    raise _invalid(("solver",), f"the run's HAEA (haea.population x generations = {size} evaluations) "
                                                f"exceeds {MAX_SEARCH_EVALUATIONS} for one request: give commands",
                                   "too_large", where=where)
                seed = req.seed if req.seed is not None else 0
                problem = ReachProblem(cfg, target)
                result = run_haea(problem, cfg.haea, np.random.default_rng(seed))
                details = problem.details(np.asarray(result.best_genome, dtype=np.uint8)[None, :])
                commands = np.asarray(details["commands"], dtype=np.float64).reshape(-1)
                source = "haea"
                haea_out = HaeaOut(generations=int(result.generations), best_fitness=finite(float(result.best_fitness)),
                                   reached_f_min=bool(result.reached_f_min), seed=int(seed))

    sim = Simulator.from_config(cfg)
    ref = commands / limit
    traj = sim.trajectories(ref)
    t, y, u = np.asarray(traj["t"]), np.asarray(traj["y"]), np.asarray(traj["u"])
    pick = sample_indices(len(t), req.frames)
    angles = y * limit
    positions = arm.joint_positions(angles[pick])
    final = angles[-1]
    end = arm.forward(final)
    d_T = fit = None
    if target is not None:
        terms = fitness_terms(commands, final, target, arm, cfg.fitness.alpha)
        d_T, fit = float(terms["d_T"]), float(terms["fitness"])
    return finite({
        "run_id": run.id,
        "experiment_id": run.experiment_id,
        "cell_index": run.cell_index,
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
        "commands_deg": commands.tolist(),
        "reference": ref.tolist(),
        "y": y[pick].tolist(),
        "u": u[pick].tolist(),
        "angles_deg": angles[pick].tolist(),
        "joint_positions": positions.tolist(),
        "end_point": end.tolist(),
        "final_angles_deg": final.tolist(),
        "settling_time": [_settling(t, y[:, k], float(ref[k])) for k in range(arm.joints)],
        "target": None if target is None else target.tolist(),
        "d_T": d_T,
        "fitness": fit,
        "haea": haea_out.model_dump() if haea_out else None,
    })


# ------------------------------------------------------------------ endpoints

RESPONSES = {
    404: {"model": ErrorOut, "description": "unknown run"},
    409: {"model": ErrorOut, "description": "solver 'networks' for a run without trained networks, or 'record' for a "
                                            "target the run did not solve"},
    422: {"description": "invalid input: each error's field names it (commands, commands.<i>, target...)"},
}


@router.post("/{run_id}/trajectory", response_model=TrajectoryOut, responses=RESPONSES,
             summary="Simulate one movement of the run's arm (commands, or a target via its networks / HAEA)")
def post_trajectory(run_id: RunId, store: StoreDep, body: TrajectoryRequest | None = None) -> Any:
    return trajectory(store, run_id, body or TrajectoryRequest())


def _floats(raw: str | None, name: str) -> list[float] | None:
    if raw is None or raw == "":
        return None
    try:
        values = [float(v) for v in raw.split(",")]
    except ValueError:
        raise _invalid((name,), f"{name} must be comma-separated numbers, got {raw!r}", where="query") from None
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise _invalid((name, i), f"{name}[{i}] must be a finite number", "finite_number", where="query")
    return values


@router.get("/{run_id}/trajectory", response_model=TrajectoryOut, responses=RESPONSES,
            summary="The same as POST, with target=x,y or commands=a,b,c in the query")
def get_trajectory(
    run_id: RunId,
    store: StoreDep,
    target: Annotated[str | None, Query(description="x,y in mu")] = None,
    commands: Annotated[str | None, Query(description="degrees, comma-separated, one per joint")] = None,
    random: bool = False,
    solver: Literal["auto", "networks", "record", "haea"] = "auto",
    seed: Annotated[int | None, Query(ge=0, le=MAX_SEED)] = None,
    frames: Annotated[int, Query(ge=2, le=MAX_FRAMES)] = DEFAULT_FRAMES,
) -> Any:
    xy = _floats(target, "target")
    if xy is not None and len(xy) != 2:
        raise _invalid(("target",), f"target must be x,y (2 numbers), got {len(xy)}", where="query")
    req = TrajectoryRequest(target=tuple(xy) if xy else None, commands=_floats(commands, "commands"), random=random,
                            solver=solver, seed=seed, frames=frames)
    return trajectory(store, run_id, req, where="query")
