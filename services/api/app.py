"""The FastAPI application: ``create_app(settings=None, store=None)``.

Without a store, the app opens one from ``settings.db_url`` at start-up (lifespan), after
checking that the database schema is the one this code expects: start-up fails with
``SchemaMismatch`` otherwise (``motionlearn db upgrade`` for an older database).

Every error is JSON ``{"detail": ...}``; a 422 lists each problem with its ``loc``
and dotted ``field`` path, and its ``msg`` states the limit.
"""

from __future__ import annotations

import importlib.resources
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import anyio
from fastapi import Depends, FastAPI, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from motionlearn.study.plugins import load_plugins
from motionlearn.core.text import short
from services.api import openapi
from services.api.body import body_problem, too_deep
from services.api.deps import field_name, known_query
from services.api.routes import compare, dashboard, experiments, export, health, imports, protocols, runs, trajectories
from services.settings import Settings
from services.store import open_store as open_store_at
from services.store.abstract_store import AbstractStore, NotFound, StoreUnavailable

MAX_BODY_BYTES = 1 << 20
MAX_CONCURRENT_WAITS = 64
"""Long-polls blocked at once (each holds a thread); further ones queue for a thread."""


def open_store(settings: Settings) -> AbstractStore:
    """The store on ``settings.db_url`` (``services.store.open_store``) once the database is at the code's schema
    revision (``services.store.migrate.SchemaMismatch`` otherwise, saying what to do; also for a missing file)."""
    return open_store_at(settings.db_url)


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    detail = []
    for err in exc.errors():
        item = {
            "loc": list(err.get("loc", ())),
            "field": field_name(err.get("loc", ())),
            "msg": err.get("msg", ""),
            "type": err.get("type", ""),
        }
        if "ctx" in err:
            item["ctx"] = {
                k: v if isinstance(v, (int, float, str, bool)) or v is None else str(v) for k, v in err["ctx"].items()
            }
        detail.append(item)
    return JSONResponse(jsonable_encoder({"detail": detail}), status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


async def _not_found(request: Request, exc: NotFound) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_404_NOT_FOUND)


async def _unavailable(request: Request, exc: StoreUnavailable) -> JSONResponse:
    """The database failed transiently (locked past the busy timeout, disk I/O): 503, try again, nothing written."""
    return JSONResponse(
        {"detail": "the database is busy or unavailable for now; nothing was written: try again"},
        status_code=status.HTTP_503_SERVICE_UNAVAILABLE,
        headers={"Retry-After": "1"},
    )


def _offline_docs(app: FastAPI) -> None:
    """GET /docs and /redoc: Swagger UI 5 (it reads OpenAPI 3.1, which FastAPI writes) from the fastapi-offline package's
    files (/docs-assets/...), not from a CDN, so the API's page works on a machine with no network (FastAPI's
    default loads it from jsdelivr). Only its files are used, not its FastAPI subclass."""
    assets = importlib.resources.files("fastapi_offline") / "static"
    app.mount("/docs-assets", StaticFiles(directory=str(assets)), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> Response:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title="motionlearn API",
            swagger_js_url="/docs-assets/swagger-ui-bundle.js",
            swagger_css_url="/docs-assets/swagger-ui.css",
            swagger_favicon_url="/favicon.ico",
        )

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> Response:
        return get_redoc_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title="motionlearn API",
            redoc_js_url="/docs-assets/redoc.standalone.js",
            redoc_favicon_url="/favicon.ico",
            with_google_fonts=False,
        )


BODY_PARSE_ERROR = "There was an error parsing the body"  # FastAPI's bare 400 for a body it cannot decode


async def _http_error(request: Request, exc: HTTPException) -> Response:
    """HTTP errors as FastAPI answers them, except a body that cannot even be decoded (not UTF-8): a 422 like
    every other invalid body (the documented answer), not an undocumented 400 (found by tests/reliability)."""
    if exc.status_code == 400 and exc.detail == BODY_PARSE_ERROR:
        loc, msg = body_problem(b"".join(request.scope.get("motionlearn.body", ())))
        return JSONResponse(
            {
                "detail": [
                    {"loc": ["body", *loc], "field": field_name(("body", *loc)), "msg": msg, "type": "json_invalid"}
                ]
            },
            status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        )
    if exc.status_code == 405:
        return _method_not_allowed(request)
    return await http_exception_handler(request, exc)


def allowed_methods(request: Request) -> list[str]:
    """The methods of every route of this path (Starlette's 405 names those of the first route only: GET and
    POST /runs/{id}/trajectory are two routes)."""
    table = getattr(request.app.state, "route_methods", None)
    if table is None:
        table = request.app.state.route_methods = [
            (route.path_regex, route.methods, "{" not in route.path) for route in openapi.api_routes(request.app)
        ]
    path = request.scope.get("path", "")
    matching = [(route_methods, static) for regex, route_methods, static in table if regex.match(path)]
    if any(static for _, static in matching):  # /experiments/estimate is that path, not an experiment's id
        matching = [(route_methods, static) for route_methods, static in matching if static]
    methods = {m for route_methods, _ in matching for m in route_methods}
    return sorted(methods - {"HEAD"})


def _method_not_allowed(request: Request) -> Response:
    """OPTIONS: 204 with ``Allow``; any other method a route of the path lacks: 405 with ``Allow``."""
    allowed = allowed_methods(request)
    allow = ", ".join([*allowed, "OPTIONS"])
    if request.method == "OPTIONS":
        return Response(status_code=status.HTTP_204_NO_CONTENT, headers={"Allow": allow})
    return JSONResponse(
        {"detail": f"method {request.method} is not allowed here; allowed: {allow}"},
        status_code=status.HTTP_405_METHOD_NOT_ALLOWED,
        headers={"Allow": allow},
    )


async def _server_error(request: Request, exc: Exception) -> JSONResponse:
    """JSON like every other error; Starlette re-raises the exception afterwards, so the server logs it."""
    return JSONResponse({"detail": "internal server error"}, status_code=status.HTTP_500_INTERNAL_SERVER_ERROR)


class _BodyLimit:
    """Request bodies over ``limit`` bytes get a JSON 413 (FastAPI's own max_body_size answers a declared
    Content-Length in plain text)."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_large = f"the request body exceeds the limit of {self.limit} bytes"
        length = Headers(scope=scope).get("content-length", "")
        if length.isdigit() and int(length) > self.limit:
            await JSONResponse({"detail": too_large}, status_code=413)(scope, receive, send)
            return
        received = 0

        async def limited_receive() -> Message:  # a body without a length (chunked) is counted as it comes
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise HTTPException(413, too_large)  # inside the app: answered by its exception handler
            return message

        await self.app(scope, limited_receive, send)


JSON_MEDIA_TYPE = "application/json"


def json_media_type(content_type: str) -> bool:
    """``application/json`` or a ``+json`` type (``application/merge-patch+json``), parameters aside."""
    media = content_type.split(";", 1)[0].strip().lower()
    return media == JSON_MEDIA_TYPE or (media.startswith("application/") and media.endswith("+json"))


class _JsonOnly:
    """A body sent to an operation that reads JSON with another declared media type (``curl -d`` sends
    ``application/x-www-form-urlencoded``) gets a 415 that says what to send, before any parsing: FastAPI would
    read it as a string and answer a 422 about the whole body (``field: ""``). A body without a Content-Type gets the
    415 too (FastAPI would not read it as JSON either)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self.routes: list[tuple[Any, set[str]]] | None = None

    def _reads_json(self, scope: Scope) -> bool:
        if self.routes is None:
            self.routes = [
                (route.path_regex, set(route.methods))
                for route in openapi.api_routes(scope["app"])
                if route.body_field is not None
            ]
        path, method = scope.get("path", ""), scope.get("method", "")
        return any(method in methods and regex.match(path) for regex, methods in self.routes)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope.get("method") in ("POST", "PUT", "PATCH"):
            headers = Headers(scope=scope)
            content_type = headers.get("content-type")
            has_body = headers.get("content-length", "0") != "0" or "transfer-encoding" in headers
            if has_body and not json_media_type(content_type or "") and self._reads_json(scope):
                shown = short(content_type, 60) if content_type is not None else "no Content-Type"
                await JSONResponse(
                    {
                        "detail": f"this operation reads a JSON body: send it with 'Content-Type: "
                        f"{JSON_MEDIA_TYPE}' (got {shown!r}; with curl: -H 'Content-Type: "
                        f"{JSON_MEDIA_TYPE}' --data @spec.json)"
                    },
                    status_code=status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
                )(scope, receive, send)
                return
            if has_body:  # the chunks, kept for body_problem() should the body not parse
                chunks = scope["motionlearn.body"] = []

                async def kept_receive() -> Message:
                    message = await receive()
                    if message["type"] == "http.request":
                        chunks.append(message.get("body", b""))
                        if not message.get("more_body", False) and too_deep(b"".join(chunks)):
                            raise HTTPException(400, BODY_PARSE_ERROR)  # answered by _http_error (body_problem)
                    return message

                await self.app(scope, kept_receive, send)
                return
        await self.app(scope, receive, send)


def create_app(settings: Settings | None = None, store: AbstractStore | None = None) -> FastAPI:
    settings = settings or Settings()
    load_plugins(settings.protocol_modules)  # plug-in protocols (MOTIONLEARN_EXTRA_PROTOCOLS) validate here too

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        own = store is None
        app.state.store = await run_in_threadpool(open_store, settings) if own else store
        app.state.wait_limiter = anyio.CapacityLimiter(MAX_CONCURRENT_WAITS)
        try:
            yield
        finally:
            opened, app.state.store = app.state.store, None
            if own:
                await run_in_threadpool(opened.close)

    app = FastAPI(
        title="motionlearn",
        summary="Experiments in which simulated planar robot arms learn to reach targets",
        version="0.1.0",
        lifespan=lifespan,
        separate_input_output_schemas=False,  # one ExperimentSpec, not -Input and -Output
        generate_unique_id_function=lambda route: route.name,  # operation ids: create_experiment, get_run...
        docs_url=None,
        redoc_url=None,  # served below from the fastapi-offline package's files: offline, no CDN
    )
    _offline_docs(app)
    openapi.install(app, settings)
    app.state.settings = settings
    app.state.store = store
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(HTTPException, _http_error)
    app.add_exception_handler(NotFound, _not_found)
    app.add_exception_handler(StoreUnavailable, _unavailable)
    app.add_exception_handler(Exception, _server_error)
    app.add_middleware(_JsonOnly)
    app.add_middleware(_BodyLimit, limit=getattr(settings, "max_body_bytes", MAX_BODY_BYTES))
    for module in (experiments, imports, compare, export, runs, trajectories, protocols, health):
        app.include_router(module.router, dependencies=[Depends(known_query)])  # unknown query parameters: 422
    app.include_router(dashboard.router)  # pages and assets: a link's ?utm=... is harmless there
    return app
