"""The one experiment spec model: typed, validated, immutable, JSON in and out.

The API, the CLI and the worker all parse experiments with these classes, so a
spec that validates here runs the same everywhere. Every default follows
``shared/spec/MODEL.md``; defaults marked [assumption] there are documented in
``docs/spec.md`` and can be overridden like any other field.

Field paths (``robot.joints``, ``haea.population``...) are the keys of
``--set key=value`` on the CLI and of a sweep.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    Field,
    ValidationError,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)

from motionlearn.core.frozen import Frozen, PositiveFloat, scalar_problem  # noqa: F401 (re-exported)
from motionlearn.core.network import (  # noqa: F401 (re-exported: the config's models are imported from here)
    LEARNER_FIELDS,
    LEARNER_MODELS,
    MLP_ONLY,
    NETWORK_PRESETS,
    RBF_ONLY,
    MlpNetworkSpec,
    NetworkBase,
    NetworkSpec,
    RbfNetworkSpec,
    config_loc,
    legacy_network,
)
from motionlearn.core.text import NO_CONTROL_PATTERN, checked_text, short

MAX_JOINTS = 8
MAX_BITS = 16
MAX_SEED = 2**53 - 1
"""Seeds are I-JSON integers (RFC 7493): a double holds them exactly, so no client rounds a seed."""


MAX_PLANT_COEFFICIENT = 1e6
"""A plant's a1 and a0 at most this (its poles' scale; the RK4 rule below holds them to sim.dt anyway)."""
Length = Annotated[float, Field(gt=0, le=10_000, allow_inf_nan=False)]
"""A link length in mu (80 by default); 1e300 overflows the kinematics."""
Gain = Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)]
"""A controller gain: 1e308 turns the incremental output into infinity, and no gain above 100 settles."""
Threshold = Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)]


def rk4_growth(z: complex) -> float:
    """|R(z)| of RK4's step on y' = lambda y with z = dt * lambda: above 1, every step multiplies the error."""
    return abs(1 + z + z * z / 2 + z**3 / 6 + z**4 / 24)


def plant_poles(a1: float, a0: float) -> tuple[complex, complex]:
    """The roots of s^2 + a1 s + a0."""
    half = a1 / 2
    root = complex(half * half - a0) ** 0.5
    return -half + root, -half - root


def rk4_stable(plant: Plant, dt: float) -> bool:
    """Whether RK4 with step dt keeps the plant's free response bounded (MODEL.md section 1: the simulation)."""
    return all(rk4_growth(dt * pole) <= 1 + 1e-12 for pole in plant_poles(plant.a1, plant.a0))


class Plant(Frozen):
    """Second-order motor plant ``num / (s^2 + a1 s + a0)`` in normalized units."""

    num: float = Field(
        4.0,
        ge=1e-6,
        le=MAX_PLANT_COEFFICIENT,
        allow_inf_nan=False,
        description="the plant's gain (at least 1e-6: a pose's state is a0 x angle / num, infinite "
        "for a subnormal num; found by tests/core/test_spec_finite.py)",
    )
    a1: float = Field(12.0, gt=0, le=MAX_PLANT_COEFFICIENT, allow_inf_nan=False)
    a0: float = Field(4.0, gt=0, le=MAX_PLANT_COEFFICIENT, allow_inf_nan=False)


class RobotSpec(Frozen):
    joints: int = Field(3, ge=1, le=MAX_JOINTS, description="number of revolute joints (and links)")
    link_lengths: tuple[Length, ...] | None = Field(
        None,
        min_length=1,
        max_length=MAX_JOINTS,
        description="link lengths in mu, one per joint (as many as robot.joints); default 80 for every link",
    )
    joint_limit: float = Field(
        120.0,
        ge=1e-3,
        le=180,
        description="gamma_m, degrees, per joint (at least 0.001: a "
        "pose is normalized by it, and 180 / 5e-324 is infinite)",
    )
    vision: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)] | None = Field(
        None,
        description="[assumption] V_m in mu, at least the arm's reach; null (default): each arm's own reach; "
        "the other reading of the source is 240 for every arm of 3 DOF or fewer",
    )
    vision_scale: float = Field(
        1.0,
        ge=1.0,
        le=100.0,
        allow_inf_nan=False,
        description="with robot.vision null: V_m = vision_scale * the arm's reach (MODEL.md section 6's ablation "
        "values 1.5 and 2); 1 (default): the reach itself. Not combinable with an explicit robot.vision",
    )
    plant: Plant = Field(default_factory=Plant, description="plant of every motor")
    plants: tuple[Plant, ...] | None = Field(
        None, min_length=1, max_length=MAX_JOINTS, description="one plant per joint (overrides plant)"
    )

    @model_validator(mode="after")
    def _check_lengths(self) -> RobotSpec:
        if self.link_lengths is not None and len(self.link_lengths) != self.joints:
            raise ValueError(
                f"robot.link_lengths has {len(self.link_lengths)} entries; it must have robot.joints = {self.joints}"
            )
        if self.plants is not None and len(self.plants) != self.joints:
            raise ValueError(f"robot.plants has {len(self.plants)} entries; it must have robot.joints = {self.joints}")
        if self.vision is not None and self.vision_scale != 1.0:
            raise ValueError(
                f"robot.vision_scale = {self.vision_scale:g} scales the reach when robot.vision is null; "
                f"robot.vision = {self.vision:g} is set: give one of them"
            )
        if self.vision is not None and self.vision < sum(self.lengths) - 1e-9:
            raise ValueError(
                f"robot.vision: V_m = {self.vision:g} is below the arm's reach {sum(self.lengths):g} "
                f"({self.joints} links); it must be at least the reach (MODEL.md section 1)"
            )
        return self

    @property
    def lengths(self) -> tuple[float, ...]:
        return self.link_lengths if self.link_lengths is not None else (80.0,) * self.joints

    @property
    def reach(self) -> float:
        return float(sum(self.lengths))

    @property
    def vision_distance(self) -> float:
        return self.vision if self.vision is not None else self.vision_scale * self.reach

    @property
    def joint_plants(self) -> tuple[Plant, ...]:
        return self.plants if self.plants is not None else (self.plant,) * self.joints


class ControllerSpec(Frozen):
    """Zero-order Sugeno fuzzy position controller with incremental output."""

    gain: Gain = Field(
        0.175,
        description="the incremental output's gain (at most 100: larger gains only "
        "oscillate, and 1e308 turns the output into infinity)",
    )
    and_op: Literal["min", "prod"] = "min"
    accumulation: Literal["max", "sum"] = "max"
    speed_scale: float = Field(
        1.0,
        gt=0,
        le=100,
        allow_inf_nan=False,
        description="the speed input enters the rule base as v / speed_scale (1: MODEL.md section 1; larger values "
        "weaken the speed feedback: faster movements, more overshoot)",
    )


class ControllerGenesSpec(Frozen):
    """The fuzzy controller's parameters as extra HAEA genes (MODEL.md section 7; haea-controller). 0 bits: the
    parameter stays controller.gain / controller.speed_scale for every motor (the faithful search)."""

    gain_bits: int = Field(0, ge=0, le=8, description="bits of each motor's gain gene (0: controller.gain fixed)")
    gain_range: tuple[Gain, Gain] = Field(
        (0.05, 2.0),
        description="decoded gain range [lo, hi]; every decoded value is proven stable before any work (docs/spec.md)",
    )
    speed_bits: int = Field(
        0, ge=0, le=8, description="bits of each motor's speed-scale gene (0: controller.speed_scale fixed)"
    )
    speed_range: tuple[PositiveFloat, PositiveFloat] = Field(
        (0.5, 4.0),
        description="decoded speed-scale range [lo, hi]; every decoded value is proven stable before any "
        "work (docs/spec.md)",
    )
    time_weight: float = Field(
        0.0, ge=0, le=1, description="fitness -= time_weight * movement_time / sim.t (0: the source's fitness)"
    )

    @model_validator(mode="after")
    def _check_ranges(self) -> ControllerGenesSpec:
        for name in ("gain_range", "speed_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"controller_genes.{name}: [{lo:g}, {hi:g}] must have lo < hi")
        return self


class SimSpec(Frozen):
    t: PositiveFloat = Field(4.0, le=600, description="simulated seconds per movement")
    dt: PositiveFloat = Field(0.01, le=1.0, description="RK4 step and controller period")

    @model_validator(mode="after")
    def _check_steps(self) -> SimSpec:
        steps = self.t / self.dt
        if not math.isfinite(steps) or steps > 100_000:  # a dt of 5e-324: no number of steps (round() raises)
            raise ValueError(f"sim.dt: sim.t / sim.dt = {steps:.4g} steps exceeds the limit 100000")
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"sim.dt: sim.t / sim.dt = {steps:.8g} must be a whole number of steps")
        return self

    @property
    def steps(self) -> int:
        return int(round(self.t / self.dt))


class TargetSpec(Frozen):
    sampler: Literal["workspace", "joint-space", "front-half-plane"] = Field(
        "workspace",
        description="[assumption] area-uniform over the reachable workspace; FK of uniform joint angles; "
        "or 'front-half-plane': the workspace sampler restricted to x >= 0 (MODEL.md section 1)",
    )
    tolerance: PositiveFloat = Field(1.0, description="workspace sampler: accept if some pose reaches within this, mu")
    count: int = Field(
        1,
        ge=1,
        le=10_000,
        description="HAEA protocols: fixed random targets shared by every run (drawn from the experiment seed)",
    )


class FitnessSpec(Frozen):
    alpha: float = Field(0.9, gt=0, lt=1, description="weight of distance against movement")
    t_mmax: Literal["full-range", "joint-limit"] = Field(
        "full-range",
        description="[assumption, decided] a motor's maximum movement angle in T_mmax: its full range of movement "
        "2 gamma_m (240, the default since 2026-12-24), or the joint limit gamma_m (120, the earlier default), which "
        "doubles T_n; the joint range itself stays +-gamma_m",
    )


class HaeaSpec(Frozen):
    population: int = Field(12, ge=2, le=10_000)
    generations: int = Field(20, ge=1, le=100_000)
    bits: int = Field(5, ge=1, le=MAX_BITS, description="bits per joint")
    f_min: float | None = Field(-0.08, description="stop once best fitness > f_min; null: run all generations")
    mutation: Literal["per-bit", "single-bit"] = "per-bit"
    rate_update: Literal["multiplicative", "additive"] = Field(
        "multiplicative", description="rate *= 1 +- delta (default) or the library's r += (1-r)U / r -= rU"
    )
    evaluation: Literal["table", "simulate"] = Field(
        "table",
        description="'table': tabulated exact response of each joint to its 2^B commands (identical numbers); "
        "'simulate': simulate every candidate",
    )


class TrainingSpec(Frozen):
    size: int = Field(80, ge=1, le=100_000, description="TS_size: new targets tried")
    queue_factor: float = Field(1.25, ge=0, le=100, description="TS_RQ = queue_factor * TS_size")
    test_targets: int = Field(200, ge=1, le=1_000_000)
    stop: Literal["fixed", "threshold-converged"] = Field(
        "fixed",
        description="'fixed': TS_size new targets (the source); 'threshold-converged' (seeded loop only, "
        "MODEL.md section 7): no new target once the threshold T_H has converged (stop_window, stop_tolerance)",
    )
    stop_window: int = Field(
        10, ge=2, le=100_000, description="threshold-converged: over the last this many processed targets"
    )
    stop_tolerance: float = Field(
        0.05, gt=0, le=1, description="threshold-converged: T_H's range over the window at most this share of its mean"
    )
    grow: Literal["off", "failures"] = Field(
        "off",
        description="'off': fixed network.hidden (the source); 'failures' (MODEL.md section 7): one more "
        "neuron in each hidden layer after grow_after failed samples in a row, weights carried over",
    )
    grow_after: int = Field(3, ge=1, le=100_000, description="grow: failed samples in a row before the layers grow")
    grow_max: int = Field(16, ge=1, le=256, description="grow: no layer grows beyond this many neurons")
    teacher: Literal[
        "haea",
        "grid-coherent",
        "grid-optimal",
        "haea-coherent",
        "archive",
        "neighbour-refine",
        "neighbour-refine-archive",
        "coherence-term",
        "neighbour-descent",
        "neighbour-ridge",
    ] = Field(
        "haea",
        description="whose commands a training sample gets; HAEA runs as usual in every case. 'haea' (the "
        "source: HAEA's best genome). Diagnostic, not faithful (MODEL.md section 6): 'grid-optimal' (the exhaustive "
        "grid's optimum); 'grid-coherent' (the grid genome within teacher_tolerance of the optimum nearest the "
        "nearest trained target's commands); 'haea-coherent' (the same choice within HAEA's final population). "
        "Model-free coherent (section 7, nn-coherent; motionlearn/search/coherence.py): 'archive' (the choice over every "
        "genome HAEA evaluated), 'neighbour-refine' (a second search from the neighbour's genome past f_min), "
        "'neighbour-refine-archive' (both), 'coherence-term' (the refinement with a coherence term in the fitness), "
        "'neighbour-descent' (steepest ascent in code space from the neighbour's and HAEA's answers, then the choice), "
        "'neighbour-ridge' (the same climbs moving two joints at once as well)",
    )
    teacher_tolerance: float = Field(
        0.005,
        gt=0,
        le=1,
        allow_inf_nan=False,
        description="the coherent teachers: candidates within this of the best fitness (and above f_min)",
    )
    refine_population: int = Field(
        12, ge=2, le=10_000, description="neighbour-refine*, coherence-term: the second search's population"
    )
    refine_generations: int = Field(
        20,
        ge=1,
        le=100_000,
        description="neighbour-refine*, coherence-term: the second search's generations (no f_min stop)",
    )
    coherence_weight: float = Field(
        0.05,
        ge=0,
        le=10,
        allow_inf_nan=False,
        description="coherence-term: fitness -= weight * sum |q - q_neighbour| / T_mmax",
    )
    start: Literal["home", "random"] = Field(
        "home",
        description="where each training and test movement starts: 'home' (the source) or 'random' "
        "(MODEL.md section 7, level 1b from a pose): a pose uniform in the joint limits, drawn per movement from "
        "the run's poses stream",
    )


class SeededSpec(Frozen):
    """The improved loop (MODEL.md section 4)."""

    D: int = Field(4, ge=1, description="G_p = G / D generations for a seeded search")
    beta: float = Field(0.1, ge=0, description="[assumption] threshold step factor")
    threshold_init: tuple[Threshold, Threshold] = Field((10.0, 100.0), description="T_H ~ U(lo, hi) mu, 0 <= lo <= hi")

    @model_validator(mode="after")
    def _check_threshold(self) -> SeededSpec:
        lo, hi = self.threshold_init
        if lo > hi:
            raise ValueError(f"seeded.threshold_init: [{lo:g}, {hi:g}] must have lo <= hi")
        return self

    seeding: Literal["one-plus-mutants", "all-copies"] = Field(
        "one-plus-mutants",
        description="[assumption] one individual encodes the networks' commands, the rest are bit-mutants of it",
    )


class SensorsSpec(Frozen):
    """The vision sensor's Gaussian noise (MODEL.md section 7: "noisy sensor inputs"; nn-noisy). 0 = exact, the
    source's sensors: every faithful number is unchanged."""

    r_sigma: float = Field(
        0.0, ge=0, le=1000, allow_inf_nan=False, description="std of the perceived distance r to a target, mu"
    )
    phi_sigma: float = Field(
        0.0, ge=0, le=180, allow_inf_nan=False, description="std of the perceived angle phi of a target, degrees"
    )
    d_sigma: float = Field(
        0.0,
        ge=0,
        le=1000,
        allow_inf_nan=False,
        description="std of each measured distance d_T from the end point to the target (HAEA's fitness), mu",
    )

    @property
    def exact(self) -> bool:
        return self.r_sigma == 0 and self.phi_sigma == 0 and self.d_sigma == 0


class SequenceSpec(Frozen):
    """Level 2 (MODEL.md section 7; level2-sequence): waypoints reached by successive movements."""

    path: Literal["line", "circle", "list"] = Field(
        "line",
        description="'line' and 'circle': the shapes of docs/spec.md, scaled to the arm's reach; 'list': "
        "sequence.points",
    )
    waypoints: int = Field(8, ge=1, le=200, description="line and circle: waypoints along the shape")
    points: tuple[tuple[float, float], ...] | None = Field(
        None, max_length=200, description="path 'list': the waypoints [x, y] in mu, in order (each within reach)"
    )

    @model_validator(mode="after")
    def _check_points(self) -> SequenceSpec:
        if self.path == "list" and not self.points:
            raise ValueError("sequence.points: path 'list' needs at least one waypoint [x, y]")
        if self.path != "list" and self.points is not None:
            raise ValueError(f"sequence.points: read only with sequence.path = 'list' (not {self.path!r})")
        for i, point in enumerate(self.points or ()):
            if not all(math.isfinite(v) for v in point):
                raise ValueError(f"sequence.points: point {i} {list(point)} is not finite")
        return self


CONFIG_GROUPS: dict[str, type[Frozen]] = {}
"""Plug-in config groups (``register_group``): name -> model; a config holds them under ``extensions``."""


def register_group(name: str, model: type[Frozen]) -> type[Frozen]:
    """Make ``model`` the config group ``extensions.<name>``: a plug-in protocol's module calls it beside the
    model (its fields are then ``--set extensions.<name>.<field>=...`` paths, validated, digested and stored
    like any other), and its protocol declares ``reads=(..., "extensions.<name>")``. Registering the same
    model again is a no-op; another model under a taken name is an error."""
    if not name.isidentifier():
        raise ValueError(f"config group {name!r}: a name is an identifier (letters, digits, _)")
    if not (isinstance(model, type) and issubclass(model, Frozen)):
        raise ValueError(f"config group {name!r}: the model must subclass motionlearn.core.spec.Frozen")
    if CONFIG_GROUPS.get(name, model) is not model:
        raise ValueError(f"config group {name!r} is registered already (by {CONFIG_GROUPS[name].__qualname__})")
    CONFIG_GROUPS[name] = model
    return model


TEACHER_GRID_LIMIT = 2**20
"""Largest genome grid the grid teachers enumerate (``motionlearn.search.teachers``): 4 DOF at B = 5."""


class RunConfig(Frozen):
    """Everything one run needs, apart from its seed."""

    robot: RobotSpec = Field(default_factory=RobotSpec)
    controller: ControllerSpec = Field(default_factory=ControllerSpec)
    controller_genes: ControllerGenesSpec = Field(default_factory=ControllerGenesSpec)
    sensors: SensorsSpec = Field(default_factory=SensorsSpec)
    sim: SimSpec = Field(default_factory=SimSpec)
    targets: TargetSpec = Field(default_factory=TargetSpec)
    fitness: FitnessSpec = Field(default_factory=FitnessSpec)
    haea: HaeaSpec = Field(default_factory=HaeaSpec)
    network: NetworkSpec = Field(default_factory=MlpNetworkSpec)
    training: TrainingSpec = Field(default_factory=TrainingSpec)
    seeded: SeededSpec = Field(default_factory=SeededSpec)
    sequence: SequenceSpec = Field(default_factory=SequenceSpec)
    extensions: dict[str, Any] = Field(
        default_factory=dict,
        description="plug-in config groups (motionlearn.core.spec.register_group): group name "
        "-> its fields; a group at its defaults is left out, and a config without any dumps as before they existed",
    )

    @field_validator("extensions")
    @classmethod
    def _check_extensions(cls, value: dict[str, Any]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name in sorted(value):
            model = CONFIG_GROUPS.get(name)
            if model is None:
                known = ", ".join(sorted(CONFIG_GROUPS)) or "none"
                raise ValueError(
                    f"extensions.{short(name)}: unknown config group (registered: {known}; a plug-in's "
                    "group is registered when its module is imported)"
                )
            try:
                group = value[name] if isinstance(value[name], model) else model.model_validate(value[name])
            except ValidationError as exc:
                err = exc.errors()[0]
                where = ".".join(str(p) for p in err["loc"])
                raise ValueError(
                    f"extensions.{name}{'.' + where if where else ''}: {str(err['msg']).removeprefix('Value error, ')}"
                ) from None
            if group != model():
                out[name] = group
        return out

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data = handler(self)
        if not data.get("extensions"):  # no plug-in group set: the dump (and the digest) of before they existed
            data.pop("extensions", None)
        return data

    def group(self, name: str) -> Any:
        """The plug-in config group ``extensions.<name>``: as set, or its model's defaults."""
        if name not in CONFIG_GROUPS:
            raise KeyError(f"extensions.{name}: no such config group is registered")
        return self.extensions.get(name) or CONFIG_GROUPS[name]()

    @model_validator(mode="after")
    def _check_learner(self) -> RunConfig:
        for i, plant in enumerate(self.robot.joint_plants):
            if not rk4_stable(plant, self.sim.dt):
                # at fault: sim.dt when even the default plant is unstable with it, else the plant's fast pole
                if self.robot.plants is not None:
                    field = f"robot.plants.{i}"
                elif not rk4_stable(Plant(), self.sim.dt):
                    field = "sim.dt"
                else:
                    field = "robot.plant.a1" if plant.a1**2 > 4 * plant.a0 else "robot.plant.a0"
                raise ValueError(
                    f"{field}: RK4 with sim.dt = {self.sim.dt:.4g} s is unstable for the plant "
                    f"{plant.num:.4g}/(s^2 + {plant.a1:.4g} s + {plant.a0:.4g}) (its free response "
                    "grows each step); use a smaller sim.dt or a slower plant (docs/spec.md)"
                )
        if self.network.learner == "rbf" and self.training.grow != "off":
            raise ValueError(
                "training.grow: the rbf learner has one basis function per sample and no hidden layers "
                "to grow; use training.grow = 'off' with network.learner = 'rbf'"
            )
        if self.training.teacher.startswith("grid-"):
            size = 2 ** (self.robot.joints * self.haea.bits)
            if size > TEACHER_GRID_LIMIT:
                raise ValueError(
                    f"training.teacher: {self.training.teacher!r} enumerates 2^(robot.joints x haea.bits) = "
                    f"2^({self.robot.joints} x {self.haea.bits}) = {size} genomes, over the limit 2^20; use "
                    "'haea-coherent' or fewer bits"
                )
        if self.network.pose_inputs and self.training.start != "random":
            raise ValueError(
                "network.pose_inputs: the pose is an input only when movements start from one; set "
                "training.start = 'random' (with 'home' every pose is 0)"
            )
        return self


class ExperimentSpec(Frozen):
    """What a researcher submits: a protocol, overrides of its config, a sweep, runs and a seed."""

    protocol: str = Field(description="a protocol name (GET /protocols); checked when the experiment is planned")
    runs: int = Field(30, ge=1, le=1000)
    seed: int = Field(0, ge=0, le=MAX_SEED, description="0 ... 2^53 - 1: an integer every JSON reader reads exactly")
    set: dict[str, Any] = Field(
        default_factory=dict, description="field path -> value, applied to every cell (like --set)"
    )
    sweep: dict[str, list[Any]] = Field(
        default_factory=dict, description="field path -> values: a grid of cells replacing the protocol's own"
    )
    name: Annotated[str | None, AfterValidator(checked_text)] = Field(
        None,
        max_length=200,
        json_schema_extra={"pattern": NO_CONTROL_PATTERN},
        description="free text; control characters (C0, C1, bidi overrides) are refused",
    )

    @field_validator("sweep")
    @classmethod
    def _nonempty_axes(cls, v: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in v.items():
            if not values:
                raise ValueError(f"sweep[{short(key)!r}] has no values")
            seen = [json.dumps(value, sort_keys=True) for value in values]
            if len(set(seen)) != len(seen):  # two identical cells (the document says uniqueItems)
                twice = next(value for value in seen if seen.count(value) > 1)
                raise ValueError(f"sweep[{short(key)!r}] repeats the value {short(twice)}")
        return v

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
