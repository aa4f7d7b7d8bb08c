"""The service's protective limits: what one submitted experiment may ask of the machine.

First, the protocol must declare a cost model (``Protocol.cost``, in its own file):
without one the service could neither estimate nor limit its runs, so it refuses
the experiment (a 422 on ``protocol``, type ``no_cost_model``). A spec that
validates may still be absurd for a shared service (a sweep of
millions of cells, 10^7 epochs per network call, a run that would take days).
``check(spec, cells, settings)`` runs before anything is written, after the spec
and every cell's config validated, and raises ``LimitExceeded`` listing every
limit the experiment breaks; the API answers it with a 422 whose items name the
field, the setting (and its environment variable), the limit and the value or
worst-case estimate (``motionlearn.study.estimate``). Request bodies over
``max_body_bytes`` get a 413 before they are even parsed (services/api/app.py).

Limits (``services.settings.Settings``, environment ``MOTIONLEARN_<NAME>``):

=========================  ==========================================================
max_body_bytes             request body (413)
max_cells                  cells of one experiment (a sweep's grid is checked before it expands)
max_runs_per_experiment    cells x runs: the queue rows one experiment creates
max_joints                 robot.joints of any cell
max_population             haea.population of any cell
max_generations            haea.generations of any cell
max_test_targets           training.test_targets of any cell
max_total_evaluations      worst-case HAEA evaluations + network pattern updates of the experiment
max_estimated_hours        worst-case CPU hours of the whole experiment
max_run_hours              worst-case CPU hours of its longest single run
max_result_rows            rows (records, groups, history values) one run's result may hold
=========================  ==========================================================

The defaults accept every protocol of the source at its full size (30 runs,
e.g. ``nn-seeded`` on 2, 3 and 4 DOF: about 1.7e11 pattern updates and 16 CPU
hours in the worst case) with room to spare; docs/reliability.md has the figures.
A limit of 0 or less switches that check off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from motionlearn.study.estimate import Estimate, estimate, human_seconds
from motionlearn.study.protocols.registry import get_protocol
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import get_path

LIMIT_TYPE = "limit_exceeded"
NO_COST_MODEL_TYPE = "no_cost_model"


@dataclass(frozen=True)
class Problem:
    """One broken limit: where (loc inside the body), what (message), and the numbers."""

    loc: tuple[str, ...]
    msg: str
    limit: str
    limit_value: float
    value: float
    type: str = LIMIT_TYPE

    def error(self) -> dict[str, Any]:
        """A pydantic-style error item (the API's 422 shape)."""
        if self.type != LIMIT_TYPE:
            return {"loc": ("body", *self.loc), "msg": self.msg, "type": self.type}
        return {
            "loc": ("body", *self.loc),
            "msg": self.msg,
            "type": LIMIT_TYPE,
            "ctx": {
                "limit": self.limit,
                "limit_value": self.limit_value,
                "value": self.value,
                "setting": env_name(self.limit),
            },
        }


class LimitExceeded(ValueError):
    """The experiment breaks one or more limits; ``problems`` lists them, ``estimate`` is its cost."""

    def __init__(self, problems: list[Problem], estimate: Estimate | None = None) -> None:
        self.problems = problems
        self.estimate = estimate
        super().__init__("; ".join(p.msg for p in problems))


def env_name(setting: str) -> str:
    return f"MOTIONLEARN_{setting.upper()}"


def _on(limit: float | None) -> bool:
    return limit is not None and limit > 0


def _limit_text(name: str, value: float) -> str:
    shown = f"{value:g}" if isinstance(value, float) else str(value)
    return f"the limit {shown} (setting {name}, {env_name(name)})"


def _where(spec: ExperimentSpec, path: str) -> tuple[str, ...]:
    """The body location a config value came from: the sweep, the set, or the protocol's own cells."""
    if path in spec.sweep:
        return ("sweep", path)
    if path in spec.set:
        return ("set", path)
    return ("protocol",)


def check_grid(spec: ExperimentSpec, settings: Any) -> None:
    """Before the spec is expanded: a sweep's grid against max_cells (expanding it is work too)."""
    limit = getattr(settings, "max_cells", None)
    if spec.sweep and _on(limit):
        grid = math.prod(len(values) for values in spec.sweep.values())
        if grid > limit:
            raise LimitExceeded(
                [
                    Problem(
                        ("sweep",),
                        f"the sweep's grid has {grid} cells, more than {_limit_text('max_cells', limit)}",
                        "max_cells",
                        limit,
                        grid,
                    )
                ]
            )


CONFIG_LIMITS = (
    ("max_joints", "robot.joints"),
    ("max_population", "haea.population"),
    ("max_generations", "haea.generations"),
    ("max_test_targets", "training.test_targets"),
)


def check_cost_model(spec: ExperimentSpec) -> None:
    """The protocol declares a cost model, or the service refuses it (whatever the limits say)."""
    if get_protocol(spec.protocol).cost is None:
        raise LimitExceeded(
            [
                Problem(
                    ("protocol",),
                    f"protocol {spec.protocol!r} declares no cost model "
                    "(Protocol.cost), so the service can neither estimate nor limit its runs; "
                    "declare one in the protocol's file (docs/architecture.md, \"Adding a "
                    'protocol")',
                    "cost_model",
                    0,
                    0,
                    type=NO_COST_MODEL_TYPE,
                )
            ]
        )


def check(spec: ExperimentSpec, cells: list[Any], settings: Any) -> Estimate:
    """Every limit against the planned cells; returns the worst-case estimate, raises LimitExceeded."""
    check_cost_model(spec)
    problems: list[Problem] = []
    try:
        check_grid(spec, settings)
    except LimitExceeded as exc:
        problems.extend(exc.problems)
    limit = getattr(settings, "max_cells", None)
    if not spec.sweep and _on(limit) and len(cells) > limit:
        problems.append(
            Problem(
                ("protocol",),
                f"the experiment has {len(cells)} cells, more than {_limit_text('max_cells', limit)}",
                "max_cells",
                limit,
                len(cells),
            )
        )
    limit = getattr(settings, "max_runs_per_experiment", None)
    runs = len(cells) * spec.runs
    if _on(limit) and runs > limit:
        problems.append(
            Problem(
                ("runs",),
                f"{len(cells)} cells x {spec.runs} runs = {runs} runs, more than "
                f"{_limit_text('max_runs_per_experiment', limit)}",
                "max_runs_per_experiment",
                limit,
                runs,
            )
        )
    for name, path in CONFIG_LIMITS:
        limit = getattr(settings, name, None)
        if not _on(limit):
            continue
        worst = max(cells, key=lambda c: get_path(c.config, path))
        value = get_path(worst.config, path)
        if value > limit:
            problems.append(
                Problem(
                    _where(spec, path),
                    f"{path} = {value} (cell {worst.index}) exceeds {_limit_text(name, limit)}",
                    name,
                    limit,
                    value,
                )
            )

    est = estimate(spec, cells)
    limit = getattr(settings, "max_total_evaluations", None)
    if _on(limit) and est.total_work > limit:
        problems.append(
            Problem(
                (),
                f"in the worst case the experiment does {est.evaluations:.3g} HAEA evaluations "
                f"+ {est.pattern_updates_worst:.3g} network pattern updates = {est.total_work:.3g}, "
                f"more than {_limit_text('max_total_evaluations', limit)}; fewer runs, cells, "
                "targets, generations or network.max_iterations fit",
                "max_total_evaluations",
                limit,
                est.total_work,
            )
        )
    limit = getattr(settings, "max_estimated_hours", None)
    if _on(limit) and est.cpu_hours > limit:
        problems.append(
            Problem(
                (),
                f"the experiment is estimated to take up to {human_seconds(est.seconds_estimate)} "
                f"of CPU time ({est.cpu_hours:.1f} CPU hours, worst case), more than "
                f"{_limit_text('max_estimated_hours', limit)}",
                "max_estimated_hours",
                limit,
                round(est.cpu_hours, 3),
            )
        )
    limit = getattr(settings, "max_run_hours", None)
    if _on(limit) and est.run_seconds_max / 3600.0 > limit:
        longest = max(est.cells, key=lambda c: c.seconds)
        problems.append(
            Problem(
                (),
                f"one run of cell {longest.cell} ({longest.label}) is estimated to take up to "
                f"{human_seconds(longest.seconds)} of CPU time (worst case), more than "
                f"{_limit_text('max_run_hours', limit)}",
                "max_run_hours",
                limit,
                round(longest.seconds / 3600.0, 3),
            )
        )
    limit = getattr(settings, "max_result_rows", None)
    if _on(limit) and est.cells:
        biggest = max(est.cells, key=lambda c: c.result_rows)
        if biggest.result_rows > limit:
            problems.append(
                Problem(
                    (),
                    f"one run of cell {biggest.cell} ({biggest.label}) would store up to "
                    f"{biggest.result_rows} result rows, more than "
                    f"{_limit_text('max_result_rows', limit)}",
                    "max_result_rows",
                    limit,
                    biggest.result_rows,
                )
            )
    if problems:
        raise LimitExceeded(problems, est)
    return est
