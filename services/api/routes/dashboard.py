"""The dashboard: static files shipped in the package (``services/api/static``), served at ``/`` and ``/ui``.

Plain ES modules, no build step and no CDN: the page talks to this API with relative URLs, so it
works behind a path prefix too. ``/ui/static/<file>`` serves the assets; HTML and assets are
revalidated on every load (``Cache-Control: no-cache`` + ETag), so an upgrade shows at once.
"""

from __future__ import annotations

import hashlib
import mimetypes
from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter, Header, HTTPException, Response, status
from fastapi.responses import RedirectResponse

STATIC = Path(__file__).resolve().parent.parent / "static"

MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".json": "application/json",
    ".png": "image/png",
    ".ico": "image/x-icon",
}

router = APIRouter(include_in_schema=False)


@lru_cache(maxsize=128)
def _load(path: Path, mtime_ns: int) -> tuple[bytes, str]:
    data = path.read_bytes()
    return data, hashlib.sha256(data).hexdigest()[:32]


def _file(relative: str, if_none_match: str | None) -> Response:
    root = STATIC.resolve()
    path = (root / relative).resolve()
    if root not in path.parents or not path.is_file():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no dashboard file {relative!r}")
    data, digest = _load(path, path.stat().st_mtime_ns)
    etag = f'"{digest}"'
    media = MEDIA_TYPES.get(path.suffix) or mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    headers = {"ETag": etag, "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"}
    if if_none_match and etag in [t.strip().removeprefix("W/") for t in if_none_match.split(",")]:
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
    return Response(data, media_type=media, headers=headers)


@router.get("/", response_class=Response)
def index(if_none_match: str | None = Header(None)) -> Response:
    """The dashboard (also at /ui)."""
    return _file("index.html", if_none_match)


@router.get("/ui", response_class=Response)
def ui(if_none_match: str | None = Header(None)) -> Response:
    return _file("index.html", if_none_match)


@router.get("/ui/")
def ui_slash() -> RedirectResponse:
    # the page's URLs are relative to /ui (no slash): one canonical address
    return RedirectResponse("../ui", status_code=status.HTTP_308_PERMANENT_REDIRECT)


@router.get("/ui/static/{name:path}", response_class=Response)
def asset(name: str, if_none_match: str | None = Header(None)) -> Response:
    return _file(name, if_none_match)


@router.get("/favicon.ico", response_class=Response)
def favicon(if_none_match: str | None = Header(None)) -> Response:
    return _file("favicon.svg", if_none_match)
