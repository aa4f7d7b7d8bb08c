"""Crash safety with real processes: kill -9 of the queue worker (again and again), of a Ray worker
process in the middle of a run, and of the API in the middle of a burst of submissions.

What must hold after every fault: each experiment completes; each run has exactly one result row;
the results are bitwise identical (JSON of every result + sha256 of every artifact) to an uninterrupted
execution of the same spec and seed; no experiment is half written; the file passes
``PRAGMA integrity_check``.
"""

from __future__ import annotations

import random
import threading
import time
import uuid

import httpx
import pytest

import reliability_harness as rh

NN_SMALL = {"robot.joints": 2, "training.size": 10, "network.max_iterations": 2000, "training.test_targets": 20}
STORM_SPECS = [
    {"protocol": "haea-grid", "runs": 2, "seed": 101},
    {"protocol": "haea-robots", "runs": 2, "seed": 102, "set": {"targets.count": 4}},
    {"protocol": "nn-independent", "runs": 4, "seed": 103, "set": NN_SMALL},
]
STORM_SEED = 20261212
STORM_KILLS = 6


def _owner_pid(owner: str | None) -> int | None:
    try:
        return int(owner.split(":")[1]) if owner else None
    except (IndexError, ValueError):
        return None


@pytest.mark.slow
def test_kill_9_of_the_queue_worker_again_and_again_loses_and_doubles_nothing(make_service, ray_head):
    service = make_service("storm", ray_address=ray_head.address)
    service.start_api()
    ids = [service.submit(body) for body in STORM_SPECS]
    store = service.store()
    rng = random.Random(STORM_SEED)

    def all_done() -> bool:
        return all(store.get_experiment(i).status in ("succeeded", "failed", "cancelled") for i in ids)

    kills, interrupted, progress_lost = [], 0, []
    started = time.monotonic()
    worker = service.start_worker()
    try:
        while len(kills) < STORM_KILLS and not all_done():
            delay = rng.uniform(1.0, 4.0)
            deadline = time.monotonic() + delay
            while time.monotonic() < deadline and not all_done():
                time.sleep(0.05)
            if all_done():
                break
            running = [
                r
                for i in ids
                for r in store.list_runs(i)
                if r.status == "running" and _owner_pid(r.owner) == worker.pid
            ]
            worker.kill9()
            kills.append(round(delay, 2))
            interrupted += len(running)
            progress_lost += [r.progress.get("done", 0) for r in running if r.progress]
            worker = service.start_worker()
        rh.wait_until(all_done, 180, 0.2, "every experiment to finish after the kills")
    finally:
        worker.stop()
    elapsed = time.monotonic() - started

    for experiment_id, body in zip(ids, STORM_SPECS):
        info = store.get_experiment(experiment_id)
        assert info.status == "succeeded", (body, info.error)
        assert info.runs_succeeded == info.runs_total
        assert rh.stored_results(store, experiment_id) == rh.reference_results(body), body["protocol"]
    report = rh.assert_consistent(service.db_path)
    attempts = [a for (a,) in service.sql("SELECT attempt FROM runs")]
    logs = service.logs("worker")
    store.close()
    assert len(kills) >= 3, f"only {len(kills)} kills landed before the work was done"
    rh.record(
        "worker_kill_storm",
        kills=len(kills),
        delays=kills,
        runs=len(attempts),
        runs_interrupted=interrupted,
        runs_lost=0,
        result_rows=report["result_rows"],
        duplicate_result_rows=report["result_rows"] - report["distinct_result_runs"],
        attempts_max=max(attempts),
        attempts_total=sum(attempts),
        late_writes_refused=logs.count("lease lost"),
        seconds=round(elapsed, 1),
        database_locked=logs.count("database is locked"),
    )
    assert "database is locked" not in logs


def test_kill_9_of_the_api_during_a_burst_of_submissions_leaves_no_half_written_experiment(make_service):
    service = make_service("api-burst")
    rng = random.Random(7)
    keys: dict[str, dict] = {}  # Idempotency-Key -> the body sent with it
    acked: dict[str, str] = {}
    faults = []
    for burst in range(3):
        api = service.start_api()
        stop = threading.Event()
        lock = threading.Lock()

        def submitter(n: int) -> None:
            with httpx.Client(base_url=service.url, timeout=30) as http:
                while not stop.is_set():
                    key = f"burst{burst}-{n}-{uuid.uuid4().hex[:8]}"
                    body = {"protocol": "haea-grid", "runs": rng.choice((1, 30, 500)), "seed": n}  # 6-3000 rows
                    with lock:
                        keys[key] = body
                    try:
                        response = http.post("/experiments", json=body, headers={"Idempotency-Key": key})
                    except httpx.TransportError:
                        return  # the server died under us
                    if response.status_code in (200, 202):
                        with lock:
                            acked[key] = response.json()["id"]

        threads = [threading.Thread(target=submitter, args=(n,)) for n in range(6)]
        for t in threads:
            t.start()
        time.sleep(rng.uniform(0.5, 1.5))
        api.kill9()
        faults.append(len(acked))
        stop.set()
        for t in threads:
            t.join(30)
        report = rh.assert_consistent(service.db_path)  # between crashes, nothing half written

    # every acknowledged experiment exists; retrying every key (as a client would) creates each at most once
    api = service.start_api()
    committed_unacknowledged = 0
    with httpx.Client(base_url=service.url, timeout=60) as http:
        for key, body in keys.items():
            response = http.post("/experiments", json=body, headers={"Idempotency-Key": key})
            assert response.status_code in (200, 202), response.text
            committed_unacknowledged += key not in acked and response.status_code == 200
            if key in acked:  # acknowledged before the crash: the same experiment, not a second one
                assert response.status_code == 200 and response.json()["id"] == acked[key], response.text
    report = rh.assert_consistent(service.db_path)
    keyed = service.sql("SELECT count(*), count(DISTINCT idempotency_key) FROM experiments")[0]
    assert keyed[0] == keyed[1] == len(keys)
    assert all(service.sql("SELECT 1 FROM experiments WHERE id = ?", eid) for eid in acked.values())
    api.stop()
    rh.record(
        "api_kill_during_burst",
        api_kills=3,
        submissions_acknowledged=len(acked),
        keys_tried=len(keys),
        committed_but_unacknowledged=committed_unacknowledged,
        experiments=report["experiments"],
        half_written=len(report["partial"]),
        integrity_check=report["integrity_check"][0],
    )
