"""A run's arm, replayed, for the dashboard's arm window: a thin route over ``motionlearn.study.replay``.

``POST /runs/{id}/trajectory`` (or ``GET /runs/{id}/trajectory?target=x,y`` / ``?commands=a,b,c``)
simulates one movement of the arm of the run's cell with the real model. ``motionlearn/study/replay.py``
says where the commands come from (given commands, the run's networks, its recorded HAEA answer, a
fresh HAEA search, a random target, or home) and what the answer holds. This route reads the run's
config, ``weights`` artifact (cached by sha256) and ``records.best`` from the store, bounds the
interactive search by ``Settings.max_search_evaluations``, and maps ``ReplayError`` to a 422 naming
the field or a 409 when the run lacks what the request needs.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field
from pydantic_core import PydanticCustomError

from motionlearn.study.experiment import plan
from motionlearn.study.replay import ReplayError, replay
from motionlearn.core.spec import MAX_JOINTS, MAX_SEED, RunConfig, scalar_problem
from motionlearn.core.paths import SpecError
from motionlearn.learning.training import load_weights
from services.api.deps import RunId, SettingsDep, StoreDep, require_read
from services.api.schemas import ErrorOut, finite
from services.store.abstract_store import AbstractStore, NotFound

router = APIRouter(prefix="/runs", tags=["runs"], dependencies=[Depends(require_read)])

DEFAULT_FRAMES = 200
MAX_FRAMES = 2000
SEED_BOUND = MAX_SEED + 1
"""Seeds are below this: 0 ... 2^53 - 1, as an experiment's (motionlearn.core.spec.MAX_SEED)."""
MAX_COORDINATE = 1e6
"""A target's |x| and |y| in mu: no arm sees farther (robot.vision is at most 1e6)."""
MAX_ANGLE = 180.0
"""A command's or a start pose's |angle| in degrees (robot.joint_limit is at most 180)."""
_FRACTION = r"(?:\.[0-9]{0,20})?(?:[eE]-[0-9]{1,2})?"
NUMBER_RE = rf"\s*[-+]?(?:[0-9]{{1,6}}{_FRACTION}|\.[0-9]{{1,20}}(?:[eE]-[0-9]{{1,2}})?)\s*"
"""One coordinate of a query list: under 1e6 in magnitude (6 digits before the point, negative exponents only)."""
ANGLE_RE = rf"\s*[-+]?(?:180(?:\.0{{0,20}})?|(?:1[0-7][0-9]|[0-9]{{1,2}}){_FRACTION}|\.[0-9]{{1,20}})\s*"
"""One angle of a query list: at most 180 in magnitude."""
_NETWORKS_CACHE_SIZE = 16
DEFAULT_SEARCH_LIMIT = 5_000_000
"""Without settings (a direct call): the default of Settings.max_search_evaluations."""


# ------------------------------------------------------------------ models


def _json(annotation: Any) -> BeforeValidator:
    """JSON's types as they are: a boolean or a string is no number (motionlearn.core.spec.scalar_problem)."""

    def check(value: Any) -> Any:
        problem = scalar_problem(annotation, value)
        if problem:
            raise PydanticCustomError(*problem)
        return value

    return BeforeValidator(check)


Integer = Annotated[int, _json(int)]
# finite JSON numbers (an integer too; never a boolean or a string), bounded
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE, allow_inf_nan=False), _json(float)]
Angle = Annotated[float, Field(ge=-MAX_ANGLE, le=MAX_ANGLE, allow_inf_nan=False), _json(float)]


class TrajectoryRequest(BaseModel):
    """``commands`` (optionally with a ``target`` to measure against), or a ``target``, or ``random``;
    none of them: the arm stays home."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "not": {
                "anyOf": [
                    {
                        "properties": {"random": {"const": True}, "target": {"type": "array"}},
                        "required": ["random", "target"],
                    },
                    {
                        "properties": {"random": {"const": True}, "commands": {"type": "array"}},
                        "required": ["random", "commands"],
                    },
                ]
            },
            "description": "commands (optionally with a target to measure against), or a target, or random (then "
            "neither target nor commands); none of them: the arm stays home",
        },
    )

    target: tuple[Coordinate, Coordinate] | None = Field(
        None,
        description="[x, y] in mu, within the vision distance V_m; without commands, the commands come "
        "from the networks or HAEA; with commands, d_T and fitness are measured against it",
    )
    commands: Annotated[list[Angle], Field(min_length=1, max_length=MAX_JOINTS)] | None = Field(
        None,
        description="one command per joint in degrees, each within +-joint_limit (as many as the run's robot.joints)",
    )
    random: bool = Field(False, strict=True, description="a target from the run's target sampler")
    start_deg: Annotated[list[Angle], Field(min_length=1, max_length=MAX_JOINTS)] | None = Field(
        None,
        description="the pose the movement starts from, at rest (degrees, one per joint, each within +-180; "
        "level 2: a level2-sequence run's records.path rows give each movement's); with commands, or a target "
        "solved by a fresh HAEA search from that pose. Default: home",
    )
    solver: Literal["auto", "networks", "record", "haea"] = Field(
        "auto",
        description="for a target: 'networks' (the run's weights), 'record' (the run's own HAEA answer for "
        "that target, records.best), 'haea' (one fresh search), 'auto': networks if the run has them, else its "
        "record of that target, else a fresh search",
    )
    # The bounds sit inside the annotation: on the optional field itself pydantic would write its own
    # keywords ("ge", "lt") into the OpenAPI document, which no client reads as JSON Schema bounds.
    seed: Annotated[int, Field(ge=0, lt=SEED_BOUND), _json(int)] | None = Field(
        None, description="HAEA's and the random target's seed (default 0 for HAEA; a fresh one for a random target)"
    )
    frames: Integer = Field(DEFAULT_FRAMES, ge=2, le=MAX_FRAMES, description="at most this many samples are returned")


class HaeaOut(BaseModel):
    generations: int
    best_fitness: float | None
    reached_f_min: bool
    seed: int | None = Field(description="the fresh search's seed; null for the run's recorded answer")


class ControllerOut(BaseModel):
    gains: list[float] = Field(description="per motor: the fuzzy controller's gain the search chose")
    speed_scales: list[float] = Field(description="per motor: the speed-input scale the search chose")


class TrajectoryOut(BaseModel):
    run_id: str
    experiment_id: str
    cell_index: int
    source: Literal["commands", "networks", "record", "haea", "home"] = Field(
        description="where the commands came from"
    )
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
    start_deg: list[float] = Field(description="the pose the movement started from (home: all 0)")
    reference: list[float] = Field(description="normalized references, commands / gamma_m")
    y: list[list[float]] = Field(description="per sample, per joint: normalized motor position")
    u: list[list[float]] = Field(description="per sample, per joint: the fuzzy controller's output")
    angles_deg: list[list[float]] = Field(description="per sample, per joint: y * gamma_m")
    joint_positions: list[list[list[float]]] = Field(description="per sample: base, joints and end point [N+1][2]")
    end_point: list[float] = Field(description="end point of the final pose")
    final_angles_deg: list[float]
    settling_time: list[float | None] = Field(
        description="per joint: first time after which it stays within 2 % of its reference (null: never)"
    )
    target: list[float] | None
    d_T: float | None = Field(description="distance from the final end point to the target (mu)")
    fitness: float | None = Field(description="-(alpha d_T / V_m + (1 - alpha) T_m / T_mmax) of the final pose")
    haea: HaeaOut | None = None
    controller: ControllerOut | None = Field(
        None,
        description="the controller's parameters when they are genes of the run's search (haea-controller); "
        "null: the cell's controller (controller.gain, controller.speed_scale)",
    )


# ------------------------------------------------------------------ errors


def _invalid(
    loc: tuple[Any, ...], message: str, type_: str = "value_error", where: str = "body"
) -> RequestValidationError:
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
    state = load_weights(data, cfg)
    with _networks_lock:
        _networks_cache[key] = state
        while len(_networks_cache) > _NETWORKS_CACHE_SIZE:
            _networks_cache.popitem(last=False)
    return state


def _recorded(store: AbstractStore, run_id: str) -> list[dict[str, Any]]:
    """The run's own HAEA answers (``records.best``), or none."""
    stored = store.get_result(run_id)
    return (stored.result.records or {}).get("best") or [] if stored is not None else []


def trajectory(
    store: AbstractStore,
    run_id: str,
    req: TrajectoryRequest,
    where: str = "body",
    max_search_evaluations: int | None = None,
) -> dict[str, Any]:
    run, cfg = run_config(store, run_id)
    limit = max_search_evaluations if max_search_evaluations is not None else DEFAULT_SEARCH_LIMIT
    try:
        body = replay(
            cfg,
            commands=req.commands,
            target=req.target,
            random=req.random,
            solver=req.solver,
            seed=req.seed,
            frames=req.frames,
            start_deg=req.start_deg,
            networks=lambda: _networks(store, run_id, cfg),
            recorded=lambda: _recorded(store, run_id),
            max_search_evaluations=limit,
            who=f"run {run_id} (status {run.status})",
        )
    except ReplayError as exc:
        if exc.conflict:
            raise HTTPException(status.HTTP_409_CONFLICT, exc.message) from None
        raise _invalid(exc.loc, exc.message, exc.kind, where=where) from None
    return finite({"run_id": run.id, "experiment_id": run.experiment_id, "cell_index": run.cell_index, **body})


# ------------------------------------------------------------------ endpoints

RESPONSES = {
    404: {"model": ErrorOut, "description": "unknown run"},
    409: {
        "model": ErrorOut,
        "description": "solver 'networks' for a run without trained networks, or 'record' for a "
        "target the run did not solve",
    },
    422: {"description": "invalid input: each error's field names it (commands, commands.<i>, target...)"},
}


@router.post(
    "/{run_id}/trajectory",
    response_model=TrajectoryOut,
    responses=RESPONSES,
    summary="Simulate one movement of the run's arm (commands, or a target via its networks / HAEA)",
)
def post_trajectory(
    run_id: RunId, store: StoreDep, settings: SettingsDep, body: TrajectoryRequest | None = None
) -> Any:
    return trajectory(
        store, run_id, body or TrajectoryRequest(), max_search_evaluations=settings.max_search_evaluations
    )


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


@router.get(
    "/{run_id}/trajectory",
    response_model=TrajectoryOut,
    responses=RESPONSES,
    summary="The same as POST, with target=x,y or commands=a,b,c in the query",
)
def get_trajectory(
    run_id: RunId,
    store: StoreDep,
    settings: SettingsDep,
    target: Annotated[str | None, Query(description="x,y in mu", pattern=f"^{NUMBER_RE},{NUMBER_RE}$")] = None,
    commands: Annotated[
        str | None,
        Query(
            description="degrees, comma-separated, one per joint",
            pattern=f"^{ANGLE_RE}(?:,{ANGLE_RE}){{0,{MAX_JOINTS - 1}}}$",
        ),
    ] = None,
    random: bool = False,
    start: Annotated[
        str | None,
        Query(
            description="the start pose: degrees, comma-separated, one per joint",
            pattern=f"^{ANGLE_RE}(?:,{ANGLE_RE}){{0,{MAX_JOINTS - 1}}}$",
        ),
    ] = None,
    solver: Literal["auto", "networks", "record", "haea"] = "auto",
    seed: Annotated[int | None, Query(ge=0, lt=SEED_BOUND)] = None,
    frames: Annotated[int, Query(ge=2, le=MAX_FRAMES)] = DEFAULT_FRAMES,
) -> Any:
    xy = _floats(target, "target")
    if xy is not None and len(xy) != 2:
        raise _invalid(("target",), f"target must be x,y (2 numbers), got {len(xy)}", where="query")
    req = TrajectoryRequest(
        target=tuple(xy) if xy else None,
        commands=_floats(commands, "commands"),
        random=random,
        solver=solver,
        seed=seed,
        frames=frames,
        start_deg=_floats(start, "start"),
    )
    return trajectory(store, run_id, req, where="query", max_search_evaluations=settings.max_search_evaluations)
