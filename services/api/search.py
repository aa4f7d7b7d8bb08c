"""The experiment list with a ``motionlearn.report.query`` filter and sort: its experiment-wide terms go to the store as
SQL; its per-cell terms (parameters, metrics) and a sort by a metric are evaluated here, over every experiment the
SQL part matched (at most MAX_CANDIDATES), from each one's planned cells and succeeded results.

Cost: one plan per candidate experiment and, for a metric, one read of its succeeded results (no artifacts), each
kept per (experiment, version) in a small cache of the app (an experiment's version bumps with every run that
ends, so a cached entry is never stale): a second query over the same experiments plans and reads nothing. The
page and ``total`` are then computed in memory; keyset pagination uses the same position (the sort value,
created_at, id) as the store, so ``next_cursor`` pages are consistent.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from fastapi.exceptions import RequestValidationError

from motionlearn.study.experiment import get_protocol, plan
from motionlearn.study.protocols import PROTOCOLS
from motionlearn.report.query import CellFacts, Filter, QueryError, cell_facts, matching_cells, parse, parse_sort
from motionlearn.core.paths import SpecError
from motionlearn.core.speckeys import config_keys
from services.store.abstract_store import SORT_KEYS, STATUSES, AbstractStore, ExperimentInfo, list_position

MAX_CANDIDATES = 2000
"""A filter on parameters or metrics (or a sort by a metric) evaluates at most this many experiments that its
experiment-wide terms match; more is a 422 asking for a narrower filter."""
CACHE_SIZE = 4096
"""Experiments whose cells' parameters and metric means are kept (per app), by (id, version)."""


def known_metrics() -> set[str]:
    """Every metric a registered protocol reports."""
    return {m for name in PROTOCOLS for m in get_protocol(name).metrics}


def known_params() -> set[str]:
    return {key.path for key in config_keys()}


def _error(name: str, exc: QueryError) -> RequestValidationError:
    return RequestValidationError(
        [{"loc": ("query", name), "msg": f"{name}: {exc}", "type": "value_error", "ctx": {"term": exc.term}}]
    )


def parsed_filter(text: str | None) -> Filter:
    """The filter's terms; a 422 naming the bad term and what is allowed."""
    try:
        return parse(text, metrics=known_metrics(), params=known_params(), statuses=STATUSES)
    except QueryError as exc:
        raise _error("filter", exc) from None


def parsed_sort(text: str) -> str:
    try:
        return parse_sort(text, keys=SORT_KEYS, metrics=known_metrics())
    except QueryError as exc:
        raise _error("sort", exc) from None


def needs_cells(flt: Filter, sort: str) -> bool:
    return bool(flt.cell_terms) or sort.startswith("metrics.")


class _Desc:
    """Reverses the order of a value inside a sort key."""

    __slots__ = ("value",)

    def __init__(self, value: Any):
        self.value = value

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Desc) and self.value == other.value

    def __lt__(self, other: _Desc) -> bool:
        return bool(other.value < self.value)


def order_key(position: tuple[Any, datetime, str], sort: str, descending: bool) -> tuple[Any, ...]:
    """The list order as a key (ascending), the same as the store's: the sort value in ``order`` (a metric's
    missing value last either way), then newest first, then id descending."""
    key, created_at, experiment_id = position
    first = (lambda v: _Desc(v)) if descending else (lambda v: v)
    if sort == "created":
        return first(created_at), _Desc(experiment_id)
    if sort.startswith("metrics."):
        return (key is None, first(0.0 if key is None else key), _Desc(created_at), _Desc(experiment_id))
    return first(key), _Desc(created_at), _Desc(experiment_id)


@dataclass
class Found:
    items: list[ExperimentInfo]
    total: int
    positions: list[tuple[Any, datetime, str]]
    cells: dict[str, list[CellFacts]] | None  # per experiment of the page, its matching cells (per-cell search)


class FactsCache:
    """Per (experiment id, version, with metrics) its cells' facts, the CACHE_SIZE most recent; thread-safe (the
    list route runs in the thread pool)."""

    def __init__(self, size: int = CACHE_SIZE):
        self.size = size
        self.items: OrderedDict[Any, list[CellFacts] | None] = OrderedDict()
        self.lock = threading.Lock()

    def get(self, key: Any) -> tuple[bool, list[CellFacts] | None]:
        with self.lock:
            if key not in self.items:
                return False, None
            self.items.move_to_end(key)
            return True, self.items[key]

    def put(self, key: Any, facts: list[CellFacts] | None) -> None:
        with self.lock:
            self.items[key] = facts
            while len(self.items) > self.size:
                self.items.popitem(last=False)


def _facts(cache: FactsCache, store: AbstractStore, info: ExperimentInfo, with_metrics: bool) -> list[CellFacts] | None:
    key = (info.id, info.version, with_metrics)
    hit, facts = cache.get(key)
    if hit:
        return facts
    try:
        cells = plan(info.spec)
        protocol = get_protocol(info.spec.protocol)
    except (SpecError, KeyError):
        facts = None  # it no longer plans here (its protocol is not loaded): no parameter or metric to match
    else:
        results = store.experiment_results(info.id) if with_metrics and info.runs_succeeded else {}
        facts = cell_facts(cells, results, protocol)
    cache.put(key, facts)
    return facts


def search(
    store: AbstractStore,
    cache: FactsCache,
    flt: Filter,
    *,
    sort: str,
    descending: bool,
    limit: int,
    offset: int,
    after: tuple[Any, datetime, str] | None,
    **filters: Any,
) -> Found:
    """One page: the store alone when nothing is per cell, else the store's SQL prefilter and the rest here."""
    if not needs_cells(flt, sort):
        items, total = store.list_experiments(
            limit=limit, offset=offset, sort=sort, descending=descending, after=after, terms=flt.sql_terms, **filters
        )
        return Found(items, total, [list_position(i, sort) for i in items], None)
    candidates, _ = store.list_experiments(limit=MAX_CANDIDATES + 1, terms=flt.sql_terms, **filters)
    if len(candidates) > MAX_CANDIDATES:
        raise RequestValidationError(
            [
                {
                    "loc": ("query", "filter"),
                    "type": "value_error",
                    "msg": f"filter: its status, protocol, tag, name, id and date terms match more than {MAX_CANDIDATES} "
                    "experiments, too many to compare by parameter or metric; narrow them (protocol = '…', "
                    "created > '…', tag = '…')",
                }
            ]
        )
    metric = sort.removeprefix("metrics.") if sort.startswith("metrics.") else None
    with_metrics = metric is not None or any(t.kind == "metric" for t in flt.cell_terms)
    rows = []
    for info in candidates:
        facts = _facts(cache, store, info, with_metrics)
        if facts is None:
            continue
        matched = matching_cells(flt.cell_terms, facts)
        if not matched:
            continue
        if metric is not None:
            values = [c.metrics[metric] for c in matched if metric in c.metrics and math.isfinite(c.metrics[metric])]
            value = (max(values) if descending else min(values)) if values else None
            position: tuple[Any, datetime, str] = (value, info.created_at, info.id)
        else:
            position = list_position(info, sort)
        rows.append((order_key(position, sort, descending), position, info, matched))
    rows.sort(key=lambda row: row[0])
    total = len(rows)
    if after is not None:
        start = order_key(after, sort, descending)
        rows = [row for row in rows if start < row[0]]
    page = rows[offset : offset + limit]
    return Found([row[2] for row in page], total, [row[1] for row in page], {row[2].id: row[3] for row in page})
