"""GET /experiments/{id}/export.csv and GET /export.csv?ids=…: runs in long form (motionlearn.report.export); GET /across:
a metric against a parameter over those runs (motionlearn.report.across)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from pydantic import BaseModel, Field

from motionlearn.study.experiment import get_protocol
from motionlearn.report.across import AcrossError, across
from motionlearn.report.export import FIXED_COLUMNS, Exported, tidy_csv, tidy_rows
from services.api.deps import ExperimentId, StoreDep, require_read
from services.api.routes.compare import MAX_COMPARED, split_ids
from services.api.routes.experiments import planned_cells
from services.api.schemas import ErrorOut, finite
from services.store.abstract_store import AbstractStore

router = APIRouter(tags=["experiments"])

IDS_PATTERN = rf"^[0-9a-f]{{12}}(,[0-9a-f]{{12}}){{0,{MAX_COMPARED - 1}}}$"
"""1 to MAX_COMPARED experiment ids (GET /compare's list, one allowed)."""
HEADER = ",".join([*FIXED_COLUMNS, "group.<key>…", "param.<path>…", "metric", "value"])
RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "one line per succeeded run, group and metric: " + HEADER + " (motionlearn/report/export.py "
        "says each column)",
        "content": {"text/csv": {"schema": {"type": "string"}}},
    },
    404: {"model": ErrorOut, "description": "an unknown experiment (named)"},
    409: {"model": ErrorOut, "description": "an experiment's protocol is not known here any more"},
}


def exported(store: AbstractStore, experiment_id: str) -> Exported:
    info = store.get_experiment(experiment_id)
    cells = planned_cells(info, f"experiment {experiment_id}")
    protocol = get_protocol(info.spec.protocol)  # planned: the protocol is registered here
    run_ids = {(run.cell_index, run.run_index): run.id for run in store.list_runs(experiment_id, status="succeeded")}
    return Exported(info.id, info.spec, cells, protocol, store.experiment_results(experiment_id), run_ids)


def _csv(body: str, name: str) -> Response:
    return Response(
        body, media_type="text/csv; charset=utf-8", headers={"Content-Disposition": f'attachment; filename="{name}"'}
    )


@router.get(
    "/experiments/{experiment_id}/export.csv",
    response_class=Response,
    dependencies=[Depends(require_read)],
    responses=RESPONSES,
    summary="The experiment's succeeded runs in long form, as CSV (a data frame's form)",
)
def export_experiment(experiment_id: ExperimentId, store: StoreDep) -> Response:
    return _csv(tidy_csv([exported(store, experiment_id)]), f"{experiment_id}-runs.csv")


@router.get(
    "/export.csv",
    response_class=Response,
    dependencies=[Depends(require_read)],
    responses=RESPONSES,
    summary="Several experiments' succeeded runs in long form, one CSV (parameters the union of theirs)",
)
def export_experiments(
    store: StoreDep,
    ids: Annotated[
        str,
        Query(
            max_length=13 * MAX_COMPARED,
            pattern=IDS_PATTERN,
            description=f"1 to {MAX_COMPARED} experiment ids, comma-separated",
        ),
    ],
) -> Response:
    return _csv(tidy_csv([exported(store, i) for i in split_ids(ids)]), "experiments-runs.csv")


class AcrossPoint(BaseModel):
    experiment: str
    cell: int
    run: int
    x: str = Field(description="the run's value of x, as the long form writes it ('default' where unset)")
    value: float | None = Field(description="the run's metric (over its groups: their mean); null if not finite")


class AcrossValue(BaseModel):
    x: str
    n: int = Field(description="runs with a finite value")
    mean: float | None
    std: float | None = Field(description="sample std (null below two runs)")
    ci95: list[float] | None = Field(description="95 % t interval of the mean (null below two runs)")


class Across(BaseModel):
    x: str
    metric: str
    numeric: bool = Field(description="every x value is a number (a numeric axis), else categories")
    points: list[AcrossPoint]
    values: list[AcrossValue] = Field(description="per x value, in order (numbers ascending, then text)")
    columns: list[str] = Field(
        description="what x can be for these experiments (their parameters, protocol, seed, label)"
    )


@router.get(
    "/across",
    response_model=Across,
    dependencies=[Depends(require_read)],
    responses={404: RESPONSES[404], 409: RESPONSES[409]},
    summary="A metric against a parameter across experiments: each run a point, per value mean ± 95 % CI",
)
def get_across(
    store: StoreDep,
    ids: Annotated[
        str,
        Query(
            max_length=13 * MAX_COMPARED,
            pattern=IDS_PATTERN,
            description=f"1 to {MAX_COMPARED} experiment ids, comma-separated",
        ),
    ],
    x: Annotated[
        str,
        Query(
            min_length=1,
            max_length=200,
            pattern=r"^[A-Za-z0-9_.\-]+$",
            description="a column of the long form: param.<path> (e.g. param.robot.joints), protocol, label or seed",
        ),
    ],
    metric: Annotated[
        str,
        Query(
            min_length=1,
            max_length=100,
            pattern=r"^[A-Za-z0-9_.\-]+$",
            description="a metric the experiments' protocols report (e.g. DT_m)",
        ),
    ],
) -> Any:
    header, lines = tidy_rows([exported(store, i) for i in split_ids(ids)])
    try:
        return finite(across(header, lines, x, metric))
    except AcrossError as exc:
        raise RequestValidationError([{"loc": ("query", exc.field), "msg": str(exc), "type": "value_error"}]) from None
