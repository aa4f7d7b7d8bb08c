"""Data safety: `motionlearn db backup PATH` (SQLite's online backup API) taken while the worker writes is a
consistent, usable database; restoring it (stop the services, copy the backup over the file, remove the
old -wal/-shm, start) gives a service that finishes every experiment with the same results.

Migrations run in one transaction and refuse a newer schema: tests/services/store/test_migrations.py
(test_a_failed_upgrade_leaves_the_file_as_it_was, test_newer_database_is_refused).
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

import reliability_harness as rh

SPECS = [
    {"protocol": "haea-grid", "runs": 2, "seed": 31},
    {
        "protocol": "nn-independent",
        "runs": 4,
        "seed": 32,
        "set": {"robot.joints": 2, "training.size": 10, "network.max_iterations": 2000, "training.test_targets": 20},
    },
]


def _backup(service: rh.Service, target: Path) -> float:
    t0 = time.monotonic()
    done = subprocess.run(
        [*rh.CLI, "db", "backup", str(target), "--database-url", service.db_url],
        env=rh.base_env(),
        cwd=rh.REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert f"backup written to {target}" in done.stdout
    return time.monotonic() - t0


def _check_backup(path: Path) -> dict:
    from services.store import migrate
    from services.store.sqlalchemy_store import SqlAlchemyStore

    report = rh.assert_consistent(path)
    url = f"sqlite:///{path}"
    assert migrate.current_revision(url) == migrate.head_revision()
    store = SqlAlchemyStore(url)  # checks the schema revision, opens like the service does
    try:
        items, total = store.list_experiments()
        assert total == len(SPECS)
        succeeded = sum(info.runs_succeeded for info in items)
        for info in items:
            for run in store.list_runs(info.id):
                assert (store.get_result(run.id) is not None) == (run.status == "succeeded")
    finally:
        store.close()
    with rh.connect(path) as raw:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] in ("wal", "delete")
        running = raw.execute("SELECT count(*) FROM runs WHERE status = 'running'").fetchone()[0]
        checkpoints = raw.execute("SELECT count(*) FROM runs WHERE checkpoint IS NOT NULL").fetchone()[0]
    return {
        "succeeded": succeeded,
        "running": running,
        "checkpoints": checkpoints,
        "experiments": report["experiments"],
    }


@pytest.mark.slow
def test_backup_while_the_worker_writes_is_consistent_and_restores(make_service, ray_head, tmp_path):
    service = make_service("backup", ray_address=ray_head.address)
    service.start_api()
    ids = [service.submit(body) for body in SPECS]
    worker = service.start_worker()
    total = sum(n for (n,) in service.sql("SELECT count(*) FROM runs"))

    def done() -> int:
        return service.sql("SELECT count(*) FROM runs WHERE status = 'succeeded'")[0][0]

    backups, seen = [], []
    rh.wait_until(lambda: done() > 0, 180, 0.05, "the first result")
    while len(backups) < 3 and done() < total:  # copies of a database that is being written
        target = tmp_path / f"backup-{len(backups)}.sqlite"
        seconds = _backup(service, target)
        figures = _check_backup(target)
        backups.append(target)
        seen.append({"seconds": round(seconds, 2), **figures})
    assert seen and 0 < seen[0]["succeeded"] < total
    assert [s["succeeded"] for s in seen] == sorted(s["succeeded"] for s in seen)

    # restore the first backup: stop everything, copy it over the file (and drop the old WAL), start again
    service.stop()
    assert not rh.open_files(service.db_path)  # nothing, this process included, has the file open
    for suffix in ("-wal", "-shm"):
        Path(f"{service.db_path}{suffix}").unlink(missing_ok=True)
    shutil.copyfile(backups[0], service.db_path)
    service.start_api()
    worker = service.start_worker()
    store = service.store()
    rh.wait_until(
        lambda: all(store.get_experiment(i).status == "succeeded" for i in ids),
        180,
        0.2,
        "the restored service to finish every experiment",
    )
    worker.stop()
    for experiment_id, body in zip(ids, SPECS):
        assert rh.stored_results(store, experiment_id) == rh.reference_results(body)
    store.close()
    rh.assert_consistent(service.db_path)
    rh.record("backup_restore", backups=seen, runs=total, restored_from_succeeded=seen[0]["succeeded"])
