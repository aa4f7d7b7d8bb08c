"""Resume inside a run: an nn run checkpoints after every target; after a crash (kill -9 of the queue
worker, or of the Ray worker process executing the run) the next attempt starts from the last stored
checkpoint, not from target 0, and ends with the result of an uninterrupted run, bit for bit.

What a crash costs at most: the targets processed since the last *stored* checkpoint (at most one,
plus whatever finished in the ~0.2 s before the worker drained the checkpoint to the database), and
the wait until the run is claimed again: the lease (``lease_seconds``) after a dead queue worker, the
retry back-off (``retry_backoff_seconds``) after a dead Ray worker process.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

import reliability_harness as rh

SPEC = {
    "protocol": "nn-independent",
    "runs": 1,
    "seed": 5,
    "set": {"robot.joints": 2, "training.size": 30, "network.max_iterations": 3000, "training.test_targets": 20},
}


def _processed(checkpoint: bytes) -> int:
    """Targets processed in a stored training checkpoint."""
    from motionlearn.study.experiment import plan
    from motionlearn.core.spec import ExperimentSpec
    from motionlearn.learning.training import TrainingProcess

    cfg = plan(ExperimentSpec.model_validate(SPEC))[0].config
    return TrainingProcess.from_bytes(cfg, checkpoint, seeded=False).counters.processed


@pytest.mark.parametrize("victim", ["queue-worker", "ray-worker"])
def test_a_crashed_run_resumes_from_its_last_checkpoint(make_service, ray_head, victim):
    service = make_service(f"resume-{victim}", ray_address=ray_head.address, lease_seconds=2.0, heartbeat_seconds=0.2)
    service.start_api()
    worker = service.start_worker()
    experiment_id = service.submit(SPEC)
    store = service.store()
    (run,) = store.list_runs(experiment_id)

    def stored() -> tuple[int, bytes | None, int | None]:
        (row,) = service.sql(
            "SELECT json_extract(progress, '$.done'), checkpoint, checkpoint_attempt FROM runs WHERE id = ?", run.id
        )
        return row

    # let it get a few targets in, with a checkpoint stored
    rh.wait_until(
        lambda: (s := stored())[1] is not None and (s[0] or 0) >= 4,
        120,
        0.02,
        "progress past target 4 with a stored checkpoint",
    )
    if victim == "queue-worker":
        done_at_kill, checkpoint, _ = stored()
        worker.kill9()
        killed_at = time.monotonic()
    else:
        (pid,) = rh.wait_until(lambda: ray_head.task_processes() or None, 30, what="the run's Ray worker process")
        done_at_kill, checkpoint, _ = stored()
        os.kill(pid, signal.SIGKILL)
        killed_at = time.monotonic()
    resume_from = _processed(checkpoint)  # a lower bound: the queue worker may store a later one
    assert resume_from > 0

    if victim == "queue-worker":
        worker = service.start_worker()
    seen: list[int] = []  # progress ("done") of the second attempt, as the store shows it
    second_started = None

    def finished() -> bool:
        nonlocal second_started, resume_from
        info = store.get_run(run.id)
        if info.attempt >= 2 and info.status == "running":
            second_started = second_started or time.monotonic()
            _, data, data_attempt = stored()
            if data is not None and data_attempt == 1:  # the checkpoint the second attempt was handed
                resume_from = _processed(data)
            if info.progress.get("done"):
                seen.append(info.progress["done"])
        return info.status == "succeeded"

    rh.wait_until(finished, 180, 0.01, "the resumed run to succeed")
    worker.stop()
    info = store.get_run(run.id)
    assert info.attempt == 2
    assert seen and min(seen) > resume_from, (resume_from, seen[:5])  # it went on; it never restarted at 1
    assert rh.stored_results(store, experiment_id) == rh.reference_results(SPEC)
    if victim == "ray-worker":
        assert "attempt 1 failed (queued)" in service.logs("worker")
    rh.assert_consistent(service.db_path)
    store.close()
    total = info.progress.get("total") or 0
    rh.record(
        f"resume_after_{victim.replace('-', '_')}_kill",
        progress_done_at_kill=done_at_kill,
        checkpoint_targets=resume_from,
        first_progress_of_attempt_2=min(seen),
        targets_total=total,
        seconds_until_reclaimed=round((second_started or killed_at) - killed_at, 2),
    )
