"""Runs: info, metrics, histories and records; artifact downloads (the networks' weights)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Header, Request, Response, status

from services.api.deps import ArtifactName, RunId, StoreDep, etag_tokens, require_read
from services.api.schemas import ErrorOut, RunDetail, run_detail

router = APIRouter(prefix="/runs", tags=["runs"], dependencies=[Depends(require_read)])

BINARY = {
    "content": {"application/octet-stream": {}},
    "description": "the artifact's bytes; its sha256 in ETag and X-Content-SHA256",
    "headers": {"X-Content-SHA256": {"description": "sha256 hex of the body", "schema": {"type": "string"}}},
}
NO_ARTIFACT = {
    404: {"model": ErrorOut, "description": "unknown run, or the run has no such artifact"},
    304: {"description": "If-None-Match names the artifact's sha256"},
}


@router.get("/{run_id}", response_model=RunDetail, responses={404: {"model": ErrorOut}}, summary="One run")
def get_run(run_id: RunId, request: Request, store: StoreDep) -> RunDetail:
    run = store.get_run(run_id)
    return run_detail(
        run,
        str(request.url_for("get_run", run_id=run_id)),
        store.get_result(run_id),
        lambda name: str(request.url_for("get_artifact", run_id=run_id, name=name)),
    )


def _artifact(store, run_id: str, name: str, if_none_match: str | None) -> Response:
    data, sha256, fmt = store.get_artifact(run_id, name)  # NotFound (404) names the run or the artifact
    headers = {"ETag": f'"{sha256}"', "X-Content-SHA256": sha256, "X-Artifact-Format": fmt or ""}
    known = etag_tokens(if_none_match)
    if if_none_match is not None and (known is None or sha256 in known):
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
    suffix = ".pt" if fmt == "torch-state-dict" else "" if "." in name else ".bin"
    headers["Content-Disposition"] = f'attachment; filename="{run_id}-{name}{suffix}"'
    return Response(data, media_type="application/octet-stream", headers=headers)


@router.get(
    "/{run_id}/weights",
    response_class=Response,
    responses={200: BINARY, **NO_ARTIFACT},
    summary="Download the run's networks (state_dict bytes)",
)
def get_weights(run_id: RunId, store: StoreDep, if_none_match: Annotated[str | None, Header()] = None) -> Response:
    return _artifact(store, run_id, "weights", if_none_match)


@router.get(
    "/{run_id}/artifacts/{name}",
    response_class=Response,
    responses={200: BINARY, **NO_ARTIFACT},
    summary="Download any artifact of the run",
)
def get_artifact(
    run_id: RunId, name: ArtifactName, store: StoreDep, if_none_match: Annotated[str | None, Header()] = None
) -> Response:
    return _artifact(store, run_id, name, if_none_match)
