"""Leases and retries under faults, through real worker processes (tests/services/store/test_queue.py proves the store's
side with direct calls; here the worker's own timing and fencing are measured):

- a worker that stops heartbeating (SIGSTOP: hung, not dead) loses its lease after ``lease_seconds``;
  another worker takes the run over; when the hung one wakes up its late writes are refused;
- a run that keeps failing is retried with exponential back-off (``retry_backoff_seconds * 2**(n-1)``,
  measured on the ``not_before`` the worker sets), stops at the attempt cap as ``failed`` with the error
  text and its attempt count, and does not hold up the runs queued behind it.
"""

from __future__ import annotations

import time

import reliability_harness as rh

PLUGIN = {"extra_protocols": "tests.worker_protocols"}


def _register_test_protocols() -> None:
    import tests.worker_protocols  # noqa: F401  (registers _test-* here, for the reference results)


def test_a_hung_worker_loses_its_lease_and_its_late_writes_are_fenced(make_service, ray_head):
    _register_test_protocols()
    lease = 2.5
    service = make_service("hung", ray_address=ray_head.address, lease_seconds=lease, heartbeat_seconds=0.3, **PLUGIN)
    service.start_api()
    body = {"protocol": "_test-sleep", "runs": 1, "seed": 42, "set": {"sim.t": 4.0, "sim.dt": 0.1}}  # 40 x 0.1 s
    hung = service.start_worker()
    experiment_id = service.submit(body)
    store = service.store()
    (run,) = store.list_runs(experiment_id)
    rh.wait_until(lambda: (store.get_run(run.id).progress or {}).get("done", 0) >= 3, 60, what="progress")

    freezes = hung.freeze_between_writes(service.db_path)  # no more heartbeats from here on
    frozen_at = time.time()
    lease_end = store.get_run(run.id).lease_expires_at.timestamp()
    assert 0 < lease_end - frozen_at <= lease + 0.1  # the lease runs out lease_seconds after the last heartbeat
    rescuer = service.start_worker()  # another worker, polling the queue
    ready_at = time.time()
    taken = rh.wait_until(
        lambda: (r := store.get_run(run.id)).attempt == 2 and r, lease + 30, 0.02, "the run to be taken over"
    )
    taken_at = taken.started_at.timestamp()
    assert taken.owner != run.owner and str(rescuer.pid) in taken.owner
    assert taken_at >= lease_end  # never before the lease ran out...
    assert taken_at - max(lease_end, ready_at) < 3.0  # ...and soon after it, once a worker was there to take it
    rh.wait_until(lambda: store.get_run(run.id).status == "succeeded", 60, what="the rescuer to finish")

    hung.thaw()  # the hung worker wakes up and tries to write
    rh.wait_until(lambda: "lease lost" in hung.log(), 60, what="the woken worker to notice its lost lease")
    time.sleep(1.0)
    final = store.get_run(run.id)
    assert (final.status, final.attempt, final.owner) == ("succeeded", 2, taken.owner)
    assert service.sql("SELECT count(*) FROM run_results WHERE run_id = ?", run.id) == [(1,)]
    result = store.get_result(run.id).result
    assert result.metrics["resumed_from"] >= 3  # the rescuer went on from the hung one's checkpoint
    assert result.metrics["resumed_from"] + result.metrics["steps"] == 40
    rh.assert_consistent(service.db_path)
    store.close()
    late = [line for line in hung.log().splitlines() if "lease lost" in line]
    rh.record(
        "hung_worker",
        lease_seconds=lease,
        seconds_frozen_until_taken_over=round(taken_at - frozen_at, 2),
        seconds_after_lease_end=round(taken_at - lease_end, 2),
        seconds_after_rescuer_ready=round(taken_at - max(lease_end, ready_at), 2),
        late_writes_refused=len(late),
        freezes_until_no_write_lock=freezes,
        result_rows=1,
        resumed_from=result.metrics["resumed_from"],
    )


def test_retries_back_off_stop_at_the_cap_and_do_not_block_the_queue(make_service, ray_head):
    _register_test_protocols()
    backoff, cap = 0.4, 4
    service = make_service(
        "poison", ray_address=ray_head.address, max_attempts=cap, retry_backoff_seconds=backoff, **PLUGIN
    )
    service.start_api()
    poison_id = service.submit({"protocol": "_test-poison", "runs": 3, "seed": 3})
    after_id = service.submit({"protocol": "_test-compute", "runs": 4, "seed": 4})  # queued behind it
    store = service.store()
    poison = next(r for r in store.list_runs(poison_id) if r.run_index == 0)
    worker = service.start_worker()

    started: dict[int, float] = {}  # attempt -> started_at
    not_before: dict[int, float] = {}  # attempt -> not_before set after it failed
    seen_failed: dict[int, float] = {}  # attempt -> when this test first saw it back in the queue

    def watch() -> bool:
        info = store.get_run(poison.id)
        if info.started_at is not None and info.attempt > 0:  # started_at stays that of the latest attempt
            started.setdefault(info.attempt, info.started_at.timestamp())
        if info.status == "queued" and info.not_before is not None and info.attempt > 0:
            not_before.setdefault(info.attempt, info.not_before.timestamp())
            seen_failed.setdefault(info.attempt, time.time())
        return info.status == "failed"

    rh.wait_until(watch, 90, 0.01, "the poison run to exhaust its attempts")
    worker.stop()
    final = store.get_run(poison.id)
    assert final.attempt == cap and final.status == "failed"
    assert "RuntimeError: poison run cell=0 run=0" in final.error and "_poison_inner" in final.error
    info = store.get_experiment(poison_id)
    assert info.status == "failed" and info.error.startswith(f"1 of 3 runs failed; first, {poison.id}: RuntimeError")
    assert info.runs_succeeded == 2
    after = store.get_experiment(after_id)
    assert after.status == "succeeded" and after.finished_at < final.finished_at  # not held up

    assert sorted(started) == list(range(1, cap + 1)) and sorted(not_before) == list(range(1, cap))
    measured = []
    for attempt in range(1, cap):
        delay = backoff * 2 ** (attempt - 1)
        # not_before = the failure + the delay: after the attempt started, before this test saw it queued
        back_off = not_before[attempt] - seen_failed[attempt]
        assert back_off <= delay + 0.05, (attempt, back_off, delay)
        assert not_before[attempt] - started[attempt] >= delay - 0.01
        assert started[attempt + 1] >= not_before[attempt] - 0.01  # honoured by the next claim
        measured.append(round(back_off, 2))
    rh.assert_consistent(service.db_path)
    store.close()
    rh.record(
        "retry_backoff",
        backoff_seconds=backoff,
        max_attempts=cap,
        configured_delays=[backoff * 2 ** (n - 1) for n in range(1, cap)],
        measured_backoff_seconds=measured,
        final_status=final.status,
        attempts=final.attempt,
        other_experiment_finished_first=True,
    )
