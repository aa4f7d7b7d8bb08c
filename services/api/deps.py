"""Dependencies of the routes: the settings and the store built at start-up, and the optional bearer token."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.settings import Settings
from services.store.abstract_store import AbstractStore


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> AbstractStore:
    store = getattr(request.app.state, "store", None)
    if store is None:  # only between start-up and shutdown is there a store
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, "the store is not open")
    return store


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[AbstractStore, Depends(get_store)]

_bearer = HTTPBearer(auto_error=False, description="required when MOTIONLEARN_API_TOKEN is set")


def _check_token(settings: Settings, credentials: HTTPAuthorizationCredentials | None) -> None:
    if not settings.api_token:
        return
    given = credentials.credentials if credentials is not None else ""
    if not secrets.compare_digest(given.encode(), settings.api_token.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "a valid 'Authorization: Bearer <token>' header is required",
            headers={"WWW-Authenticate": "Bearer"},
        )


def require_write(
    settings: SettingsDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """Write endpoints need the token when one is configured."""
    _check_token(settings, credentials)


def require_read(
    settings: SettingsDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """Read endpoints need it too only with MOTIONLEARN_PROTECT_READS=true."""
    if settings.protect_reads:
        _check_token(settings, credentials)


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
