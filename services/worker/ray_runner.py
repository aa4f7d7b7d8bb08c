"""The Ray side of the queue worker: connecting, the run task, and the progress board.

A run executes as ONE Ray task (``run_task``) that is pure computation: it calls
``motionlearn.study.experiment.execute_run`` and returns the ``RunResult`` to the
queue worker, which alone talks to the database.

Progress and checkpoints leave a running task through a small actor, the
*progress board* (``ProgressBoard``): the task calls ``board.report.remote(...)``
and ``board.checkpoint.remote(...)`` fire-and-forget (progress throttled to a
few calls a second inside the task), the board keeps only the latest of each per
run attempt, and the queue worker drains it each loop and writes it to the store
(``heartbeat(progress=...)``, ``save_checkpoint``), fenced by the run's lease. A batch task also
posts each run's outcome there as the run ends (``finished``): the worker stores it at once,
while the run's batch-mates train on.

Plugin protocols: ``MOTIONLEARN_EXTRA_PROTOCOLS`` (``Settings.extra_protocols``) lists
importable modules that register protocols (``motionlearn.study.plugins``). The queue worker
imports them at start-up and passes the list to every task, which imports them in its
Ray worker process before executing (Ray workers are separate processes, possibly on
other machines, so the driver's registrations do not reach them by themselves). The
modules must be importable on every Ray node.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import ray

from services.worker import ray_env, session
from services.worker.actor_pool import population_wrapper
from motionlearn.study.experiment import execute_run, plan
from motionlearn.study.plugins import PLUGINS_ENV, load_plugins

log = logging.getLogger("motionlearn.worker")

EXTRA_PROTOCOLS_ENV = PLUGINS_ENV
PROGRESS_INTERVAL = 0.25
"""Seconds between two progress messages a task sends (the latest one wins)."""
ERROR_TAIL_CHARS = 4000
PROJECT_ROOT = Path(__file__).resolve().parents[2]
"""The folder holding ``motionlearn/`` and ``services/`` (put on local Ray workers' PYTHONPATH)."""


# ------------------------------------------------------------------ connecting


def connect(settings: Any) -> bool:
    """Connect this process to Ray unless it already is; returns True if this call did ``ray.init``.

    ``settings.ray_address`` (``RAY_ADDRESS``) joins an existing cluster, with Ray's token
    authentication as the cluster has it; without it a fresh local cluster is started on
    ``settings.ray_num_cpus`` or all cores, on 127.0.0.1 (services/worker/ray_env.py arranged the
    environment of both before Ray was imported). A cluster that refuses us for want of a token
    raises :class:`RayConnectError` with a message saying how to give it.
    """
    if ray.is_initialized():
        return False
    address = getattr(settings, "ray_address", None)
    ray_env.prepare(address or "")  # checks that Ray was imported with the environment this case needs
    if address:
        log.info("joining the Ray cluster at %s (Ray auth mode: %s)", address, ray_env.auth_mode())
        try:
            ray.init(address=address)
        except ray.exceptions.AuthenticationError as exc:
            source = ray_env.token_source()
            detail = (
                f"{'no token found' if source is None else 'token from ' + source}; Ray said: {str(exc).split('. ')[0]}"
            )
            raise RayConnectError(ray_env.TOKEN_HELP.format(address=address, detail=detail)) from None
        return True
    num_cpus = getattr(settings, "ray_num_cpus", None) or os.cpu_count() or 1
    log.info("starting a local Ray cluster with %d CPUs", num_cpus)
    nice = int(getattr(settings, "worker_nice", 0) or 0)
    log.info("Ray worker processes at nice +%d", nice)
    # Ray's raylet starts each worker process that much nicer than itself (its worker_niceness)
    # and, with worker_session, each of them makes itself a session at the lowest autogroup priority
    # (services/worker/session.py: under autogroup scheduling a nice value orders only its own session)
    own_session = bool(getattr(settings, "worker_session", False))
    log.info("Ray worker processes in a session of their own at autogroup nice 19: %s", own_session)
    ray.init(
        address="local",
        num_cpus=num_cpus,
        include_dashboard=False,
        runtime_env=local_runtime_env(own_session=own_session),
        _system_config={"worker_niceness": nice},
    )
    return True


class RayConnectError(RuntimeError):
    """The Ray cluster could not be joined (a message for the user, no traceback needed)."""


def local_runtime_env(own_session: bool = False) -> dict[str, Any]:
    """Job runtime_env of a local cluster: the project on the workers' PYTHONPATH (works uninstalled, too);
    with ``own_session``, each worker process starts by ``session.own_session`` (its own session and
    autogroup, at the lowest priority)."""
    paths = [str(PROJECT_ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    env: dict[str, Any] = {"env_vars": {"PYTHONPATH": os.pathsep.join(dict.fromkeys(paths))}}
    if own_session:
        env["worker_process_setup_hook"] = session.HOOK
    return env


def cluster_cpus() -> int:
    """Whole CPUs of the cluster (the number of runs the worker keeps in flight)."""
    return int(ray.cluster_resources().get("CPU", 0))


# ------------------------------------------------------------------ the progress board


@ray.remote(num_cpus=0, max_concurrency=1)
class ProgressBoard:
    """Latest progress and latest checkpoint per run attempt, drained by the queue worker.

    Keys are ``(run_id, attempt)``, so a late message of an earlier attempt is
    never taken for the current one.
    """

    def __init__(self) -> None:
        self._progress: dict[tuple[str, int], dict[str, Any]] = {}
        self._checkpoints: dict[tuple[str, int], bytes] = {}
        self._finished: dict[tuple[str, int], tuple[str, Any, float]] = {}

    def report(self, key: tuple[str, int], progress: dict[str, Any]) -> None:
        self._progress[key] = progress

    def checkpoint(self, key: tuple[str, int], data: bytes) -> None:
        self._checkpoints[key] = data

    def finished(self, key: tuple[str, int], outcome: tuple[str, Any, float]) -> None:
        """A run of a batch task ended: (status, RunResult or error text, wall), before its task returns."""
        self._finished[key] = outcome

    def drain(
        self,
    ) -> tuple[
        dict[tuple[str, int], dict[str, Any]],
        dict[tuple[str, int], bytes],
        dict[tuple[str, int], tuple[str, Any, float]],
    ]:
        """(progress, checkpoints, finished) since the last drain."""
        out = self._progress, self._checkpoints, self._finished
        self._progress, self._checkpoints, self._finished = {}, {}, {}
        return out


def _plain(value: Any) -> Any:
    """JSON-safe progress values (numpy scalars -> Python numbers; non-finite floats -> None)."""
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if hasattr(value, "item") and callable(value.item):
        try:
            return _plain(value.item())
        except (TypeError, ValueError):
            pass
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return str(value)


class _Reporter:
    """The ``progress`` callback of a run inside its task: throttled, fire-and-forget, trailing edge kept."""

    def __init__(self, board: Any, key: tuple[str, int], interval: float) -> None:
        self.board = board
        self.key = key
        self.interval = interval
        self._last = -math.inf
        self._pending: dict[str, Any] | None = None
        self._timer: threading.Timer | None = None
        self._lock = threading.Lock()
        self._closed = False

    def __call__(self, done: int, total: int, info: dict[str, Any]) -> None:
        message = {"done": _plain(done), "total": _plain(total), **{str(k): _plain(v) for k, v in info.items()}}
        now = time.monotonic()
        with self._lock:
            if self._closed:
                return
            wait = self._last + self.interval - now
            if wait <= 0:
                self._last = now
                self._pending = None
            else:
                self._pending = message
                if self._timer is None:  # send the latest one when the interval is over
                    self._timer = threading.Timer(wait, self._flush)
                    self._timer.daemon = True
                    self._timer.start()
                return
        self._send(message)

    def _flush(self) -> None:
        with self._lock:
            message, self._pending, self._timer = self._pending, None, None
            if message is None or self._closed:
                return
            self._last = time.monotonic()
        self._send(message)

    def _send(self, message: dict[str, Any]) -> None:
        try:
            self.board.report.remote(self.key, message)
        except Exception:  # a lost board must not fail the run
            pass

    def save_checkpoint(self, data: bytes) -> None:
        try:
            self.board.checkpoint.remote(self.key, bytes(data))
        except Exception:
            pass

    def close(self) -> None:
        with self._lock:
            self._closed = True
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None


# ------------------------------------------------------------------ the run task

_PLANS: dict[str, list[Any]] = {}


def _cells(spec: Any) -> list[Any]:
    """``plan(spec)``, cached per spec in this Ray worker process (runs of one experiment share it)."""
    key = spec.to_json()
    cells = _PLANS.get(key)
    if cells is None:
        if len(_PLANS) >= 32:
            _PLANS.clear()
        cells = _PLANS[key] = plan(spec)
    return cells


def error_text(exc: BaseException) -> str:
    """One summary line, then the tail of the traceback."""
    summary = f"{type(exc).__name__}: {exc}".strip()
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    if len(tb) > ERROR_TAIL_CHARS:
        tb = "...\n" + tb[-ERROR_TAIL_CHARS:]
    return f"{summary[:1000]}\n{tb}"


def execute_task(
    spec: Any,
    cell_index: int,
    run_index: int,
    checkpoint: bytes | None,
    board: Any,
    key: tuple[str, int],
    extra_modules: tuple[str, ...] = (),
    progress_interval: float = PROGRESS_INTERVAL,
    population_actors: int = 0,
) -> tuple[str, Any, float]:
    """The body of ``run_task``: ``("ok", RunResult, wall_seconds)`` or ``("error", text, wall_seconds)``.
    ``population_actors`` >= 2: HAEA searches worth it evaluate on that many actors (``actor_pool``)."""
    t0 = time.perf_counter()
    reporter = _Reporter(board, key, progress_interval) if board is not None else None
    wrapper, close_pool = population_wrapper(population_actors)
    try:
        load_plugins(extra_modules or None)  # this Ray worker process registers the plug-ins too (None: env)
        cells = _cells(spec)
        t0 = time.perf_counter()  # wall_seconds: the run itself, not this process's first imports
        result = execute_run(
            spec,
            cell_index,
            run_index,
            progress=reporter,
            checkpoint=checkpoint,
            save_checkpoint=reporter.save_checkpoint if reporter is not None else None,
            cells=cells,
            problem_wrapper=wrapper,
        )
        return "ok", result, time.perf_counter() - t0
    except Exception as exc:
        return "error", error_text(exc), time.perf_counter() - t0
    finally:
        close_pool()
        if reporter is not None:
            reporter.close()


run_task = ray.remote(num_cpus=1, max_retries=0)(execute_task)
"""One run as one Ray task. Never retried by Ray: retries are the queue's (attempts, back-off)."""


def execute_batch_task(
    items: list[tuple[Any, int, int, bytes | None, tuple[str, int]]],
    board: Any,
    extra_modules: tuple[str, ...] = (),
    progress_interval: float = PROGRESS_INTERVAL,
) -> list[tuple[tuple[str, int], str, Any, float]]:
    """Several runs, of any cells, protocols and experiments, in one task, trained together
    (``motionlearn.study.batched.execute_many``: one engine per network rule, each run's result the one
    ``execute_task`` gives it alone).

    ``items``: (spec, cell index, run index, checkpoint, board key) per run. A run's outcome goes to the
    board (``finished``) as soon as the run ends, so the worker stores it while its batch-mates train on,
    and is returned again at the end (the board may have been lost): per run, ``(key, "ok", RunResult,
    wall)`` or ``(key, "error", text, wall)``; a run that raises fails alone; wall is the time from the
    start of the batch to that run's end.
    """
    t0 = time.perf_counter()
    reporters = {} if board is None else {key: _Reporter(board, key, progress_interval) for *_, key in items}
    keys = [key for *_, key in items]
    outcomes: dict[tuple[str, int], tuple[str, Any, float]] = {}
    try:
        load_plugins(extra_modules or None)  # as in execute_task
        from motionlearn.study.batched import Job, execute_many, network_widths  # the engine only where it runs

        jobs = [Job(spec, cell, run, _cells(spec), tag=key) for spec, cell, run, _, key in items]
        checkpoints = {key: checkpoint for *_, checkpoint, key in items}
        t0 = time.perf_counter()
        errors: dict[Any, BaseException] = {}

        def run_kwargs(job: Any) -> dict[str, Any]:
            rep = reporters.get(job.tag)
            return {
                "progress": rep,
                "checkpoint": checkpoints[job.tag],
                "save_checkpoint": rep.save_checkpoint if rep is not None else None,
            }

        def on_run_done(job: Any, result: Any) -> None:
            outcomes[job.tag] = outcome = ("ok", result, time.perf_counter() - t0)
            if board is not None:
                try:
                    board.finished.remote(job.tag, outcome)
                except Exception:  # a lost board: the result still comes back with the task
                    pass

        execute_many(
            jobs,
            slots=len(jobs),
            widths=network_widths(jobs),
            on_run_done=on_run_done,
            run_kwargs=run_kwargs,
            errors=errors,
        )
    except Exception as exc:  # the batch itself failed (a plugin import, the shared engine): every run left
        text, wall = error_text(exc), time.perf_counter() - t0
        return [(key, *outcomes.get(key, ("error", text, wall))) for key in keys]
    finally:
        for rep in reporters.values():
            rep.close()
    wall = time.perf_counter() - t0
    return [(key, *outcomes[key]) if key in outcomes else (key, "error", error_text(errors[key]), wall) for key in keys]


batch_task = ray.remote(num_cpus=1, max_retries=0)(execute_batch_task)
"""Several runs (any cells whose networks share a rule) as one Ray task (one CPU: one kernel's lanes)."""
