"""GET /experiments/{id}/export.csv and GET /export.csv?ids=…: runs in long form (motionlearn.export)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi.responses import Response

from motionlearn.experiment import get_protocol, plan
from motionlearn.export import FIXED_COLUMNS, Exported, tidy_csv
from motionlearn.spec import SpecError
from services.api.deps import ExperimentId, StoreDep, require_read
from services.api.routes.compare import MAX_COMPARED, split_ids
from services.api.schemas import ErrorOut
from services.store.abstract_store import AbstractStore

router = APIRouter(tags=["experiments"])

IDS_PATTERN = rf"^[0-9a-f]{{12}}(,[0-9a-f]{{12}}){{0,{MAX_COMPARED - 1}}}$"
"""1 to MAX_COMPARED experiment ids (GET /compare's list, one allowed)."""
HEADER = ",".join([*FIXED_COLUMNS, "group.<key>…", "param.<path>…", "metric", "value"])
RESPONSES = {200: {"description": "one line per succeeded run, group and metric: " + HEADER + " (motionlearn/export.py "
                                  "says each column)",
                   "content": {"text/csv": {"schema": {"type": "string"}}}},
             404: {"model": ErrorOut, "description": "an unknown experiment (named)"},
             409: {"model": ErrorOut, "description": "an experiment's protocol is not known here any more"}}


def exported(store: AbstractStore, experiment_id: str) -> Exported:
    info = store.get_experiment(experiment_id)
    try:
        cells, protocol = plan(info.spec), get_protocol(info.spec.protocol)
    except (SpecError, KeyError) as exc:  # the protocol changed or is not loaded here
        raise HTTPException(status.HTTP_409_CONFLICT, f"experiment {experiment_id} no longer plans: {exc}") from None
    run_ids = {(run.cell_index, run.run_index): run.id for run in store.list_runs(experiment_id, status="succeeded")}
    return Exported(info.id, info.spec, cells, protocol, store.experiment_results(experiment_id), run_ids)


def _csv(body: str, name: str) -> Response:
    return Response(body, media_type="text/csv; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{name}"'})


@router.get("/experiments/{experiment_id}/export.csv", response_class=Response, dependencies=[Depends(require_read)],
            responses=RESPONSES, summary="The experiment's succeeded runs in long form, as CSV (a data frame's form)")
def export_experiment(experiment_id: ExperimentId, store: StoreDep) -> Response:
    return _csv(tidy_csv([exported(store, experiment_id)]), f"{experiment_id}-runs.csv")


@router.get("/export.csv", response_class=Response, dependencies=[Depends(require_read)], responses=RESPONSES,
            summary="Several experiments' succeeded runs in long form, one CSV (parameters the union of theirs)")
def export_experiments(
    store: StoreDep,
    ids: Annotated[str, Query(max_length=13 * MAX_COMPARED, pattern=IDS_PATTERN,
                              description=f"1 to {MAX_COMPARED} experiment ids, comma-separated")],
) -> Response:
    return _csv(tidy_csv([exported(store, i) for i in split_ids(ids)]), "experiments-runs.csv")
