"""What a run returns and what an experiment is made of: ``RunResult``, ``Cell``, the progress callback.

Plain data, importing nothing (not even the spec model): the store, the API, the
report and the protocols all share these types without loading one another.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    from motionlearn.core.spec import RunConfig

ProgressFn = Callable[[int, int, dict[str, Any]], None]
"""progress(done, total, info): called by long runs (targets trained, queue length...)."""


@dataclass
class RunResult:
    """Everything one run produces. All but ``artifacts`` is JSON."""

    metrics: dict[str, float] = field(default_factory=dict)
    """Scalars per run; the experiment reports mean +- std of each over runs."""
    groups: list[dict[str, Any]] = field(default_factory=list)
    """Per-group scalars, e.g. per target: ``{"key": {"target": 0}, "metrics": {...}}``; summarized per key."""
    histories: dict[str, list[float]] = field(default_factory=dict)
    """Series: fitness per generation, threshold per target..."""
    records: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Row tables: per trained target, per test target..."""
    artifacts: dict[str, bytes] = field(default_factory=dict)
    """Binary results, e.g. ``"weights"``: the networks' state_dict bytes."""

    def to_json(self) -> dict[str, Any]:
        return {
            "metrics": self.metrics,
            "groups": self.groups,
            "histories": self.histories,
            "records": self.records,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], artifacts: dict[str, bytes] | None = None) -> RunResult:
        return cls(
            metrics=dict(data.get("metrics", {})),
            groups=list(data.get("groups", [])),
            histories=dict(data.get("histories", {})),
            records=dict(data.get("records", {})),
            artifacts=dict(artifacts or {}),
        )


@dataclass(frozen=True)
class Cell:
    """One variation of an experiment: its index, the fields it sets, and its validated config."""

    index: int
    overrides: dict[str, Any]
    config: RunConfig

    @property
    def label(self) -> str:
        if not self.overrides:
            return "default"
        return " ".join(f"{k.split('.')[-1]}={_short(v)}" for k, v in self.overrides.items())


def _short(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_short(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_short(v) for v in value) + "]"
    return str(value)


def jsonable(value: Any) -> Any:
    """A config value as JSON holds it: tuples as lists, pydantic models dumped (a spec field's value in a
    label, a note, a report)."""
    if isinstance(value, tuple):
        return [jsonable(v) for v in value]
    if hasattr(value, "model_dump"):
        return value.model_dump(mode="json")
    return value


def json_finite(value: Any) -> Any:
    """Strict JSON: non-finite floats become null, recursively (dict keys as strings, tuples as lists)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_finite(v) for v in value]
    return value
