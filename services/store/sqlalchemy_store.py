"""The store on one SQLite file: every AbstractStore method is one transaction.

Writes run in ``write_session()`` (``BEGIN IMMEDIATE``: the file's single write
lock is taken before the first read, so each read-modify-write below, a claim
or a fenced update, is atomic across threads and processes). Reads run in
``read_session()`` (a deferred BEGIN: a consistent WAL snapshot that neither
blocks nor waits for writers).

Specs are stored as ``ExperimentSpec.model_dump(mode="json")`` and read back with
``model_construct``: the spec was validated when it was created, its fields are
plain JSON values, and re-validating would import and consult the protocol
registry (``protocol`` must be a registered name), so an experiment of a
protocol renamed or not loaded in this process (the API, a test) would become
unreadable. The store never needs protocol code.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import Counter, OrderedDict, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

from sqlalchemy import and_, bindparam, case, exists, func, insert, literal, or_, select, update
from sqlalchemy.orm import Session

from motionlearn.report.query import Term
from motionlearn.core.results import RunResult
from motionlearn.core.spec import ExperimentSpec
from motionlearn.study.progress import run_fraction as _run_fraction
from services.store.abstract_store import (
    CANCELLED,
    FAILED,
    QUEUED,
    RUNNING,
    SORT_KEYS,
    STAMP_NOW,
    STATUSES,
    SUCCEEDED,
    TERMINAL,
    UNCHANGED,
    AbstractStore,
    CellRuns,
    ExperimentInfo,
    NotFound,
    RunInfo,
    StoredResult,
)
from services.store import query_sql
from services.store.rows import NO_SYNC as _NO_SYNC
from services.store.rows import now as _now
from services.store.rows import IN_CHUNK as _IN_CHUNK
from services.store.rows import chunks as _chunks
from services.store.rows import stored_spec as _spec
from services.store.queue_ops import QueueOps
from services.store.db import BUSY_TIMEOUT_SECONDS, Database, sqlite_path
from services.store.migrate import check_schema
from services.store.stamp import CommitStamp
from services.store.dbmodels import Artifact, Experiment, Run, RunResultRow

log = logging.getLogger(__name__)


def _add_progress(total: dict[str, Any], progress: Mapping[str, Any]) -> None:
    """Sum the numbers of running runs' progress, key by key (flags and texts are not summed)."""
    for key, value in progress.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            total[key] = total.get(key, 0) + value


PROJECT_MIN_SHARE = 0.5
"""A running run's duration is projected (elapsed / its share of work done) once it has done this share:
earlier, a training run's estimate to go has not seen its failures yet (``bench.eta --service``: at 0.1 a
3-DOF run 10 % along projected a few seconds, and the experiment's share jumped to 0.92 with half to go)."""


# The statements of get_experiment's refresh, built once (building them took ~0.5 of its ~2.6 ms, with the GIL
# held: the event loop's wait), the ids bound at each call.
_IDS = bindparam("ids", expanding=True)
_TIMED = case((Run.status == SUCCEEDED, Run.wall_seconds), else_=None)
_VERSION = select(Experiment.version).where(Experiment.id == bindparam("id"))
_EXPERIMENT = select(Experiment).where(Experiment.id == bindparam("id")).execution_options(populate_existing=True)
_RUN_COUNTS = (
    select(
        Run.experiment_id,
        Run.cell_index,
        Run.status,
        func.count(),
        func.sum(_TIMED),
        func.count(_TIMED),
        func.min(Run.started_at),
    )
    .where(Run.experiment_id.in_(_IDS))
    .group_by(Run.experiment_id, Run.cell_index, Run.status)
)
_RUNNING_PROGRESS = select(Run.experiment_id, Run.cell_index, Run.progress, Run.started_at).where(
    Run.experiment_id.in_(_IDS), Run.status == RUNNING
)


@dataclass
class _CellCount:
    """One cell's runs while an experiment's info is read (``CellRuns`` once done)."""

    runs: int = 0
    done: int = 0
    share: float = 0.0  # the running runs' shares of work done, summed
    seconds: float = 0.0  # the succeeded runs' wall_seconds, summed
    timed: int = 0
    projected: float = 0.0  # the running runs' projected durations, summed
    projecting: int = 0


def _run_info(run: Run) -> RunInfo:
    return RunInfo(
        id=run.id,
        experiment_id=run.experiment_id,
        cell_index=run.cell_index,
        run_index=run.run_index,
        status=run.status,
        attempt=run.attempt,
        max_attempts=run.max_attempts,
        owner=run.owner,
        lease_expires_at=run.lease_expires_at,
        started_at=run.started_at,
        finished_at=run.finished_at,
        progress=dict(run.progress or {}),
        error=run.error,
        wall_seconds=run.wall_seconds,
        cancel_requested=run.cancel_requested,
        not_before=run.not_before if run.status == QUEUED else None,
    )


class SqlAlchemyStore(QueueOps, AbstractStore):
    """``SqlAlchemyStore("sqlite:///data/motionlearn.sqlite")``; checks the schema revision unless check=False."""

    INFO_CACHE_SIZE = 256  # experiments whose last ExperimentInfo is kept for get_experiment

    def __init__(
        self, db_url: str, *, check: bool = True, poll_seconds: float = 0.05, busy_timeout: float = BUSY_TIMEOUT_SECONDS
    ) -> None:
        self.db = Database(db_url, busy_timeout=busy_timeout)
        self.poll_seconds = poll_seconds
        # Polling clients GET the same experiment over and over; every visible change bumps its
        # version (_bump), so an info built at version v is valid while the row still says v.
        # Each info with the commit stamp read before its snapshot (stamp.py): unchanged_experiment's proof.
        self._info_cache: OrderedDict[str, tuple[ExperimentInfo, int | None]] = OrderedDict()
        self._stamp = CommitStamp(sqlite_path(db_url))
        self._info_lock = threading.Lock()
        self._watch: _VersionWatch | None = None  # started by the first long-poll
        if check:
            try:
                check_schema(self.db.engine)
            except Exception:
                self.db.dispose()
                raise

    def import_experiment(self, prepared: Any) -> tuple[ExperimentInfo, bool]:
        from services.store.imported import import_experiment  # import cycle: imported.py builds on this class

        return import_experiment(self, prepared)

    def close(self) -> None:
        if self._watch is not None:
            self._watch.close()
        self._stamp.close()
        self.db.dispose()

    # ------------------------------------------------------------ experiments

    def create_experiment(
        self, spec: ExperimentSpec, cells: int, *, idempotency_key: str | None = None, max_attempts: int = 3
    ) -> tuple[ExperimentInfo, bool]:
        if cells < 1:
            raise ValueError(f"an experiment needs at least one cell, got {cells}")
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be at least 1, got {max_attempts}")
        data = spec.model_dump(mode="json")
        now = _now()
        with self.db.write_session() as s:
            if idempotency_key is not None:
                existing = s.scalars(select(Experiment).where(Experiment.idempotency_key == idempotency_key)).first()
                if existing is not None:
                    if existing.spec != data or existing.cells != cells:
                        raise ValueError(
                            f"Idempotency-Key {idempotency_key!r} was already used for experiment {existing.id} "
                            "with a different spec; use a new key for a new experiment"
                        )
                    return self._infos(s, [existing])[0], False
            experiment = Experiment(
                id=secrets.token_hex(6),
                name=spec.name,
                protocol=spec.protocol,
                spec=data,
                cells=cells,
                idempotency_key=idempotency_key,
                status=QUEUED,
                version=1,
                error=None,
                created_at=now,
                updated_at=now,
                finished_at=None,
                tags=[],
                notes=None,
            )
            s.add(experiment)
            s.flush()
            s.execute(
                insert(Run),
                [
                    {
                        "id": f"{experiment.id}-c{cell}-r{run}",
                        "experiment_id": experiment.id,
                        "cell_index": cell,
                        "run_index": run,
                        "status": QUEUED,
                        "attempt": 0,
                        "max_attempts": max_attempts,
                        "not_before": now,
                        "cancel_requested": False,
                        "progress": {},
                        "created_at": now,
                    }
                    for cell in range(cells)
                    for run in range(spec.runs)
                ],
            )
            return self._infos(s, [experiment])[0], True

    def get_experiment(self, experiment_id: str, *, stamp: int | None = STAMP_NOW) -> ExperimentInfo:
        if stamp is STAMP_NOW:
            stamp = self._stamp.read()  # before the snapshot: a commit after it changes the stamp
        with self.db.read_session() as s:  # one snapshot: the version and the info agree
            version = s.scalar(_VERSION, {"id": experiment_id})
            if version is None:
                raise NotFound(f"experiment {experiment_id} not found")
            with self._info_lock:
                cached = self._info_cache.get(experiment_id)
                if cached is not None and cached[0].version == version:
                    self._info_cache[experiment_id] = (cached[0], stamp)
                    self._info_cache.move_to_end(experiment_id)
                    return cached[0]
            info = self._infos(s, [self._experiment(s, experiment_id)])[0]
        with self._info_lock:
            self._info_cache[experiment_id] = (info, stamp)
            self._info_cache.move_to_end(experiment_id)
            while len(self._info_cache) > self.INFO_CACHE_SIZE:
                self._info_cache.popitem(last=False)
        return info

    def commit_stamp(self) -> int | None:
        return self._stamp.read()

    def unchanged_experiment(self, experiment_id: str, stamp: int | None = STAMP_NOW) -> ExperimentInfo | None:
        if stamp is STAMP_NOW:
            stamp = self._stamp.read()
        if stamp is None:
            return None
        with self._info_lock:
            cached = self._info_cache.get(experiment_id)
        return cached[0] if cached is not None and cached[1] == stamp else None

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
        if status is not None and status not in STATUSES:
            raise ValueError(f"unknown status {status!r}; one of {', '.join(STATUSES)}")
        if sort not in SORT_KEYS:
            raise ValueError(f"unknown sort key {sort!r}; one of {', '.join(SORT_KEYS)}")
        where: list[Any] = [] if status is None else [Experiment.status == status]
        if protocol is not None:
            where.append(Experiment.protocol == protocol)
        if tag is not None:
            labels = func.json_each(Experiment.tags).table_valued("value")
            where.append(exists(select(literal(1)).select_from(labels).where(labels.c.value == tag)))
        where.extend(query_sql.where(terms))
        if query:
            pattern = "%" + query.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
            where.append(
                or_(
                    Experiment.name.ilike(pattern, escape="\\"),
                    Experiment.notes.ilike(pattern, escape="\\"),
                    Experiment.id.ilike(pattern, escape="\\"),
                )
            )
        column = {
            "created": Experiment.created_at,
            "name": func.lower(func.coalesce(Experiment.name, "")),
            "protocol": Experiment.protocol,
            "status": Experiment.status,
        }[sort]
        keys = [
            (column, descending),
            *(((Experiment.created_at, True),) if sort != "created" else ()),
            (Experiment.id, True),
        ]  # the order, ties newest first then by id: list_position's values
        order = [key.desc() if down else key.asc() for key, down in keys]
        page_where = list(where)
        if after is not None:  # keyset: strictly after that position in this order
            values = after if sort != "created" else (after[0], after[2])
            page_where.append(
                or_(
                    *(
                        and_(
                            *[key == value for (key, _), value in zip(keys[:i], values)],
                            keys[i][0] < values[i] if keys[i][1] else keys[i][0] > values[i],
                        )
                        for i in range(len(keys))
                    )
                )
            )
        with self.db.read_session() as s:
            total = s.scalar(select(func.count()).select_from(Experiment).where(*where)) or 0
            rows = s.scalars(
                select(Experiment).where(*page_where).order_by(*order).limit(max(0, limit)).offset(max(0, offset))
            ).all()
            return self._infos(s, list(rows)), total

    def update_experiment(
        self,
        experiment_id: str,
        *,
        name: str | None = UNCHANGED,
        tags: list[str] = UNCHANGED,
        notes: str | None = UNCHANGED,
    ) -> ExperimentInfo:
        with self.db.write_session() as s:
            experiment = self._experiment(s, experiment_id)
            wanted = {"name": name, "tags": tags if tags is UNCHANGED else list(tags), "notes": notes}
            changes = {
                key: value
                for key, value in wanted.items()
                if value is not UNCHANGED and getattr(experiment, key) != value
            }
            if changes:
                s.execute(
                    update(Experiment)
                    .where(Experiment.id == experiment_id)
                    .values(**changes, version=Experiment.version + 1, updated_at=_now())
                    .execution_options(**_NO_SYNC)
                )
                s.expire(experiment)
            return self._infos(s, [self._experiment(s, experiment_id)])[0]

    def cancel_experiment(self, experiment_id: str) -> ExperimentInfo:
        now = _now()
        with self.db.write_session() as s:
            experiment = self._experiment(s, experiment_id)
            if experiment.status in TERMINAL:
                return self._infos(s, [experiment])[0]
            of_experiment = Run.experiment_id == experiment_id
            s.execute(
                update(Run)
                .where(of_experiment, Run.status == QUEUED)
                .values(status=CANCELLED, finished_at=now)
                .execution_options(**_NO_SYNC)
            )
            # Running runs end now too: their worker's fenced writes are refused from here on.
            s.execute(
                update(Run)
                .where(of_experiment, Run.status == RUNNING)
                .values(status=CANCELLED, cancel_requested=True, finished_at=now, lease_expires_at=None)
                .execution_options(**_NO_SYNC)
            )
            self._bump(s, experiment_id, now, status=CANCELLED, finished_at=now)
            return self._infos(s, [self._experiment(s, experiment_id)])[0]

    def wait_for_change(self, experiment_id: str, version: int, timeout: float) -> ExperimentInfo:
        with self.db.read_session() as s:
            current = s.scalar(select(Experiment.version).where(Experiment.id == experiment_id))
        if current is None:
            raise NotFound(f"experiment {experiment_id} not found")
        if current == version and timeout > 0:
            if self._watch is None:
                with self._info_lock:
                    if self._watch is None:
                        self._watch = _VersionWatch(self.db, self.poll_seconds)
            if self._watch.wait(experiment_id, version, timeout) is None:
                raise NotFound(f"experiment {experiment_id} not found")
        return self.get_experiment(experiment_id)

    # ------------------------------------------------------------ runs

    def list_runs(
        self,
        experiment_id: str,
        *,
        status: str | None = None,
        cell: int | None = None,
        after: tuple[int, int] | None = None,
        limit: int | None = None,
    ) -> list[RunInfo]:
        with self.db.read_session() as s:
            self._experiment(s, experiment_id)
            query = select(Run).where(Run.experiment_id == experiment_id)
            if status is not None:
                query = query.where(Run.status == str(status))
            if cell is not None:
                query = query.where(Run.cell_index == cell)
            if after is not None:  # keyset pagination on the (cell_index, run_index) order
                query = query.where(
                    or_(Run.cell_index > after[0], and_(Run.cell_index == after[0], Run.run_index > after[1]))
                )
            query = query.order_by(Run.cell_index, Run.run_index)
            if limit is not None:
                query = query.limit(limit)
            return [_run_info(run) for run in s.scalars(query).all()]

    def get_run(self, run_id: str) -> RunInfo:
        with self.db.read_session() as s:
            return _run_info(self._run(s, run_id))

    def get_result(self, run_id: str) -> StoredResult | None:
        with self.db.read_session() as s:
            run = self._run(s, run_id)
            row = s.scalars(select(RunResultRow).where(RunResultRow.run_id == run_id)).first()
            if row is None:
                return None
            artifacts = s.execute(
                select(Artifact.name, Artifact.data, Artifact.sha256, Artifact.format)
                .where(Artifact.run_id == run_id)
                .order_by(Artifact.name)
            ).all()
            return StoredResult(
                run=_run_info(run),
                result=RunResult.from_json(_result_json(row), {a.name: a.data for a in artifacts}),
                artifact_digests={a.name: a.sha256 for a in artifacts},
                artifact_formats={a.name: a.format for a in artifacts},
            )

    def get_artifact(self, run_id: str, name: str) -> tuple[bytes, str, str]:
        with self.db.read_session() as s:
            row = s.execute(
                select(Artifact.data, Artifact.sha256, Artifact.format).where(
                    Artifact.run_id == run_id, Artifact.name == name
                )
            ).first()
            if row is None:
                self._run(s, run_id)
                raise NotFound(f"run {run_id} has no artifact {name!r}")
            return row.data, row.sha256, row.format

    def experiment_results(
        self, experiment_id: str, *, with_artifacts: bool = False
    ) -> dict[tuple[int, int], RunResult]:
        with self.db.read_session() as s:
            self._experiment(s, experiment_id)
            rows = s.execute(
                select(Run.id, Run.cell_index, Run.run_index, RunResultRow)
                .join(RunResultRow, RunResultRow.run_id == Run.id)
                .where(Run.experiment_id == experiment_id, Run.status == SUCCEEDED)
                .order_by(Run.cell_index, Run.run_index)
            ).all()
            blobs: dict[str, dict[str, bytes]] = defaultdict(dict)
            if with_artifacts and rows:
                for run_id, name, data in s.execute(
                    select(Artifact.run_id, Artifact.name, Artifact.data)
                    .join(Run, Run.id == Artifact.run_id)
                    .where(Run.experiment_id == experiment_id)
                ):
                    blobs[run_id][name] = data
            return {
                (row.cell_index, row.run_index): RunResult.from_json(_result_json(row.RunResultRow), blobs.get(row.id))
                for row in rows
            }

    # ------------------------------------------------------------ helpers (inside one session)

    @staticmethod
    def _experiment(s: Session, experiment_id: str) -> Experiment:
        experiment = s.scalars(_EXPERIMENT, {"id": experiment_id}).first()
        if experiment is None:
            raise NotFound(f"experiment {experiment_id} not found")
        return experiment

    @staticmethod
    def _run(s: Session, run_id: str) -> Run:
        run = s.get(Run, run_id)
        if run is None:
            raise NotFound(f"run {run_id} not found")
        return run

    def _infos(self, s: Session, experiments: list[Experiment]) -> list[ExperimentInfo]:
        ids = [e.id for e in experiments]
        counts: dict[str, Counter[str]] = defaultdict(Counter)
        progress: dict[str, dict[str, Any]] = defaultdict(dict)
        fraction: dict[str, float] = defaultdict(float)
        started: dict[str, datetime] = {}
        per_cell: dict[str, dict[int, _CellCount]] = defaultdict(lambda: defaultdict(_CellCount))
        updated = {e.id: e.updated_at for e in experiments}
        for chunk in _chunks(ids, _IN_CHUNK):
            for experiment_id, cell, status, n, seconds, n_timed, first in s.execute(_RUN_COUNTS, {"ids": chunk}):
                counts[experiment_id][status] += n
                if first is not None:  # min() over the column reads back naive (no TypeDecorator on an aggregate)
                    first = (first if isinstance(first, datetime) else datetime.fromisoformat(str(first))).replace(
                        tzinfo=timezone.utc
                    )
                    if experiment_id not in started or first < started[experiment_id]:
                        started[experiment_id] = first
                c = per_cell[experiment_id][cell]
                c.runs += n
                if status in TERMINAL:
                    c.done += n
                if n_timed:
                    c.seconds, c.timed = c.seconds + float(seconds), c.timed + n_timed
            for experiment_id, cell, run_progress, run_started in s.execute(_RUNNING_PROGRESS, {"ids": chunk}):
                _add_progress(progress[experiment_id], run_progress or {})
                share = _run_fraction(run_progress or {})
                fraction[experiment_id] += share
                c = per_cell[experiment_id][cell]
                c.share += share
                if share >= PROJECT_MIN_SHARE and run_started is not None:
                    elapsed = (updated[experiment_id] - run_started).total_seconds()
                    if elapsed > 0:
                        c.projected, c.projecting = c.projected + elapsed / share, c.projecting + 1
        out = []
        for e in experiments:
            c = counts[e.id]
            out.append(
                ExperimentInfo(
                    id=e.id,
                    spec=_spec(e.spec),
                    status=e.status,
                    created_at=e.created_at,
                    updated_at=e.updated_at,
                    finished_at=e.finished_at,
                    runs_total=sum(c.values()),
                    runs_done=c[SUCCEEDED] + c[FAILED] + c[CANCELLED],
                    runs_succeeded=c[SUCCEEDED],
                    runs_failed=c[FAILED],
                    runs_running=c[RUNNING],
                    progress=progress[e.id],
                    version=e.version,
                    idempotency_key=e.idempotency_key,
                    error=e.error,
                    runs_queued=c[QUEUED],
                    runs_cancelled=c[CANCELLED],
                    name=e.name,
                    tags=tuple(e.tags or ()),
                    notes=e.notes,
                    started_at=started.get(e.id),
                    running_fraction=fraction[e.id],
                    cells=tuple(
                        CellRuns(
                            cell=cell,
                            runs=c.runs,
                            done=c.done,
                            running_fraction=c.share,
                            mean_seconds=c.seconds / c.timed if c.timed else None,
                            projected_seconds=c.projected / c.projecting if c.projecting else None,
                        )
                        for cell, c in sorted(per_cell[e.id].items())
                    ),
                )
            )
        return out


class _VersionWatch:
    """Long-polls share one reader: a thread reads the versions of every experiment someone waits
    on, once per ``poll_seconds``, and wakes the waiters of those whose version moved. N waiters
    cost one query per tick instead of N (each used to poll the database on its own)."""

    def __init__(self, db: Database, poll_seconds: float) -> None:
        self._db = db
        self._poll = poll_seconds
        self._lock = threading.Lock()
        self._waiters: Counter[str] = Counter()
        self._changed: dict[str, threading.Condition] = {}
        self._seen: dict[str, int | None] = {}  # the last tick's version (None: the experiment is gone)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="experiment-version-watch", daemon=True)
        self._thread.start()

    def wait(self, experiment_id: str, version: int, timeout: float) -> int | None:
        """Until a tick reads a version other than ``version`` (returned; None: gone) or the timeout."""
        deadline = time.monotonic() + timeout
        with self._lock:
            self._waiters[experiment_id] += 1
            changed = self._changed.setdefault(experiment_id, threading.Condition(self._lock))
            try:
                while True:
                    # Only trust a tick that woke us: an entry read before our caller's own read may be older.
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or not changed.wait(remaining):
                        return version
                    seen = self._seen.get(experiment_id, version)
                    if seen != version:
                        return seen
            finally:
                self._waiters[experiment_id] -= 1
                if not self._waiters[experiment_id]:
                    del self._waiters[experiment_id], self._changed[experiment_id]
                    self._seen.pop(experiment_id, None)

    def _run(self) -> None:
        while not self._stop.wait(self._poll):
            with self._lock:
                ids = list(self._waiters)
            if not ids:
                continue
            try:
                versions: dict[str, int | None] = dict.fromkeys(ids)
                with self._db.read_session() as s:
                    for chunk in _chunks(ids, _IN_CHUNK):
                        rows = s.execute(select(Experiment.id, Experiment.version).where(Experiment.id.in_(chunk)))
                        versions.update((experiment_id, current) for experiment_id, current in rows)
            except Exception:  # a busy or closing database: the next tick tries again
                log.warning("experiment version watch: read failed", exc_info=True)
                continue
            with self._lock:
                for experiment_id, current in versions.items():
                    changed = self._changed.get(experiment_id)
                    if changed is None:
                        continue
                    first = experiment_id not in self._seen
                    if first or self._seen[experiment_id] != current:
                        self._seen[experiment_id] = current
                        changed.notify_all()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _result_json(row: RunResultRow) -> dict[str, Any]:
    return {"metrics": row.metrics, "groups": row.groups, "histories": row.histories, "records": row.records}
