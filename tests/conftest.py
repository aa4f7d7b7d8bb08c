"""Fixtures shared by the test files: a migrated SQLite template, and the API served by a real uvicorn.

``live_server(settings, store=None)`` (a fixture returning the context manager) serves
``create_app(settings, store)`` on a free 127.0.0.1 port in a thread; ``migrated_db`` is one
migrated SQLite file per session, which tests copy (migrating is the slow part). The
reliability suite has its own (tests/reliability/conftest.py: processes, a Ray head).
"""

from __future__ import annotations

import json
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


# ------------------------------------------------------------------ two workers (make test: pytest -n 2)
#
# make test runs the suite on two pytest-xdist workers with ``--dist loadgroup``. Every test is put in
# the group of its file (what ``--dist loadfile`` does: module-scoped fixtures are built once), except
# the folders of GROUPED_FOLDERS, which go whole to one worker. The files are handed out slowest first
# (longest-processing-time order: the last file to start is a short one, so the two workers end
# together), from the per-file seconds of an earlier run in tests/durations.json
# (``pytest --record-durations tests/durations.json``). A file missing from it counts as 0 s: a stale
# table changes only the balance, never which tests run or what they check.

DURATIONS = Path(__file__).with_name("durations.json")
GROUPED_FOLDERS = {
    "tests/reliability": "its modules share one Ray head (tests/reliability/conftest.py), started once per worker",
}
_recorded: dict[str, float] = {}


def pytest_addoption(parser):
    parser.addoption(
        "--record-durations",
        metavar="PATH",
        default=None,
        help="write the seconds spent in each test file (setup, call and teardown) to PATH as JSON",
    )


def file_of(nodeid: str) -> str:
    """The file part of a node id: ``tests/a/test_b.py::test_c[x]`` -> ``tests/a/test_b.py``."""
    return nodeid.split("::", 1)[0]


def group_of(path: str) -> str:
    """The xdist group of a test file: its folder's, for GROUPED_FOLDERS, else the file itself."""
    for folder in GROUPED_FOLDERS:
        if path.startswith(folder + "/"):
            return folder
    return path


def slowest_first(nodeids: list[str], seconds: dict[str, float]) -> list[int]:
    """Indices of ``nodeids`` with the groups in decreasing recorded seconds (a group's are its files' sum);
    the order within a group, and between groups of equal time, is kept (a stable sort)."""
    totals: dict[str, float] = {}
    for path, value in seconds.items():
        totals[group_of(path)] = totals.get(group_of(path), 0.0) + float(value)
    keys = [-totals.get(group_of(file_of(nodeid)), 0.0) for nodeid in nodeids]
    first_seen: dict[str, int] = {}
    for index, nodeid in enumerate(nodeids):
        first_seen.setdefault(group_of(file_of(nodeid)), index)
    return sorted(range(len(nodeids)), key=lambda i: (keys[i], first_seen[group_of(file_of(nodeids[i]))], i))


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
