"""Experiments: submit (or estimate), list (filter, search, sort), edit, status (ETag + long-poll), results,
runs, cancel."""

from __future__ import annotations

import math
from collections import OrderedDict
from functools import partial
from typing import Annotated, Any, Literal

import anyio.to_thread
from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError

from motionlearn.study.estimate import estimate
from motionlearn.study.experiment import plan, summarize
from motionlearn.report.query import MAX_FILTER
from motionlearn.core.results import Cell
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import SpecError
from motionlearn.report.tables import summary_csv
from motionlearn.core.text import short
from services.api.deps import (
    ExperimentId,
    SettingsDep,
    StoreDep,
    etag_tokens,
    field_name,
    require_read,
    require_write,
)
from services.api.experiment_reads import ExperimentReads
from services.api.pages import MAX_CURSOR_LENGTH, BadCursor, decode_cursor, encode_cursor
from services.api.search import FactsCache, parsed_filter, parsed_sort, search
from services.api.schemas import (
    ErrorOut,
    Estimate,
    ExperimentCreated,
    ExperimentList,
    ExperimentOut,
    ExperimentPatch,
    ExperimentResults,
    MatchedCell,
    RunList,
    RunOut,
    Status,
    experiment_out,
    finite,
    run_fields,
)
from services.limits import LimitExceeded, check, check_grid
from services.store.abstract_store import (
    CANCELLED,
    SORT_KEYS,
    TERMINAL,
    UNCHANGED,
    AbstractStore,
    ExperimentInfo,
)

MAX_WAIT_SECONDS = 60.0
MAX_OFFSET = 1_000_000_000
"""Largest page offset (a bigger integer overflowed SQLite's INTEGER: a 500, found by tests/reliability)."""

NOT_FOUND = {404: {"model": ErrorOut, "description": "unknown experiment"}}

router = APIRouter(prefix="/experiments", tags=["experiments"])


def experiment_url(request: Request, experiment_id: str) -> str:
    return str(request.url_for("get_experiment", experiment_id=experiment_id))


def _out(request: Request, info: ExperimentInfo) -> ExperimentOut:
    return experiment_out(info, experiment_url(request, info.id))


# ------------------------------------------------------------------ validation


SHORT_PATH = 60
"""A field path is repeated up to this many characters (the longest real one has 32)."""


def _spec_error(loc: tuple[Any, ...], message: str, type_: str = "spec_error") -> RequestValidationError:
    return RequestValidationError([{"loc": ("body", *loc), "msg": message, "type": type_}])


def validated_plan(spec: ExperimentSpec) -> list[Cell]:
    """plan(spec) with its SpecError (an unknown protocol, a bad field) turned into a 422 naming the field."""
    try:
        return plan(spec)
    except SpecError as exc:
        path = short(exc.path, SHORT_PATH)  # a 5,000-character key: its prefix, in loc and message alike
        head, _, rest = path.partition(".")
        loc = (head, rest) if head in ("set", "sweep") and rest else (path,)
        raise _spec_error(loc, f"{path}: {exc.message}") from None


def checked_plan(spec: ExperimentSpec, settings: Any) -> list[Cell]:
    """validated_plan(spec), then the service's protective limits (services/limits.py, every one a Settings field:
    sizes, a cost model, the worst-case cost estimate of motionlearn.study.estimate), each broken limit a 422 item
    naming it, before anything is written."""
    try:
        check_grid(spec, settings)  # a sweep's grid, before it is expanded
        cells = validated_plan(spec)
        check(spec, cells, settings)
    except LimitExceeded as exc:
        raise RequestValidationError([problem.error() for problem in exc.problems]) from None
    return cells


# ------------------------------------------------------------------ ETags


def etag_for(version: int) -> str:
    return f'"v{version}"'


def etag_versions(if_none_match: str | None) -> set[int] | None:
    """Versions named by an If-None-Match header; None for '*' (matches any)."""
    tokens = etag_tokens(if_none_match)
    if tokens is None:
        return None
    return {int(t[1:]) for t in tokens if t.startswith("v") and t[1:].isdigit()}


# ------------------------------------------------------------------ endpoints


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=ExperimentCreated,
    dependencies=[Depends(require_write)],
    responses={
        200: {
            "model": ExperimentCreated,
            "description": "an earlier request with this Idempotency-Key: same experiment",
        },
        409: {"model": ErrorOut, "description": "Idempotency-Key already used with a different spec"},
        422: {"description": "invalid spec: each error's loc / field names the field and msg its limit"},
    },
    summary="Submit an experiment",
)
def create_experiment(
    spec: ExperimentSpec,
    request: Request,
    response: Response,
    store: StoreDep,
    settings: SettingsDep,
    idempotency_key: Annotated[
        str | None, Header(max_length=200, description="retries with the same key return the same experiment")
    ] = None,
) -> ExperimentCreated:
    """Validate the spec (including every cell's config), then queue its cells x runs. Nothing is written for a
    rejected spec. Returns 202 with a Location header; 200 for a retry carrying an Idempotency-Key already used."""
    cells = checked_plan(spec, settings)
    try:
        info, created = store.create_experiment(
            spec, len(cells), idempotency_key=idempotency_key or None, max_attempts=settings.max_attempts
        )
    except ValueError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    url = experiment_url(request, info.id)
    response.status_code = status.HTTP_202_ACCEPTED if created else status.HTTP_200_OK
    response.headers["Location"] = url
    return ExperimentCreated(id=info.id, url=url, status=info.status)


@router.post(
    "/estimate",
    response_model=Estimate,
    dependencies=[Depends(require_read)],
    responses={422: {"description": "invalid spec: each error's loc / field names the field"}},
    summary="Plan and cost of a spec, without storing anything (a dry run of POST /experiments)",
)
def estimate_experiment(spec: ExperimentSpec, settings: SettingsDep) -> Estimate:
    """The cells the spec plans, its runs and its worst-case cost from the protocols' cost models, and whether the
    server's limits would accept it. Nothing is written; an invalid spec is the same 422 as POST /experiments."""
    try:
        check_grid(spec, settings)  # a grid over max_cells is not expanded (expanding it is work too)
    except LimitExceeded as exc:
        for key, values in spec.sweep.items():  # every value checked on its own axis: as many cells as values
            validated_plan(spec.model_copy(update={"sweep": {key: values}}))
        grid = math.prod(len(values) for values in spec.sweep.values())
        return Estimate(
            protocol=spec.protocol,
            cells=[],
            runs=grid * spec.runs,
            evaluations=0,
            pattern_updates_worst=0,
            cpu_seconds=0.0,
            run_seconds_max=0.0,
            within_limits=False,
            problems=[_problem(q.error()) for q in exc.problems],
        )
    cells = validated_plan(spec)
    problems: list[dict[str, Any]] = []
    try:
        check(spec, cells, settings)
    except LimitExceeded as exc:
        problems = [problem.error() for problem in exc.problems]
    est = estimate(spec, cells)  # a protocol without a cost model counts 0 s here (its problem above says so)
    per_cell = {c.cell: c.seconds for c in est.cells}
    return Estimate(
        protocol=spec.protocol,
        cells=[
            {"index": c.index, "label": c.label, "params": c.overrides, "run_seconds": per_cell.get(c.index)}
            for c in cells
        ],
        runs=est.runs,
        evaluations=est.evaluations,
        pattern_updates_worst=est.pattern_updates_worst,
        cpu_seconds=est.seconds_estimate,
        run_seconds_max=est.run_seconds_max,
        within_limits=not problems,
        problems=[_problem(p) for p in problems],
    )


def _problem(error: dict[str, Any]) -> dict[str, Any]:
    return {**error, "loc": list(error["loc"]), "field": field_name(error["loc"])}


SORT_PATTERN = r"^(" + "|".join(SORT_KEYS) + r"|metrics\.[A-Za-z0-9_.\-]{1,100})$"
FILTER_HELP = (
    "terms joined by and, as MLflow's search filter: params.<key> (the cell's value), metrics.<name> "
    "(the cell's mean over its succeeded runs), tags.<key> / tag, status, protocol, name, id, created, "
    "updated, finished; e.g. params.network.learning_rate = 0.05 and metrics.DT_m < 30 and tag = 'faithful' "
    "and status = 'finished' and created > '2026-12-01'. An experiment matches when one of its cells "
    "satisfies every params and metrics term together; docs/api.md has the grammar. A bad term is a 422 "
    "naming it and what is allowed"
)


@router.get("", response_model=ExperimentList, dependencies=[Depends(require_read)], summary="List experiments")
def list_experiments(
    request: Request,
    store: StoreDep,
    status_: Annotated[Status | None, Query(alias="status")] = None,
    protocol: Annotated[str | None, Query(max_length=100, description="only this protocol's")] = None,
    tag: Annotated[str | None, Query(max_length=40, description="only those with this tag")] = None,
    q: Annotated[
        str | None,
        Query(max_length=200, description="a word of the name, the notes or the id (case-insensitive substring)"),
    ] = None,
    filter_: Annotated[str | None, Query(alias="filter", max_length=MAX_FILTER, description=FILTER_HELP)] = None,
    sort: Annotated[
        str,
        Query(
            max_length=120,
            pattern=SORT_PATTERN,
            description="created (default), name, protocol, status, or metrics.<name> (e.g. "
            "metrics.DT_m: by the experiment's matching cells' mean, the smallest for asc and "
            "the largest for desc; experiments without it last)",
        ),
    ] = "created",
    order: Annotated[Literal["asc", "desc"], Query(description="desc (default: newest first) or asc")] = "desc",
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET, description="skip this many (by position; prefer cursor)")] = 0,
    cursor: Annotated[
        str | None,
        Query(
            min_length=1,
            max_length=MAX_CURSOR_LENGTH,
            pattern=r"^[A-Za-z0-9_-]+$",
            description="next_cursor of the previous page (the same sort and order): "
            "the experiments after its last one",
        ),
    ] = None,
) -> ExperimentList:
    """One page at a time, filtered and sorted (ties: newest first, then by id); ``total`` counts every match.
    Keyset pagination: ``next`` (``next_cursor``) is the page after this one's last experiment, so a client
    walking the list while others submit sees none twice and misses none. ``cursor`` and ``offset`` exclude each
    other; an unknown query parameter, or a cursor that is not a ``next_cursor`` of this sort and order, is a 422
    naming it. With a filter on params or metrics, or a metric sort, ``cells`` lists the matching cells of the
    page's experiments with the means of the metrics named."""
    flt = parsed_filter(filter_)
    sort = parsed_sort(sort)
    after = None
    if cursor is not None:
        if offset:
            raise _query_error("offset", "offset and cursor exclude each other: follow next_cursor without offset")
        try:
            after = decode_cursor(cursor, sort, order)
        except BadCursor as exc:
            raise _query_error("cursor", str(exc)) from None
    cache = getattr(request.app.state, "search_cache", None)
    if cache is None:  # a race here makes two caches, one of them kept: harmless
        cache = request.app.state.search_cache = FactsCache()
    found = search(
        store,
        cache,
        flt,
        sort=sort,
        descending=order == "desc",
        limit=limit + 1,
        offset=offset,
        after=after,
        status=status_,
        protocol=protocol or None,
        tag=tag or None,
        query=q or None,
    )
    page, more = found.items[:limit], len(found.items) > limit
    next_cursor = encode_cursor(sort, order, found.positions[limit - 1]) if more else None
    next_url = (
        str(request.url.remove_query_params("offset").include_query_params(limit=limit, cursor=next_cursor))
        if more
        else None
    )
    named = sorted(
        {t.key for t in flt.cell_terms if t.kind == "metric"}
        | ({sort.removeprefix("metrics.")} if sort.startswith("metrics.") else set())
    )
    cells = (
        None
        if found.cells is None
        else [
            MatchedCell(
                experiment=info.id,
                cell=c.index,
                label=c.label,
                runs=c.runs,
                metrics={m: c.metrics.get(m) for m in named},
            )
            for info in page
            for c in found.cells[info.id]
        ]
    )
    return ExperimentList(
        items=[_out(request, i) for i in page],
        total=found.total,
        limit=limit,
        offset=offset,
        next=next_url,
        next_cursor=next_cursor,
        cells=cells,
    )


def _query_error(name: str, message: str) -> RequestValidationError:
    return RequestValidationError([{"loc": ("query", name), "msg": message, "type": "value_error"}])


@router.patch(
    "/{experiment_id}",
    response_model=ExperimentOut,
    dependencies=[Depends(require_write)],
    responses={**NOT_FOUND, 422: {"description": "a field over its limit or with control characters: loc names it"}},
    summary="Edit the name, tags or notes (never the spec or the runs)",
)
def update_experiment(
    experiment_id: ExperimentId, patch: ExperimentPatch, request: Request, store: StoreDep
) -> ExperimentOut:
    """Only the fields present in the body change; ``null`` clears the name or the notes, ``[]`` the tags.
    The version (ETag) bumps when something changed."""
    given = patch.model_fields_set
    info = store.update_experiment(
        experiment_id,
        name=patch.name if "name" in given else UNCHANGED,
        tags=(patch.tags or []) if "tags" in given else UNCHANGED,
        notes=(patch.notes or None) if "notes" in given else UNCHANGED,
    )
    return _out(request, info)


@router.get(
    "/{experiment_id}",
    response_model=ExperimentOut,
    dependencies=[Depends(require_read)],
    responses={**NOT_FOUND, 304: {"description": "If-None-Match names the current version"}},
    summary="Status and progress (ETag, long-poll)",
)
async def get_experiment(
    experiment_id: ExperimentId,
    request: Request,
    store: StoreDep,
    wait: Annotated[
        float | None,
        Query(
            ge=0,
            le=MAX_WAIT_SECONDS,
            description="long-poll: wait up to this many "
            "seconds for a version other than If-None-Match's (or the current)",
        ),
    ] = None,
    if_none_match: Annotated[str | None, Header()] = None,
) -> Any:
    settings = request.app.state.settings  # not a dependency: one fewer for FastAPI to solve on every poll
    if wait and wait > settings.max_wait_seconds:
        raise RequestValidationError(
            [
                {
                    "loc": ("query", "wait"),
                    "type": "less_than_equal",
                    "msg": f"wait must be at most {settings.max_wait_seconds:g} seconds "
                    "(setting max_wait_seconds, MOTIONLEARN_MAX_WAIT_SECONDS)",
                    "ctx": {"le": settings.max_wait_seconds},
                }
            ]
        )
    # the cached path: no commit since the info was read (the store proves it without a query or a thread);
    # else one read of the store per experiment and commit stamp, shared by the requests that read that stamp
    info = await _experiment_reads(request).current(store, experiment_id)
    known = etag_versions(if_none_match)
    if wait and info.status not in TERMINAL:  # a terminal experiment changes no more
        base = info.version if not known or info.version in known else None
        if base is not None:
            info = await anyio.to_thread.run_sync(
                partial(store.wait_for_change, experiment_id, base, wait), limiter=request.app.state.wait_limiter
            )
    headers = {"ETag": etag_for(info.version), "Cache-Control": "no-cache"}
    if if_none_match is not None and (known is None or info.version in known):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
    return Response(_body(request, info), media_type="application/json", headers=headers)


def _experiment_reads(request: Request) -> ExperimentReads:
    """The app's ExperimentReads (made on the event loop, the only place that uses it: no race)."""
    reads = getattr(request.app.state, "experiment_reads", None)
    if reads is None:
        reads = request.app.state.experiment_reads = ExperimentReads()
    return reads


BODY_CACHE_SIZE = 512
"""Serialized experiments kept in memory, by (id, version, base URL): a poll of an unchanged experiment costs
one indexed version read (the store caches the rest) and no serialization."""


def _body(request: Request, info: ExperimentInfo) -> bytes:
    """The JSON of GET /experiments/{id} for this version (called on the event loop only: no lock needed)."""
    cache = getattr(request.app.state, "experiment_bodies", None)
    if cache is None:
        cache = request.app.state.experiment_bodies = OrderedDict()
    key = (info.id, info.version, str(request.base_url))
    body = cache.get(key)
    if body is None:
        body = cache[key] = _out(request, info).model_dump_json().encode()
        while len(cache) > BODY_CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return body


def planned_cells(info: ExperimentInfo, what: str = "the experiment") -> list[Any]:
    """The experiment's cells as this server plans them; 409 naming ``what`` where it no longer plans (its
    protocol changed or is not loaded here)."""
    try:
        return plan(info.spec)
    except (SpecError, KeyError) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, f"{what} no longer plans: {exc}") from None


def summary_of(store: AbstractStore, experiment_id: str) -> tuple[ExperimentInfo, dict[str, Any]]:
    """The experiment and summarize() of its succeeded runs (non-finite numbers kept, as in a local run)."""
    info = store.get_experiment(experiment_id)
    return info, summarize(info.spec, store.experiment_results(experiment_id), planned_cells(info))


CSV_HEADER = "cell,label,group,metric,mean,std,n,values"
NO_LONGER_PLANS = {
    409: {
        "model": ErrorOut,
        "description": "the experiment's protocol is not known to this server any more (a plugin not loaded)",
    }
}


def _csv(experiment_id: str, summary: dict[str, Any]) -> Response:
    return Response(  # CSV keeps inf and nan; JSON has no such numbers: null
        summary_csv(summary),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": f'inline; filename="{experiment_id}-results.csv"'},
    )


@router.get(
    "/{experiment_id}/results",
    response_model=ExperimentResults,
    dependencies=[Depends(require_read)],
    responses={**NOT_FOUND, **NO_LONGER_PLANS},
    summary="Summary: mean ± std of each metric per cell (and group) over the succeeded runs",
)
def get_results(
    experiment_id: ExperimentId,
    store: StoreDep,
    fmt: Annotated[Literal["json", "csv"], Query(alias="format", include_in_schema=False)] = "json",
) -> Any:
    """JSON. (``?format=csv`` is kept for older clients and is the same as GET …/results.csv.)"""
    info, summary = summary_of(store, experiment_id)
    if fmt == "csv":
        return _csv(experiment_id, summary)
    return finite({"experiment_id": info.id, "status": info.status, "complete": info.status in TERMINAL, **summary})


@router.get(
    "/{experiment_id}/results.csv",
    response_class=Response,
    dependencies=[Depends(require_read)],
    responses={
        200: {
            "description": "one line per cell (and group) and metric: " + CSV_HEADER,
            "content": {"text/csv": {"schema": {"type": "string"}, "example": CSV_HEADER + "\n"}},
        },
        **NOT_FOUND,
        **NO_LONGER_PLANS,
    },
    summary="The same summary as CSV (inf and nan kept)",
)
def get_results_csv(experiment_id: ExperimentId, store: StoreDep) -> Response:
    _, summary = summary_of(store, experiment_id)
    return _csv(experiment_id, summary)


RUNS_PAGE = 100
MAX_RUNS_PAGE = 1000
CURSOR_PATTERN = r"^c[0-9]{1,9}-r[0-9]{1,9}$"


@router.get(
    "/{experiment_id}/runs",
    response_model=RunList,
    dependencies=[Depends(require_read)],
    responses=NOT_FOUND,
    summary="The experiment's runs, a page at a time",
)
def list_runs(
    experiment_id: ExperimentId,
    request: Request,
    store: StoreDep,
    status_: Annotated[Status | None, Query(alias="status")] = None,
    cell: Annotated[int | None, Query(ge=0, le=MAX_OFFSET, description="only this cell's runs")] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_RUNS_PAGE, description="runs per page")] = RUNS_PAGE,
    cursor: Annotated[
        str | None,
        Query(pattern=CURSOR_PATTERN, description="next_cursor of the previous page: the runs after that one"),
    ] = None,
) -> RunList:
    """In (cell_index, run_index) order; ``next`` is the URL of the following page (keyset pagination: a page is
    the same whatever ran or finished meanwhile)."""
    after = None
    if cursor:
        c, r = cursor[1:].split("-r")
        after = (int(c), int(r))
    runs = store.list_runs(experiment_id, status=status_, cell=cell, after=after, limit=limit + 1)  # 404 if unknown
    page, more = runs[:limit], len(runs) > limit
    next_cursor = f"c{page[-1].cell_index}-r{page[-1].run_index}" if more else None
    next_url = str(request.url.include_query_params(cursor=next_cursor, limit=limit)) if more else None
    return RunList(
        items=[RunOut(**run_fields(run, str(request.url_for("get_run", run_id=run.id)))) for run in page],
        limit=limit,
        next=next_url,
        next_cursor=next_cursor,
    )


@router.post(
    "/{experiment_id}/cancel",
    response_model=ExperimentOut,
    dependencies=[Depends(require_write)],
    responses={**NOT_FOUND, 409: {"model": ErrorOut, "description": "the experiment already finished"}},
    summary="Cancel: queued and running runs become cancelled at once (workers stop theirs)",
)
def cancel_experiment(experiment_id: ExperimentId, request: Request, store: StoreDep) -> ExperimentOut:
    info = store.get_experiment(experiment_id)
    if info.status in TERMINAL and info.status != CANCELLED:
        raise HTTPException(status.HTTP_409_CONFLICT, f"experiment {experiment_id} already {info.status}")
    return _out(request, store.cancel_experiment(experiment_id))
