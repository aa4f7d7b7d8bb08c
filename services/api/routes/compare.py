"""GET /compare: experiments side by side (motionlearn.report.compare does the aligning)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request
from fastapi.exceptions import RequestValidationError

from motionlearn.report.compare import align, spec_differences
from services.api.deps import StoreDep, require_read
from services.api.routes.experiments import experiment_url, summary_of
from services.api.schemas import Comparison, CompareExperiment, ErrorOut, experiment_out, finite

MAX_COMPARED = 10
IDS_PATTERN = rf"^[0-9a-f]{{12}}(,[0-9a-f]{{12}}){{1,{MAX_COMPARED - 1}}}$"
"""2 to MAX_COMPARED experiment ids, comma-separated (the schema states it; only a repeated id is refused beyond)."""

router = APIRouter(tags=["experiments"])


def split_ids(ids: str) -> list[str]:
    found = ids.split(",")
    if len(set(found)) != len(found):
        raise RequestValidationError(
            [{"loc": ("query", "ids"), "msg": "ids names an experiment twice", "type": "value_error"}]
        )
    return found


@router.get(
    "/compare",
    response_model=Comparison,
    dependencies=[Depends(require_read)],
    responses={
        404: {"model": ErrorOut, "description": "one of the experiments is unknown (named)"},
        409: {"model": ErrorOut, "description": "an experiment's protocol is not known here any more"},
    },
    summary="Experiments side by side: the spec fields that differ and their summaries aligned by cell",
)
def compare(
    request: Request,
    store: StoreDep,
    ids: Annotated[
        str,
        Query(
            max_length=13 * MAX_COMPARED,
            pattern=IDS_PATTERN,
            description=f"2 to {MAX_COMPARED} experiment ids, comma-separated; the first is the "
            "baseline of the differences",
        ),
    ],
) -> Comparison:
    """Rows are aligned by the protocol's own cell variation (label) and group (e.g. target), whatever the cell
    index; ``difference`` is each experiment's mean minus the first one's. Runs still running are left out of
    the summaries, as in GET /experiments/{id}/results."""
    found = [summary_of(store, experiment_id) for experiment_id in split_ids(ids)]
    experiments = []
    for info, _ in found:
        out = experiment_out(info, experiment_url(request, info.id))
        experiments.append(
            CompareExperiment(
                id=out.id,
                url=out.url,
                name=out.name,
                protocol=out.protocol,
                status=out.status,
                tags=out.tags,
                spec=out.spec,
            )
        )
    return Comparison(
        experiments=experiments,
        differences=spec_differences([info.spec for info, _ in found]),
        rows=finite(align([summary for _, summary in found])),
    )
