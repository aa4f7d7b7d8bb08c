"""Fixtures shared by the test files: a migrated SQLite template, and the API served by a real uvicorn.

``live_server(settings, store=None)`` (a fixture returning the context manager) serves
``create_app(settings, store)`` on a free 127.0.0.1 port in a thread; ``migrated_db`` is one
migrated SQLite file per session, which tests copy (migrating is the slow part). The
reliability suite has its own (tests/reliability/conftest.py: processes, a Ray head).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import pytest


@contextmanager
def serve_app(settings, store=None) -> Iterator[SimpleNamespace]:
    """create_app(settings, store) served by uvicorn in a thread on a free 127.0.0.1 port."""
    import httpx
    import uvicorn

    from services.api.app import create_app

    app = create_app(settings, store)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", timeout_graceful_shutdown=2))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.01)
    url = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=url, timeout=30) as http:
            yield SimpleNamespace(url=url, http=http, app=app, store=app.state.store, settings=settings)
    finally:
        server.should_exit = True
        thread.join(15)
        sock.close()


@pytest.fixture(scope="session")
def live_server():
    """``live_server(settings, store=None)``: a context manager yielding url, http (an httpx.Client), app, store."""
    return serve_app


@pytest.fixture(scope="session")
def migrated_db(tmp_path_factory) -> Path:
    """One migrated SQLite file; each test gets a copy (migrating is the slow part)."""
    from services.store import migrate

    path = tmp_path_factory.mktemp("template") / "motionlearn.sqlite"
    migrate.upgrade(f"sqlite:///{path}")
    return path


@pytest.fixture
def fresh_api(tmp_path, migrated_db, live_server):
    """The API (default Settings) served on a fresh copy of the migrated database in tmp_path."""
    import shutil

    from services.settings import Settings

    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path)) as server:
        yield server
