"""Dependencies of the routes: the settings and the store built at start-up, and the optional bearer token.

Every dependency here is ``async def``: none blocks, and FastAPI runs a plain ``def`` dependency in its
thread pool, a thread hop per dependency and request (most of a status GET's CPU, measured by
``bench.status_reads``)."""

from __future__ import annotations

import re
import secrets
from typing import Annotated, Any


from fastapi import Depends, HTTPException, Path, Request, status
from fastapi.exceptions import RequestValidationError

from services.settings import Settings
from services.store.abstract_store import AbstractStore


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> AbstractStore:
    store = getattr(request.app.state, "store", None)
    if store is None:  # only between start-up and shutdown is there a store
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the store is not open")
    return store


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[AbstractStore, Depends(get_store)]


def token_of(authorization: str | None) -> str:
    """The token of an ``Authorization: Bearer <token>`` header ('' without one). Not in OpenAPI as a header:
    services/api/openapi.py states the security of each operation from the settings."""
    scheme, _, token = (authorization or "").strip().partition(" ")
    return token.strip() if scheme.lower() == "bearer" else ""


def _check_token(settings: Settings, given: str) -> None:
    if not settings.api_token:
        return
    if not secrets.compare_digest(given.encode(), settings.api_token.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "a valid 'Authorization: Bearer <token>' header is required",
            headers={"WWW-Authenticate": "Bearer"},
        )


def check_write(settings: Settings, token: str) -> None:
    _check_token(settings, token)


def check_read(settings: Settings, token: str) -> None:
    if settings.protect_reads:
        _check_token(settings, token)


async def require_write(request: Request) -> None:
    """Write endpoints need the token when one is configured. (The settings and the header are read from the
    request, not through sub-dependencies: each dependency costs FastAPI some 20 us per request.)"""
    check_write(request.app.state.settings, token_of(request.headers.get("authorization")))


async def require_read(request: Request) -> None:
    """Read endpoints need it too only with MOTIONLEARN_PROTECT_READS=true."""
    check_read(request.app.state.settings, token_of(request.headers.get("authorization")))


TOKEN_CHECKS = {require_read: check_read, require_write: check_write}
"""Each token dependency's check, for a caller outside FastAPI's dependency solving (known_query)."""


def etag_tokens(if_none_match: str | None) -> set[str] | None:
    """The entity tags an If-None-Match header names, unquoted (weak or strong alike); None for '*'."""
    tokens: set[str] = set()
    for token in (if_none_match or "").split(","):
        token = token.strip()
        if token == "*":
            return None
        if token:
            tokens.add(token.removeprefix("W/").strip('"'))
    return tokens


def field_name(loc: tuple[Any, ...] | list[Any]) -> str:
    """A 422 item's ``field``: its loc as a dotted path without the first part (body, query, path, header)."""
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    return ".".join(parts)


# ------------------------------------------------------------------ ids in paths

from services.ids import EXPERIMENT_ID_PATTERN, RUN_ID_PATTERN  # noqa: E402  (one place: the CLI parses them too)

ARTIFACT_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$"
"""The forms of the ids the store makes (``secrets.token_hex(6)``; ``{experiment}-c{cell}-r{run}``) and of
artifact names. A path segment of another form names nothing: a 404 that does not repeat it (a 5,000-character
"id" is not echoed back), where the form is documented as the parameter's pattern."""


def _checked(value: str, pattern: str, what: str, form: str) -> str:
    if re.fullmatch(pattern, value) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no such {what}: {form}")
    return value


RESERVED_EXPERIMENT_PATHS = frozenset({"estimate", "import"})
"""/experiments/<these> are operations of their own: another method there is a 405 naming theirs, not a 404."""


async def experiment_id_path(
    experiment_id: Annotated[
        str,
        Path(
            description="12 hexadecimal digits (POST /experiments gives it)",
            json_schema_extra={"pattern": EXPERIMENT_ID_PATTERN},
        ),
    ],
) -> str:
    if experiment_id in RESERVED_EXPERIMENT_PATHS:
        raise HTTPException(status.HTTP_405_METHOD_NOT_ALLOWED)  # answered with Allow (app._method_not_allowed)
    return _checked(experiment_id, EXPERIMENT_ID_PATTERN, "experiment", "an experiment id is 12 hexadecimal digits")


async def run_id_path(
    run_id: Annotated[
        str,
        Path(
            description="<experiment id>-c<cell>-r<run> (GET /experiments/{id}/runs lists them)",
            json_schema_extra={"pattern": RUN_ID_PATTERN},
        ),
    ],
) -> str:
    return _checked(run_id, RUN_ID_PATTERN, "run", "a run id is <experiment id>-c<cell>-r<run>")


async def artifact_name_path(
    name: Annotated[
        str,
        Path(
            description="an artifact's name (GET /runs/{id} lists them)",
            json_schema_extra={"pattern": ARTIFACT_NAME_PATTERN},
        ),
    ],
) -> str:
    return _checked(
        name, ARTIFACT_NAME_PATTERN, "artifact", "an artifact name is at most 200 letters, digits, '.', '_' or '-'"
    )


ExperimentId = Annotated[str, Depends(experiment_id_path)]
RunId = Annotated[str, Depends(run_id_path)]
ArtifactName = Annotated[str, Depends(artifact_name_path)]


# ------------------------------------------------------------------ query parameters


def _query_names(dependant: Any) -> frozenset[str]:
    names = {field.alias for field in dependant.query_params}
    for sub in dependant.dependencies:
        names |= _query_names(sub)
    return frozenset(names)


async def known_query(request: Request) -> None:
    """Every API route's first dependency: a query parameter the operation does not declare (``?foo=1``, a
    misspelt ``?limt=5``) is a 422 naming it, not silently ignored. The token is checked first where the route
    asks for one (an unauthorised request is a 401 whatever its parameters). Async: no thread-pool hop on
    the status reads, and a request without a query costs one dictionary look-up."""
    if not request.scope.get("query_string"):
        return
    route = request.scope.get("route")
    known = getattr(route, "known_query", None)
    if known is None:
        known = route.known_query = _query_names(route.dependant)
    unknown = [name for name in dict.fromkeys(request.query_params.keys()) if name not in known]
    if not unknown:
        return
    token = token_of(request.headers.get("authorization"))
    for depends in route.dependencies:
        check = TOKEN_CHECKS.get(depends.dependency)
        if check is not None:
            check(request.app.state.settings, token)
    allowed = ", ".join(sorted(known)) or "none"
    raise RequestValidationError(
        [
            {
                "loc": ("query", name[:40]),
                "msg": f"unknown query parameter {name[:40]!r}; this operation takes: {allowed}",
                "type": "extra_forbidden",
            }
            for name in unknown[:10]
        ]
    )
