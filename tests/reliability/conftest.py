"""Fixtures of the reliability suite: a shared local Ray head, and services made of real processes.

The suite starts `motionlearn api` and `motionlearn worker` as subprocesses (reliability_harness.py)
and injects faults into them: kill -9, SIGSTOP, bad requests, hundreds of pollers. Every test stays
bounded in time; the figures it measures are printed (``pytest -s``) and, with
MOTIONLEARN_RELIABILITY_FIGURES=path, appended to that file as JSON lines (docs/reliability.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import reliability_harness as rh  # noqa: E402  (the service processes get rh.RAY_ENV; this process starts no Ray)


HERE = Path(__file__).resolve().parent
_heads: list[rh.RayHead] = []


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory):
    """One local Ray cluster (2 CPUs) for this folder's tests; workers join it with RAY_ADDRESS.

    Started on first use and shared by the folder's modules (``_heads``); stopped after the last test of
    this folder (pytest_runtest_teardown below), not at the end of the session: the rest of the suite
    should not share the 2 cores with an idle cluster. Module-scoped, so that a reliability module run
    after tests of other folders (any order, or a pytest-xdist worker) starts a new head rather than
    getting the stopped one from a session cache."""
    if not _heads or not _heads[0].alive:
        _stop_heads()
        _heads.append(rh.RayHead(tmp_path_factory.mktemp("ray-head"), num_cpus=2))
    return _heads[0]


def _stop_heads() -> None:
    while _heads:
        _heads.pop().stop()


@pytest.hookimpl(trylast=True)  # after the item's own fixtures (its services) are torn down
def pytest_runtest_teardown(item, nextitem):
    if _heads and (nextitem is None or HERE not in Path(nextitem.path).resolve().parents):
        _stop_heads()


def pytest_sessionfinish(session, exitstatus):
    _stop_heads()


@pytest.fixture
def make_service(tmp_path):
    """make_service(name, ray_address=..., **settings) -> Service; every process is stopped afterwards."""
    made: list[rh.Service] = []

    def make(name: str = "svc", ray_address: str | None = None, **settings) -> rh.Service:
        service = rh.Service(tmp_path / name, ray_address=ray_address, settings={**rh.FAST_QUEUE, **settings})
        made.append(service)
        return service

    yield make
    for service in made:
        service.stop()
