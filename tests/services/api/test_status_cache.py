"""The cached path of GET /experiments/{id} (issue 28 item 6): its bodies are byte for byte those of a server
that never read the experiment, and every write of the worker (progress, a finished run, a cancel), from
another connection or another process, makes the store stop vouching for what it cached.

A real uvicorn server on a real SQLite file (conftest's live_server). "The worker" is a second store on the
same file (its own engine and connections, as ``motionlearn worker`` has) or a child process. The uncached
reference is a fresh server on the same file, asked with the same Host header (the body's ``url`` is built
from it), whose caches are empty by construction. No timing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from services.serve_process import ROOT
from services.settings import Settings
from services.store import open_store

HOST = {"Host": "motionlearn.test"}
SPEC = {"protocol": "haea-grid", "runs": 2, "seed": 7}


@pytest.fixture
def settings(tmp_path, migrated_db) -> Settings:
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    return Settings(data_dir=tmp_path, poll_seconds=0.05)


def uncached(live_server, settings: Settings, experiment_id: str):
    """GET /experiments/{id} from a server that has never read it (a new app and store on the same file)."""
    with live_server(settings) as fresh:
        response = fresh.http.get(f"/experiments/{experiment_id}", headers=HOST)
        assert fresh.store.unchanged_experiment(experiment_id) is not None  # it has read it now
    return response


def cached(api, experiment_id: str):
    """A GET that the store proves current without a query: asserted, then made."""
    assert api.store.unchanged_experiment(experiment_id) is not None
    return api.http.get(f"/experiments/{experiment_id}", headers=HOST)


def same(a, b) -> None:
    assert (a.status_code, a.headers["etag"], a.headers["content-type"]) == (
        b.status_code,
        b.headers["etag"],
        b.headers["content-type"],
    )
    assert a.content == b.content


def test_the_cached_body_is_the_uncached_one_and_a_progress_write_invalidates_it(settings, live_server):
    with live_server(settings) as api:
        created = api.http.post("/experiments", json=SPEC)
        assert created.status_code == 202
        experiment_id = created.json()["id"]
        first = api.http.get(f"/experiments/{experiment_id}", headers=HOST)
        again = cached(api, experiment_id)
        same(first, again)
        same(again, uncached(live_server, settings, experiment_id))

        worker = open_store(settings.db_url)  # the worker's own connections
        try:
            claim = worker.claim_run("test-worker", 60.0)
            assert claim is not None and claim.experiment_id == experiment_id
            assert api.store.unchanged_experiment(experiment_id) is None  # the claim committed
            running = api.http.get(f"/experiments/{experiment_id}", headers=HOST)
            assert running.json()["progress"]["runs_running"] == 1
            assert running.headers["etag"] != first.headers["etag"]
            same(cached(api, experiment_id), running)

            assert worker.heartbeat(claim, 60.0, progress={"work_done": 3, "work_total": 10})
            assert api.store.unchanged_experiment(experiment_id) is None
            progressed = api.http.get(f"/experiments/{experiment_id}", headers=HOST)
            assert progressed.headers["etag"] != running.headers["etag"]
            assert progressed.json()["progress"]["work_fraction"] > running.json()["progress"]["work_fraction"]
            same(cached(api, experiment_id), progressed)
            same(progressed, uncached(live_server, settings, experiment_id))

            assert worker.heartbeat(claim, 60.0)  # the lease alone: a commit, the same version
            assert api.store.unchanged_experiment(experiment_id) is None
            same(api.http.get(f"/experiments/{experiment_id}", headers=HOST), progressed)
            same(cached(api, experiment_id), progressed)
        finally:
            worker.close()

        api.store.cancel_experiment(experiment_id)  # a write of the API's own store invalidates as well
        assert api.store.unchanged_experiment(experiment_id) is None
        cancelled = api.http.get(f"/experiments/{experiment_id}", headers=HOST)
        assert cancelled.json()["status"] == "cancelled"
        same(cached(api, experiment_id), cancelled)
        same(cancelled, uncached(live_server, settings, experiment_id))
        not_modified = api.http.get(
            f"/experiments/{experiment_id}", headers={**HOST, "If-None-Match": cancelled.headers["etag"]}
        )
        assert not_modified.status_code == 304 and not_modified.content == b""


WORKER_PROCESS = """
import json, sys
from services.store import open_store
store = open_store(sys.argv[1])
claim = store.claim_run("worker-process", 60.0)
store.heartbeat(claim, 60.0, progress={"work_done": 1, "work_total": 4})
print(json.dumps({"run": claim.run_id}))
store.close()
"""


def test_a_write_of_another_process_invalidates_the_cache(settings, live_server):
    with live_server(settings) as api:
        experiment_id = api.http.post("/experiments", json=SPEC).json()["id"]
        before = api.http.get(f"/experiments/{experiment_id}", headers=HOST)
        same(cached(api, experiment_id), before)
        out = subprocess.run(
            [sys.executable, "-c", WORKER_PROCESS, settings.db_url],
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        )
        assert json.loads(out.stdout)["run"].startswith(experiment_id)
        assert api.store.unchanged_experiment(experiment_id) is None
        after = api.http.get(f"/experiments/{experiment_id}", headers=HOST)
        assert after.json()["progress"]["runs_running"] == 1 and after.headers["etag"] != before.headers["etag"]
        same(cached(api, experiment_id), after)
        same(after, uncached(live_server, settings, experiment_id))


def test_an_in_memory_store_proves_nothing(tmp_path):
    """A database without a file has no second connection to stamp with: every read takes the full path."""
    from services.store.stamp import CommitStamp

    assert CommitStamp(None).read() is None
    stamp = CommitStamp(Path(tmp_path) / "absent" / "x.sqlite")  # cannot be opened: proves nothing either
    assert stamp.read() is None
    stamp.close()
