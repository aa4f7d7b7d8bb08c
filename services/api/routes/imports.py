"""``POST /experiments/import``: one experiment of a committed report into this service's store (``motionlearn
import --server``; ``--data-dir`` calls the same ``services.api.importing.prepare`` and store function)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.exceptions import RequestValidationError

from services.api.deps import SettingsDep, StoreDep, require_write
from services.api.schemas import ErrorOut
from services.api.importing import ImportDocument, ImportedOut, ImportProblem, prepare
from services.limits import LimitExceeded, check_grid

router = APIRouter(prefix="/experiments", tags=["experiments"])


def import_problem(exc: ImportProblem) -> RequestValidationError:
    loc = ("body", *[part for part in exc.field.replace("[", ".").replace("]", "").split(".") if part])
    return RequestValidationError([{"loc": loc, "msg": exc.message, "type": "import_error"}])


@router.post(
    "/import",
    status_code=status.HTTP_201_CREATED,
    response_model=ImportedOut,
    dependencies=[Depends(require_write)],
    responses={
        200: {
            "model": ImportedOut,
            "description": "these numbers were imported before: that experiment, nothing written",
        },
        422: {
            "description": "a field of the document, or what this installation cannot take (an unknown "
            "protocol, other cells, a metric it does not have): loc names it"
        },
        501: {"model": ErrorOut, "description": "this service's store cannot import"},
    },
    summary="Import one experiment of a committed report (succeeded, with its runs' metrics)",
)
def import_experiment(
    document: ImportDocument, request: Request, response: Response, store: StoreDep, settings: SettingsDep
) -> ImportedOut:
    """The experiment of a report (``motionlearn import`` sends each one): checked against this installation's
    protocols, its runs rebuilt from the report's per-run values, stored as a succeeded experiment tagged
    ``report:<folder>`` and ``imported``. Idempotent: the same numbers again return the experiment already
    imported (200) and write nothing; existing experiments are never changed."""

    try:
        check_grid(document.spec, settings)  # a sweep's grid before it is expanded
        prepared = prepare(document)
    except LimitExceeded as exc:  # the spec sits under "spec" in an import's body: its fields are named there
        raise RequestValidationError(
            [{**e, "loc": ("body", "spec", *e["loc"][1:])} for e in (problem.error() for problem in exc.problems)]
        ) from None
    except ImportProblem as exc:
        raise import_problem(exc) from None
    limit = getattr(settings, "max_runs_per_experiment", 0) or 0
    if 0 < limit < prepared.cells * prepared.spec.runs:
        raise RequestValidationError(
            [
                {
                    "loc": ("body", "spec", "runs"),
                    "type": "limit_exceeded",
                    "msg": f"{prepared.cells} cells x {prepared.spec.runs} runs = {prepared.cells * prepared.spec.runs} "
                    f"runs, over the limit of {limit} (setting max_runs_per_experiment, "
                    "MOTIONLEARN_MAX_RUNS_PER_EXPERIMENT)",
                }
            ]
        )
    try:
        info, created = store.import_experiment(prepared)
    except NotImplementedError as exc:
        raise HTTPException(status.HTTP_501_NOT_IMPLEMENTED, str(exc)) from None
    response.status_code = status.HTTP_201_CREATED if created else status.HTTP_200_OK
    url = str(request.url_for("get_experiment", experiment_id=info.id))
    response.headers["Location"] = url
    return ImportedOut(id=info.id, url=url, created=created, name=info.name, tags=list(info.tags))
