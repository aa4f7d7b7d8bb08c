"""The filter language's experiment-wide terms (``motionlearn.report.query``: status, protocol, name, id, times, tags)
as SQLAlchemy conditions on the experiments table. Parameters and metrics are per cell and need the protocol's
plan and the runs' results: the API evaluates those (``services/api/search.py``); the store never needs
protocol code."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from sqlalchemy import exists, func, literal, not_, or_, select

from motionlearn.report.query import Term
from services.store.dbmodels import Experiment

_ESCAPE = "\\"


def _glob(pattern: str) -> str:
    """A LIKE pattern (% any run, _ one character) as SQLite's case-sensitive GLOB."""
    special = {"%": "*", "_": "?", "*": "[*]", "?": "[?]", "[": "[[]"}
    return "".join(special.get(ch, ch) for ch in pattern)


def _text(column: Any, op: str, value: Any) -> Any:
    if op == "=":
        return column == value
    if op == "!=":
        return or_(column != value, column.is_(None))
    if op == "in":
        return column.in_(value)
    if op == "not in":
        return or_(column.not_in(value), column.is_(None))
    if op == "like":
        return column.op("GLOB")(_glob(value))
    if op == "ilike":
        return column.ilike(value)
    raise ValueError(f"no SQL for {op}")


def _time(column: Any, op: str, value: Any) -> Any:
    if isinstance(value, tuple):  # a whole day: [start, end)
        inside = (column >= value[0]) & (column < value[1])
        return inside if op == "=" else not_(inside)
    return {
        "=": column == value,
        "!=": column != value,
        "<": column < value,
        "<=": column <= value,
        ">": column > value,
        ">=": column >= value,
    }[op]


def _tag(op: str, value: Any) -> Any:
    labels = func.json_each(Experiment.tags).table_valued("value")
    positive = {"=": "=", "!=": "=", "in": "in", "not in": "in", "like": "like", "ilike": "ilike"}[op]
    has = exists(select(literal(1)).select_from(labels).where(_text(labels.c.value, positive, value)))
    return not_(has) if op in ("!=", "not in") else has


def where(terms: Iterable[Term]) -> list[Any]:
    """One condition per experiment-wide term (per-cell terms are left out: ValueError if one is given)."""
    out = []
    columns = {
        "status": Experiment.status,
        "protocol": Experiment.protocol,
        "name": Experiment.name,
        "id": Experiment.id,
        "created": Experiment.created_at,
        "updated": Experiment.updated_at,
        "finished": Experiment.finished_at,
    }
    for term in terms:
        if term.kind == "tag":
            out.append(_tag(term.op, term.value))
        elif term.kind == "attr" and term.key in ("created", "updated", "finished"):
            out.append(_time(columns[term.key], term.op, term.value))
        elif term.kind == "attr":
            out.append(_text(columns[term.key], term.op, term.value))
        else:
            raise ValueError(f"{term.text}: a per-cell term has no SQL here")
    return out
