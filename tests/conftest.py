"""Fixtures shared by the test files: a migrated SQLite template, and the API served by a real uvicorn.

``live_server(settings, store=None)`` (a fixture returning the context manager) serves
``create_app(settings, store)`` on a free 127.0.0.1 port in a thread; ``migrated_db`` is one
migrated SQLite file per session, which tests copy (migrating is the slow part). The
reliability suite has its own (tests/reliability/conftest.py: processes, a Ray head).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import pytest
from suite_schedule import DURATIONS, file_of, group_of, slowest_first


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


# ------------------------------------------------------------------ two workers (make test: pytest -n 2)
# The schedule is tests/suite_schedule.py's. The workers get the controller's COLUMNS and LINES: they start
# with COLUMNS=80 and LINES=24 set, which a run without workers has not, and the CLI's tables, run as
# subprocesses by the tests, wrap at COLUMNS.

_recorded: dict[str, float] = {}
_TERMINAL_VARIABLES = ("COLUMNS", "LINES")


def pytest_addoption(parser):
    parser.addoption(
        "--record-durations",
        metavar="PATH",
        default=None,
        help="write the seconds spent in each test file (setup, call and teardown) to PATH as JSON",
    )


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):  # pytest-xdist, in the controller: what each worker gets
    node.workerinput["terminal_environ"] = {name: os.environ.get(name) for name in _TERMINAL_VARIABLES}


def pytest_configure(config):
    given = getattr(config, "workerinput", {}).get("terminal_environ")
    for name, value in (given or {}).items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if not any(True for _ in item.iter_markers("xdist_group")):
            item.add_marker(pytest.mark.xdist_group(group_of(file_of(item.nodeid))))
    if hasattr(config, "workerinput") and DURATIONS.exists():  # an xdist worker: the order it reports is the schedule
        order = slowest_first([item.nodeid for item in items], json.loads(DURATIONS.read_text()))
        items[:] = [items[i] for i in order]


def pytest_runtest_logreport(report):
    _recorded[file_of(report.nodeid)] = _recorded.get(file_of(report.nodeid), 0.0) + report.duration


def pytest_sessionfinish(session, exitstatus):
    path = session.config.getoption("record_durations", None)
    if path and not hasattr(session.config, "workerinput"):  # the controller (or a run without workers)
        table = {name: round(value, 1) for name, value in sorted(_recorded.items())}
        Path(path).write_text(json.dumps(table, indent=1) + "\n")
