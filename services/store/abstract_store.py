"""The store's contract: what the API and the worker may ask of persistence.

One implementation (``sqlalchemy_store.SqlAlchemyStore``, SQLite) backs it; the
interface exists so that the API and the worker are written against meaning,
not tables (MLflow's ``abstract_store`` is the model).

Statuses: queued -> running -> succeeded | failed | cancelled; a run that fails
an attempt returns to queued (with a back-off ``not_before``) until its attempt
cap. Terminal states are never left.

Leases and fencing: ``claim_run`` starts attempt n of a run (``attempt`` only
ever grows: it is the fencing token) and leases it to ``owner``. Every write of
the worker (heartbeat, save_checkpoint, complete_run, fail_run, release_run) is
accepted only while the run is still ``running`` under that same (owner,
attempt); otherwise heartbeat returns False and the others raise StaleLease.

Cancelling an experiment is immediate: its queued *and* running runs become
``cancelled`` at once (running ones keep ``cancel_requested=True`` as the record
that a worker was on them). The worker learns it from ``heartbeat`` returning
False or from ``cancelled_run_ids``, stops the task and writes nothing more
(a late write is refused as stale).

Experiment status: queued until a run is claimed, then running; once every run
is terminal, succeeded (all succeeded) or failed (any failed); cancelled by
``cancel_experiment``. ``version`` bumps with every change of the experiment's
status, counts or summed progress.

Times are timezone-aware UTC datetimes.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from motionlearn.report.query import Term
from motionlearn.core.results import RunResult
from motionlearn.core.spec import ExperimentSpec

QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED = "queued", "running", "succeeded", "failed", "cancelled"
STATUSES = (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED)
TERMINAL = frozenset({SUCCEEDED, FAILED, CANCELLED})


@dataclass(frozen=True)
class CellRuns:
    """One cell's runs, for the work-weighted progress (``services.api.schemas``: work_fraction, eta)."""

    cell: int
    runs: int
    done: int  # in a terminal state
    running_fraction: float  # sum over its running runs of the share of their own work done
    mean_seconds: float | None  # mean wall_seconds of its succeeded runs (None before the first)
    projected_seconds: float | None = None
    """Mean over its running runs that have done half their work of elapsed / share: what one run of the
    cell looks like it will take, before any has finished."""


@dataclass(frozen=True)
class ExperimentInfo:
    id: str
    spec: ExperimentSpec
    status: str
    created_at: datetime
    updated_at: datetime
    finished_at: datetime | None
    runs_total: int
    runs_done: int  # runs in a terminal state
    runs_succeeded: int
    runs_failed: int
    runs_running: int
    progress: dict[str, Any]  # e.g. {"targets_done": 12, "targets_total": 80} summed over running runs
    version: int  # bumps on every change visible in GET /experiments/{id} (ETag, long-poll)
    idempotency_key: str | None = None
    error: str | None = None  # failed: how many runs failed and the first one's error
    runs_queued: int = 0  # waiting (including runs backing off before a retry)
    runs_cancelled: int = 0
    name: str | None = None  # the current name (spec.name as submitted, unless edited)
    tags: tuple[str, ...] = ()
    notes: str | None = None
    started_at: datetime | None = None  # the first claim of any of its runs
    running_fraction: float = 0.0
    """Sum over running runs of the share of their own work done (targets_done / targets_total where the
    protocol reports it): runs_done + running_fraction runs' worth of work is behind the experiment."""
    cells: tuple[CellRuns, ...] = ()
    """The same counts per cell (cells of a sweep or of a protocol cost different work per run)."""


SORT_KEYS = ("created", "name", "protocol", "status")
"""``list_experiments(sort=...)``: by creation time, name, protocol or status (ties: newest first, then id)."""
_ASCII_LOWER = str.maketrans("ABCDEFGHIJKLMNOPQRSTUVWXYZ", "abcdefghijklmnopqrstuvwxyz")


def list_position(info: ExperimentInfo, sort: str) -> tuple[Any, datetime, str]:
    """Where ``info`` stands in ``list_experiments(sort=sort)``: (the sort key's value, created_at, id), the
    ``after`` of the next page. The name's key is the name with ASCII letters lowered (SQLite's ``lower()``:
    ``Émile`` and ``émile`` differ), "" for none; created's key is created_at itself."""
    key = {
        "created": info.created_at,
        "name": (info.name or "").translate(_ASCII_LOWER),
        "protocol": info.spec.protocol,
        "status": info.status,
    }[sort]
    return key, info.created_at, info.id


UNCHANGED: Any = object()
"""``update_experiment``'s default for a field it leaves as it is."""

STAMP_NOW: Any = object()
"""``get_experiment`` and ``unchanged_experiment``'s default ``stamp``: the store reads its commit stamp itself, then."""


@dataclass(frozen=True)
class RunInfo:
    id: str
    experiment_id: str
    cell_index: int
    run_index: int
    status: str
    attempt: int
    max_attempts: int
    owner: str | None
    lease_expires_at: datetime | None
    started_at: datetime | None
    finished_at: datetime | None
    progress: dict[str, Any]
    error: str | None  # the last attempt's error (kept on a requeued run too)
    wall_seconds: float | None
    cancel_requested: bool = False  # cancelled while a worker was running it
    not_before: datetime | None = None  # queued: not claimed before this (retry back-off)


@dataclass(frozen=True)
class ClaimedRun:
    """A lease on one attempt of one run. Writes are accepted only with a matching (owner, attempt)."""

    run_id: str
    experiment_id: str
    spec: ExperimentSpec
    cell_index: int
    run_index: int
    owner: str
    attempt: int
    lease_expires_at: datetime
    checkpoint: bytes | None = None


@dataclass(frozen=True)
class StoredResult:
    run: RunInfo
    result: RunResult
    artifact_digests: dict[str, str] = field(default_factory=dict)  # name -> sha256 hex
    artifact_formats: dict[str, str] = field(default_factory=dict)  # name -> format tag


class StaleLease(Exception):
    """The caller no longer holds the lease for that attempt: its write was refused."""


class StoreUnavailable(Exception):
    """The store failed transiently (database locked, disk I/O error, connection lost): nothing was written,
    and the same call may succeed if tried again. Every store raises this, never its driver's own errors, so
    callers (the worker's retries) need not know the database behind it."""


class NotFound(KeyError):
    """No experiment, run or artifact of that id/name; the message names it."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else "not found"


ARTIFACT_FORMATS = {
    ".png": "png",
    ".json": "json",
    ".csv": "csv",
    ".npy": "npy",
    ".npz": "npz",
    ".pt": "torch-state-dict",
}


def default_artifact_format(name: str) -> str:
    """The format tag of an artifact when complete_run is not told: ``weights`` is a torch state_dict."""
    if name == "weights":
        return "torch-state-dict"
    for suffix, tag in ARTIFACT_FORMATS.items():
        if name.endswith(suffix):
            return tag
    return "bytes"


class AbstractStore(abc.ABC):
    # ---- experiments
    @abc.abstractmethod
    def create_experiment(
        self, spec: ExperimentSpec, cells: int, *, idempotency_key: str | None = None, max_attempts: int = 3
    ) -> tuple[ExperimentInfo, bool]:
        """Create the experiment and its cells x runs rows atomically; returns (info, created).

        With an idempotency key already used, returns the existing experiment and False
        (a different spec or cell count under the same key raises ValueError, as do cells < 1
        and max_attempts < 1)."""

    @abc.abstractmethod
    def get_experiment(self, experiment_id: str, *, stamp: int | None = STAMP_NOW) -> ExperimentInfo:
        """Raises NotFound. ``stamp``: a ``commit_stamp()`` reading the caller took before this call (the API's
        event loop, so that only it uses the stamp's connection), kept with the info as the proof
        ``unchanged_experiment`` compares; by default the store reads one itself."""

    def commit_stamp(self) -> int | None:
        """A reading that, equal to a later one, proves that nothing committed in between (any connection, any
        process); None proves nothing. Never waits: the API's event loop calls it. This default proves nothing."""
        return None

    def unchanged_experiment(self, experiment_id: str, stamp: int | None = STAMP_NOW) -> ExperimentInfo | None:
        """What ``get_experiment`` would return, if this store can prove without waiting (no query that may
        block: it is called on the API's event loop) that the info it returned last is still current as of
        ``stamp`` (a ``commit_stamp()`` reading; by default one taken now); None otherwise (then ask
        ``get_experiment``). This default proves nothing."""
        return None

    @abc.abstractmethod
    def list_experiments(
        self,
        *,
        status: str | None = None,
        limit: int = 50,
        offset: int = 0,
        protocol: str | None = None,
        tag: str | None = None,
        query: str | None = None,
        sort: str = "created",
        descending: bool = True,
        after: tuple[Any, datetime, str] | None = None,
        terms: Sequence[Term] = (),
    ) -> tuple[list[ExperimentInfo], int]:
        """A page of experiments and the total count with the filters: ``status``, ``protocol``, ``tag`` (one of
        its tags, exactly), ``query`` (a case-insensitive substring of its name, notes or id), ``terms`` (the
        experiment-wide terms of a ``motionlearn.report.query`` filter: status, protocol, name, id, times, tags;
        ValueError for a per-cell one). Sorted by
        ``sort`` (one of SORT_KEYS; ties newest first, then by id, descending). ``after`` (keyset pagination):
        only the experiments after this position, ``list_position(info, sort)`` of the previous page's last one
        (the total still counts every match). Unknown status or sort key: ValueError."""

    @abc.abstractmethod
    def update_experiment(
        self,
        experiment_id: str,
        *,
        name: str | None = UNCHANGED,
        tags: list[str] = UNCHANGED,
        notes: str | None = UNCHANGED,
    ) -> ExperimentInfo:
        """Edit what describes an experiment (never its spec or its runs): the fields given change, the version
        bumps if anything did. NotFound for an unknown id. Values are the caller's to validate."""

    @abc.abstractmethod
    def cancel_experiment(self, experiment_id: str) -> ExperimentInfo:
        """Queued and running runs become cancelled at once (running ones with cancel_requested; their
        worker's next heartbeat returns False). An experiment already terminal is returned unchanged."""

    @abc.abstractmethod
    def wait_for_change(self, experiment_id: str, version: int, timeout: float) -> ExperimentInfo:
        """Block until the experiment's version differs from ``version`` or timeout; returns the latest."""

    # ---- runs
    @abc.abstractmethod
    def list_runs(
        self,
        experiment_id: str,
        *,
        status: str | None = None,
        cell: int | None = None,
        after: tuple[int, int] | None = None,
        limit: int | None = None,
    ) -> list[RunInfo]:
        """The experiment's runs by (cell_index, run_index); NotFound for an unknown experiment. Optionally only
        those of ``status`` / ``cell``, after the run ``after`` = (cell_index, run_index), at most ``limit``."""

    @abc.abstractmethod
    def get_run(self, run_id: str) -> RunInfo:
        """Raises NotFound."""

    @abc.abstractmethod
    def get_result(self, run_id: str) -> StoredResult | None:
        """The run's result with its artifacts, None until it succeeded; NotFound for an unknown run."""

    @abc.abstractmethod
    def get_artifact(self, run_id: str, name: str) -> tuple[bytes, str, str]:
        """(data, sha256 hex, format tag); NotFound naming the run or the artifact."""

    @abc.abstractmethod
    def experiment_results(
        self, experiment_id: str, *, with_artifacts: bool = False
    ) -> dict[tuple[int, int], RunResult]:
        """Results of the succeeded runs keyed by (cell_index, run_index).

        Artifacts (weights...) are left out unless asked for: summaries do not need the bytes."""

    # ---- queue
    @abc.abstractmethod
    def claim_run(self, owner: str, lease_seconds: float) -> ClaimedRun | None:
        """Atomically lease the oldest runnable queued run (not_before passed), or None.

        Expired leases are requeued first (as requeue_expired), so a dead worker's run is found
        by the next claim. The claim carries the checkpoint saved by an earlier attempt, if any."""

    @abc.abstractmethod
    def claim_runs(
        self,
        owner: str,
        lease_seconds: float,
        limit: int,
        *,
        experiment_id: str | None = None,
        cell_index: int | None = None,
        split: int | None = None,
    ) -> list[ClaimedRun]:
        """``claim_run``, then up to ``limit - 1`` more runnable queued runs of the same experiment and
        cell (lowest run index first), in one transaction: a batch one task trains together.
        ``split``: the batch is at most ceil(runs / split) runs (the experiment's runs shared by that
        many CPUs). ``experiment_id`` and ``cell_index`` restrict the first run too."""

    def claim_compatible(
        self,
        owner: str,
        lease_seconds: float,
        limit: int,
        compatible: Callable[[ExperimentSpec, int], Hashable | None],
        *,
        split: int | None = None,
    ) -> list[ClaimedRun]:
        """``claim_run``, then up to ``limit - 1`` more runnable queued runs, in queue order, of ANY experiment
        and cell whose key ``compatible(spec, cell_index)`` equals the first run's (a key None: only runs of
        the first's cell), in one transaction: a batch of several cells one task trains together
        (``services.store.claim_mixed``). ``split`` as in ``claim_runs``, of the unfinished
        compatible runs (queued or running, the first one's included). Each run gets its own lease. This default: ``claim_runs`` (one cell)."""
        return self.claim_runs(owner, lease_seconds, limit, split=split)

    @abc.abstractmethod
    def heartbeat(self, claim: ClaimedRun, lease_seconds: float, progress: dict[str, Any] | None = None) -> bool:
        """Extend the lease (and record progress). False if the lease was lost or the run was cancelled: stop it."""

    def heartbeats(self, beats: Sequence[tuple[ClaimedRun, dict[str, Any] | None]], lease_seconds: float) -> list[bool]:
        """``heartbeat`` of each (claim, progress), in order; a store may do them in one transaction (the SQL
        store does: a worker with 30 runs in flight writes once a pass, not 30 times). This default: one by one."""
        return [self.heartbeat(claim, lease_seconds, progress=progress) for claim, progress in beats]

    @abc.abstractmethod
    def save_checkpoint(self, claim: ClaimedRun, data: bytes) -> None:
        """Store the run's resumable state; raises StaleLease if the lease is not held."""

    @abc.abstractmethod
    def complete_run(
        self, claim: ClaimedRun, result: RunResult, wall_seconds: float, *, formats: Mapping[str, str] | None = None
    ) -> None:
        """Write the result (metrics, histories, records, artifacts) and mark succeeded, in one transaction.

        ``formats``: artifact name -> format tag (default ``default_artifact_format``). Calling it
        again with the same claim after it succeeded is a no-op (one result row per run, ever);
        any other claim not holding the lease raises StaleLease."""

    @abc.abstractmethod
    def fail_run(self, claim: ClaimedRun, error: str, *, retry_delay: float = 0.0) -> str:
        """Record a failed attempt: requeue (after retry_delay) below the attempt cap, else failed.

        Returns the new status (queued or failed); raises StaleLease if the lease is not held."""

    @abc.abstractmethod
    def requeue_expired(self) -> int:
        """Return runs whose lease expired (a dead worker) to the queue; counts as a used attempt
        (at the cap the run fails). Returns how many runs it moved."""

    @abc.abstractmethod
    def cancelled_run_ids(self, run_ids: list[str]) -> set[str]:
        """Which of these runs belong to cancelled experiments (the worker cancels their tasks)."""

    def release_run(self, claim: ClaimedRun) -> str:
        """Hand a run back to the queue at once without using up an attempt (a worker stopping).

        ``attempt`` stays (it is the fencing token); the run gets one more allowed attempt
        instead. Raises StaleLease. This default uses an attempt, like ``fail_run``."""
        return self.fail_run(claim, "released by the worker", retry_delay=0.0)

    def import_experiment(self, prepared: Any) -> tuple[ExperimentInfo, bool]:
        """Store a report's experiment (``services.api.importing.Prepared``: its spec, runs and results) as a
        succeeded experiment; returns (info, created), (the one already imported, False) for the same numbers.
        This default: the store cannot import (NotImplementedError)."""
        raise NotImplementedError(f"the store {type(self).__name__} cannot import experiments")

    def close(self) -> None:  # noqa: B027 (a store without connections keeps this default)
        """Release connections (the store is unusable afterwards)."""
