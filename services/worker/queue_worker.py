"""The queue worker: leases runs from the store and executes each as one Ray task.

Loop (one process, one thread; the store is the only shared state):

1. ``requeue_expired()`` (at most once a second): runs of dead workers go back to the queue.
2. While fewer tasks are in flight than the cluster has CPUs, claim runs and submit
   them as one task (``num_cpus=1, max_retries=0``): one run as a ``run_task``, or, with
   ``batch_runs`` (setting ``MOTIONLEARN_BATCH_RUNS``) above 1, up to that many queued
   runs as a ``batch_task`` that trains their networks together: the oldest queued run
   and, in queue order, runs of ANY experiment, protocol and cell whose network shares its
   rule (``store.claim_compatible`` with ``batched.batch_key``; ``motionlearn.study.batched
   .execute_many``: one engine per rule, each run's result the one it gets alone); 0 sizes
   the batch as ceil(compatible unfinished runs / cluster CPUs). Every run of a batch keeps its
   own lease, heartbeats, progress, checkpoints and result; each run's result is stored as
   soon as the run ends (the task posts it to the progress board), while its batch-mates
   train on. A run whose lease is lost leaves its batch-mates running (its result is
   dropped); the task is stopped once none of its runs is held.
3. ``ray.wait`` (short timeout) collects finished tasks; results are written by the
   worker, never by the task: ``complete_run`` on success, ``fail_run`` with the
   error text and a back-off of ``retry_backoff_seconds * 2**(attempt-1)`` on an
   exception (the store requeues below the attempt cap, else the run fails). Every
   write is fenced by the lease: a ``StaleLease`` drops the run.
4. The progress board is drained: the latest progress of each run is sent with its
   next heartbeat, checkpoints are stored with ``save_checkpoint``.
5. Heartbeats: every ``heartbeat_seconds`` per in-flight run (sooner, at most every
   ``progress_seconds``, when it has new progress). ``heartbeat`` returning False
   (lease lost, experiment cancelled), or the run showing up in
   ``cancelled_run_ids`` (checked every ``poll_seconds``), cancels the task with
   ``ray.cancel(force=True)`` and drops it without another write.

Stop (``stop_event``, SIGTERM/SIGINT under ``motionlearn worker``): claiming stops; in-flight
runs get ``stop_grace_seconds`` (default 0) to finish; results already finished
are still written; the rest are cancelled, their latest checkpoint is stored, and
each run is handed back to the queue at once with ``store.release_run(claim)``
(no attempt used; the next claim gets the checkpoint and resumes) instead of
waiting ``lease_seconds`` for the lease to expire (which would use an attempt).
A worker killed without a graceful stop leaves its leases to expire:
``requeue_expired`` (here and in every claim) returns those runs to the queue.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import ray
from motionlearn.core.spec import ExperimentSpec
from motionlearn.study.experiment import plan
from motionlearn.study.plugins import load_plugins, plugin_modules
from services.store.abstract_store import QUEUED, RUNNING, AbstractStore, ClaimedRun, StaleLease, StoreUnavailable
from services.worker import ray_runner

log = logging.getLogger("motionlearn.worker")

MAX_CONSECUTIVE_ERRORS = 20
STORE_RETRY_PAUSES = (0.2, 1.0, 3.0)
"""Pauses between attempts to store a finished run's result when the database errs transiently."""
MAX_AUTO_BATCH = 64
"""The most runs ``batch_runs=0`` puts in one task (lanes are full long before; a lost task loses less)."""


def _transient(exc: BaseException) -> bool:
    """A store failure worth retrying (the store's own StoreUnavailable: locked, disk I/O, connection lost),
    not a bad result."""
    return isinstance(exc, StoreUnavailable)


@dataclass
class _InFlight:
    """One run attempt being executed; ``ref`` is its task's (shared by the runs of a batch)."""

    claim: ClaimedRun
    ref: Any
    key: tuple[str, int]
    submitted: float
    last_heartbeat: float
    progress: dict[str, Any] | None = None
    progress_dirty: bool = False


def default_owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


class QueueWorker:
    """Executes queued runs on Ray. ``store``: an AbstractStore; ``settings``: services.settings.Settings."""

    def __init__(
        self,
        store: AbstractStore,
        settings: Any,
        *,
        owner: str | None = None,
        progress_seconds: float | None = None,
        wait_seconds: float = 0.1,
        stop_grace_seconds: float = 0.0,
        extra_protocols: tuple[str, ...] | None = None,
    ) -> None:
        self.store = store
        self.settings = settings
        self.owner = owner or default_owner()
        self.lease_seconds = float(settings.lease_seconds)
        self.heartbeat_seconds = float(settings.heartbeat_seconds)
        self.progress_seconds = float(
            progress_seconds if progress_seconds is not None else min(1.0, self.heartbeat_seconds)
        )
        self.poll_seconds = float(settings.poll_seconds)
        self.backoff_seconds = float(settings.retry_backoff_seconds)
        self.wait_seconds = wait_seconds
        self.stop_grace_seconds = stop_grace_seconds
        if extra_protocols is None:  # Settings.extra_protocols, else the environment (same parser)
            extra_protocols = tuple(getattr(settings, "protocol_modules", ())) or plugin_modules()
        self.extra_protocols = tuple(extra_protocols)
        load_plugins(self.extra_protocols)  # the driver parses specs of these protocols too
        self.batch_runs = int(getattr(settings, "batch_runs", 1))
        self.population_actors = int(getattr(settings, "population_actors", 0))
        if self.batch_runs < 0:
            raise ValueError(f"batch_runs must be 0 (auto) or a positive number of runs, got {self.batch_runs}")
        self._tasks: dict[Any, list[_InFlight]] = {}  # ObjectRef -> the runs of that task still held
        self._by_key: dict[tuple[str, int], _InFlight] = {}  # every run held, by (run id, attempt)
        self._board: Any = None
        self._board_ref: Any = None
        self._plans: dict[str, list[Any]] = {}  # spec JSON -> its cells (batch keys)
        self._capacity = 0
        self._capacity_at = -float("inf")
        self._next_claim = 0.0
        self._next_requeue = 0.0
        self._next_cancel_check = 0.0
        self._next_drain = 0.0
        self._queue_seen_empty = False
        self._errors = 0
        self.completed = 0
        self.failed_attempts = 0
        self.tasks_submitted = 0
        if self.lease_seconds <= self.heartbeat_seconds:
            log.warning(
                "lease_seconds (%s) should be well above heartbeat_seconds (%s)",
                self.lease_seconds,
                self.heartbeat_seconds,
            )

    # ------------------------------------------------------------ public API

    @property
    def in_flight(self) -> int:
        """Runs submitted and not yet finished, cancelled or released."""
        return len(self._by_key)

    def run_forever(self, stop_event: threading.Event | None = None) -> None:
        """Process the queue until ``stop_event`` is set, then stop gracefully."""
        stop_event = stop_event or threading.Event()
        self._start()
        log.info("worker %s processing the queue (%d CPUs)", self.owner, self._capacity)
        try:
            while not stop_event.is_set():
                self._guarded_step(stop_event)
        finally:
            self._stop()

    def run_until_idle(self, timeout: float | None = None, stop_event: threading.Event | None = None) -> bool:
        """Process until nothing is queued (or waiting to retry) and nothing is in flight.

        Returns True when idle, False on timeout or stop (in-flight runs are then stopped
        as on a graceful stop).
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        self._start()
        try:
            while True:
                if stop_event is not None and stop_event.is_set():
                    return False
                if deadline is not None and time.monotonic() >= deadline:
                    return False
                self._guarded_step(stop_event)
                if not self._tasks and self._queue_seen_empty and self._queue_empty():
                    return True
        finally:
            self._stop()

    def start_in_thread(self, name: str = "motionlearn-worker") -> tuple[threading.Thread, threading.Event]:
        """Run ``run_forever`` in a daemon thread (for ``motionlearn serve``); set the event to stop, then join.

        Ray is connected here, in the calling thread, so that ``ray.init`` runs in the main thread.
        """
        ray_runner.connect(self.settings)
        stop_event = threading.Event()
        thread = threading.Thread(target=self.run_forever, args=(stop_event,), name=name, daemon=True)
        thread.start()
        return thread, stop_event

    # ------------------------------------------------------------ loop

    def _start(self) -> None:
        if not ray.is_initialized():
            self._board = None  # a board of an earlier Ray session is gone with it
        ray_runner.connect(self.settings)
        if self._board is None:
            self._set_board(self._new_board())
        self._refresh_capacity(force=True)

    def _set_board(self, board: Any) -> None:
        self._board = board
        # Tasks get the handle through one stored object: an actor handle passed inline is
        # re-registered by every task (~10 ms a run here), a stored one costs nothing.
        self._board_ref = ray.put(board)

    @staticmethod
    def _new_board() -> Any:
        """A progress board, waited for: runs are claimed only once their progress can be followed."""
        board = ray_runner.ProgressBoard.remote()
        try:
            ray.get(board.drain.remote(), timeout=60)
        except Exception:
            log.exception("the progress board did not start; progress may show late")
        return board

    def _refresh_capacity(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._capacity_at > 10.0:
            capacity = ray_runner.cluster_cpus()
            if capacity != self._capacity:
                if capacity <= 0:
                    log.warning("the Ray cluster has no CPUs; nothing will be claimed")
                elif not force:
                    log.info("cluster CPUs changed: %d -> %d", self._capacity, capacity)
            self._capacity, self._capacity_at = capacity, now

    def _guarded_step(self, stop_event: threading.Event | None) -> None:
        """One loop step; an unexpected error is logged and retried with back-off, and raised
        after ``MAX_CONSECUTIVE_ERRORS`` in a row (the process supervisor restarts the worker)."""
        try:
            self._step(claiming=True, stop_event=stop_event)
            self._errors = 0
        except Exception:
            self._errors += 1
            if self._errors >= MAX_CONSECUTIVE_ERRORS:
                raise
            pause = min(30.0, self.poll_seconds * 2**self._errors)
            log.exception("worker loop error %d in a row; retrying in %.1f s", self._errors, pause)
            if stop_event is not None:
                stop_event.wait(pause)
            else:
                time.sleep(pause)

    def _step(self, *, claiming: bool, stop_event: threading.Event | None) -> None:
        now = time.monotonic()
        if claiming and now >= self._next_requeue:
            self._next_requeue = now + max(self.poll_seconds, 1.0)
            try:
                n = self.store.requeue_expired()
                if n:
                    log.info("requeued %d run(s) with expired leases", n)
            except Exception:
                log.exception("requeue_expired failed")
        submitted = self._claim_more() if claiming else 0
        if self._tasks:
            self._collect(self.wait_seconds if not submitted else 0.0)
            self._service()
        elif not submitted:
            pause = max(0.0, min(self.poll_seconds, self._next_claim - time.monotonic()))
            if pause:
                if stop_event is not None:
                    stop_event.wait(pause)
                else:
                    time.sleep(pause)

    def _claim_more(self) -> int:
        now = time.monotonic()
        if now < self._next_claim:
            return 0
        self._refresh_capacity()
        submitted = 0
        while len(self._tasks) < self._capacity:
            try:
                claims = self._claim_batch()
            except Exception:
                log.exception("claim_run failed")
                claims = []
            if not claims:
                self._next_claim = time.monotonic() + self.poll_seconds
                self._queue_seen_empty = True
                break
            self._queue_seen_empty = False
            self._submit(claims)
            submitted += 1
        return submitted

    def _claim_batch(self) -> list[ClaimedRun]:
        """The runs of the next task: one, or up to ``batch_runs`` of any cells sharing a network rule
        (0: compatible runs / CPUs)."""
        if self.batch_runs == 1:
            return self.store.claim_runs(self.owner, self.lease_seconds, 1)
        if self.batch_runs > 1:
            return self.store.claim_compatible(self.owner, self.lease_seconds, self.batch_runs, self._batch_key)
        return self.store.claim_compatible(
            self.owner, self.lease_seconds, MAX_AUTO_BATCH, self._batch_key, split=max(1, self._capacity)
        )

    def _batch_key(self, spec: ExperimentSpec, cell_index: int) -> Hashable | None:
        """``batched.batch_key`` of the experiment's cell (the plans cached per spec); None (batched with its own
        cell only) for a spec this process cannot plan: its run then fails in its task, as it would alone,
        instead of failing every claim and holding up the queue."""
        from motionlearn.study.batched import batch_key  # start-up time: it loads numba (the lane engine)

        try:
            text = spec.to_json()
            cells = self._plans.get(text)
            if cells is None:
                if len(self._plans) >= 256:
                    self._plans.clear()
                cells = self._plans[text] = plan(spec)
            return batch_key(cells[cell_index]) if 0 <= cell_index < len(cells) else None
        except Exception:
            log.warning(
                "no batch key for cell %d of a %s spec (batched with its own cell only)",
                cell_index,
                getattr(spec, "protocol", "?"),
                exc_info=True,
            )
            return None

    def _submit(self, claims: list[ClaimedRun]) -> None:
        head = claims[0]
        keys = [(c.run_id, c.attempt) for c in claims]
        if len(claims) == 1:
            ref = ray_runner.run_task.remote(
                head.spec,
                head.cell_index,
                head.run_index,
                head.checkpoint,
                self._board_ref,
                keys[0],
                self.extra_protocols,
                population_actors=self.population_actors,
            )
        else:
            ref = ray_runner.batch_task.remote(
                [(c.spec, c.cell_index, c.run_index, c.checkpoint, k) for c, k in zip(claims, keys)],
                self._board_ref,
                self.extra_protocols,
            )
        now = time.monotonic()
        runs = [_InFlight(claim=c, ref=ref, key=k, submitted=now, last_heartbeat=now) for c, k in zip(claims, keys)]
        self._tasks[ref] = runs
        self._by_key.update((run.key, run) for run in runs)
        self.tasks_submitted += 1
        log.debug("submitted runs %s", [(c.experiment_id, c.cell_index, c.run_index) for c in claims])

    def _collect(self, timeout: float) -> None:
        refs = list(self._tasks)
        ready, rest = ray.wait(refs, num_returns=1, timeout=timeout)
        if ready and rest:
            more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
            ready += more
        for ref in ready:
            runs = self._tasks.pop(ref)
            for run in runs:
                self._by_key.pop(run.key, None)
            try:
                value = ray.get(ref)
            except ray.exceptions.RayError as exc:  # the worker process died, out of memory, ...
                text = ray_runner.error_text(exc)
                outcomes = {run.key: ("error", text, time.monotonic() - run.submitted) for run in runs}
            else:
                outcomes = (
                    {key: (status, payload, wall) for key, status, payload, wall in value}
                    if isinstance(value, list)
                    else {runs[0].key: value}
                )
            for run in runs:  # runs abandoned meanwhile are no longer in the list: nothing is written for them
                self._finish(run, *outcomes[run.key])

    def _drop(self, run: _InFlight) -> None:
        """Stop holding ``run``; its task is cancelled once it holds no run."""
        self._by_key.pop(run.key, None)
        runs = self._tasks.get(run.ref)
        if runs is None:
            return
        runs[:] = [other for other in runs if other is not run]  # identity: a dataclass compares by fields
        if not runs:
            del self._tasks[run.ref]
            ray.cancel(run.ref, force=True)

    def _finish(self, run: _InFlight, status: str, payload: Any, wall: float) -> None:
        claim = run.claim
        if status == "ok":
            for retry in range(len(STORE_RETRY_PAUSES) + 1):
                try:
                    self.store.complete_run(claim, payload, wall)
                    self.completed += 1
                    log.debug("run %s succeeded in %.3f s", claim.run_id, wall)
                    return
                except StaleLease:
                    log.warning("run %s attempt %d: lease lost, result dropped", claim.run_id, claim.attempt)
                    return
                except Exception as exc:
                    if _transient(exc) and retry < len(STORE_RETRY_PAUSES):
                        log.warning("run %s: storing the result failed (%s); retrying", claim.run_id, exc)
                        time.sleep(STORE_RETRY_PAUSES[retry])
                        continue
                    log.exception("run %s: storing the result failed", claim.run_id)
                    status, payload = "error", "could not store the result: " + ray_runner.error_text(exc)
                    break
        self._fail(claim, payload)

    def _fail(self, claim: ClaimedRun, text: str) -> None:
        delay = self.backoff_seconds * 2 ** max(0, claim.attempt - 1)
        self.failed_attempts += 1
        try:
            new_status = self.store.fail_run(claim, text, retry_delay=delay)
            log.warning(
                "run %s attempt %d failed (%s): %s",
                claim.run_id,
                claim.attempt,
                new_status,
                text.splitlines()[0] if text else "",
            )
        except StaleLease:
            log.warning("run %s attempt %d: lease lost, failure dropped", claim.run_id, claim.attempt)
        except Exception:
            log.exception("run %s: fail_run failed", claim.run_id)

    def _abandon(self, run: _InFlight, why: str) -> None:
        """Stop a run the store no longer lets us hold (its task, once no run of it is held); no further writes."""
        self._drop(run)
        log.info("run %s attempt %d stopped: %s", run.claim.run_id, run.claim.attempt, why)

    # ------------------------------------------------------------ progress, checkpoints, heartbeats

    def _service(self) -> None:
        now = time.monotonic()
        if now >= self._next_drain:
            # each drain is a Ray actor call (about a tenth of the service's CPU at 0.2 s during the faithful
            # study); progress is written at most every progress_seconds anyway, so drain at that pace
            self._next_drain = now + self.progress_seconds
            self._drain_board()
        if now >= self._next_cancel_check and self._by_key:
            self._next_cancel_check = now + self.poll_seconds
            try:
                cancelled = self.store.cancelled_run_ids([r.claim.run_id for r in self._by_key.values()])
            except Exception:
                log.exception("cancelled_run_ids failed")
                cancelled = set()
            for run in [r for r in self._by_key.values() if r.claim.run_id in cancelled]:
                self._abandon(run, "experiment cancelled")
        self._heartbeats(time.monotonic())

    def _drain_board(self) -> None:
        try:
            progress, checkpoints, finished = ray.get(self._board.drain.remote(), timeout=10)
        except Exception:
            log.exception("progress board lost; starting a new one (progress of running runs is lost)")
            self._set_board(self._new_board())
            return
        for key, message in progress.items():
            run = self._by_key.get(key)
            if run is not None:
                run.progress, run.progress_dirty = message, True
        for key, data in checkpoints.items():
            run = self._by_key.get(key)
            if run is None:
                continue
            try:
                self.store.save_checkpoint(run.claim, data)
            except StaleLease:
                self._abandon(run, "lease lost")
            except Exception:
                log.exception("run %s: save_checkpoint failed", run.claim.run_id)
        for key, outcome in finished.items():  # runs of batch tasks that ended before their task
            run = self._by_key.pop(key, None)
            if run is None:
                continue
            runs = self._tasks.get(run.ref)
            if runs is not None:  # the task keeps running for its other runs (and is collected when it ends)
                runs[:] = [other for other in runs if other is not run]
            self._finish(run, *outcome)

    def _heartbeats(self, now: float) -> None:
        """The heartbeats due (with any new progress), all in one store call: one transaction a pass however
        many runs are in flight (a batch task holds up to MAX_AUTO_BATCH)."""
        due = []
        for run in self._by_key.values():
            age = now - run.last_heartbeat
            if age >= self.heartbeat_seconds or (run.progress_dirty and age >= self.progress_seconds):
                run.last_heartbeat = now
                due.append(run)
        if not due:
            return
        try:
            alive = self.store.heartbeats(
                [(run.claim, run.progress if run.progress_dirty else None) for run in due], self.lease_seconds
            )
        except Exception:
            log.exception("heartbeats of %d runs failed (%s ...)", len(due), due[0].claim.run_id)
            return
        for run, ok in zip(due, alive):
            run.progress_dirty = False
            if not ok:
                self._abandon(run, "lease lost or experiment cancelled")

    # ------------------------------------------------------------ idle and stop

    def _queue_empty(self) -> bool:
        """No experiment has queued (or backing-off) or running runs."""
        try:
            for status in (QUEUED, RUNNING):
                _, total = self.store.list_experiments(status=status, limit=1)
                if total:
                    return False
        except Exception:
            log.exception("list_experiments failed")
            return False
        return True

    def _stop(self) -> None:
        try:
            self._hand_back()
        except Exception:
            log.exception("stopping in-flight runs failed; their leases will expire")
            self._tasks.clear()
            self._by_key.clear()

    def _hand_back(self) -> None:
        if not self._tasks:
            return
        deadline = time.monotonic() + self.stop_grace_seconds
        while self._tasks and time.monotonic() < deadline:
            self._step(claiming=False, stop_event=None)
        if self._tasks:
            self._collect(0.0)  # results that are already there are kept
            self._drain_board()  # the latest checkpoints are stored: the next attempt resumes from them
        for run in list(self._by_key.values()):
            self._drop(run)
            claim = run.claim
            try:
                self.store.release_run(claim)
                log.info("run %s attempt %d handed back to the queue (worker stopping)", claim.run_id, claim.attempt)
            except StaleLease:
                pass
            except Exception:
                log.exception("run %s: handing back failed; its lease will expire", claim.run_id)
