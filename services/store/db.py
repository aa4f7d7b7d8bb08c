"""Connecting to the SQLite file: pragmas, and who takes the write lock when.

SQLAlchemy's documented pysqlite recipe: the ``sqlite3`` driver's own
transaction handling is switched off (``isolation_level = None``) and the
``begin`` event emits BEGIN itself. Read sessions emit a deferred ``BEGIN`` (a
consistent WAL snapshot, never blocking or blocked by writers); write sessions
emit ``BEGIN IMMEDIATE``, which takes the database's single write lock up front
and waits for it under ``busy_timeout``. Taking the lock late instead (a deferred
transaction upgrading to a writer) fails at once with "database is locked" when
another connection committed since the snapshot, whatever the timeout; taking it
first makes every read-modify-write (claim, fenced updates) atomic across threads
and processes.

One ``Database`` per process (it owns a connection pool); a session per call.
Do not carry one across ``fork``: create it in the process that uses it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, OperationalError
from sqlalchemy.orm import Session

from services.store.abstract_store import StoreUnavailable


def transient(exc: BaseException) -> bool:
    """A database error worth retrying (locked, disk I/O, connection lost), not a bad statement or result."""
    return isinstance(exc, OperationalError) or (isinstance(exc, DBAPIError) and exc.connection_invalidated)


BUSY_TIMEOUT_SECONDS = 30.0
_BEGIN_OPTION = "motionlearn_begin"


def _json_default(value: Any) -> Any:
    """numpy scalars and arrays in results and progress become plain JSON."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _dumps(value: Any) -> str:
    return json.dumps(value, default=_json_default)


def sqlite_path(db_url: str) -> Path | None:
    """The file behind a ``sqlite:///`` URL, or None for an in-memory database."""
    url = make_url(db_url)
    if not url.get_backend_name() == "sqlite":
        raise ValueError(f"{db_url!r}: the store supports SQLite URLs only (sqlite:///path/to/file.sqlite)")
    database = url.database
    if not database or database == ":memory:" or database.startswith("file::memory:"):
        return None
    return Path(database)


def make_engine(db_url: str, *, foreign_keys: bool = True, busy_timeout: float = BUSY_TIMEOUT_SECONDS) -> Engine:
    """An engine on a SQLite file: WAL, ``busy_timeout``, ``foreign_keys``, ``synchronous=NORMAL``.

    ``foreign_keys=False`` is for migrations only (batch mode rebuilds tables that others reference).
    """
    sqlite_path(db_url)  # rejects other databases
    engine = create_engine(
        db_url,
        connect_args={"timeout": busy_timeout},
        json_serializer=_dumps,
        pool_size=8,
        max_overflow=32,  # threads beyond this wait for a connection (pool_timeout), they do not fail
    )

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # we emit BEGIN ourselves (below)
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {int(busy_timeout * 1000)}")  # first: the next ones may wait
            cursor.execute("PRAGMA journal_mode = WAL")  # persistent in the file; a no-op once set
            cursor.execute("PRAGMA synchronous = NORMAL")  # durable at checkpoints; never corrupt in WAL
            cursor.execute(f"PRAGMA foreign_keys = {'ON' if foreign_keys else 'OFF'}")
        finally:
            cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Any) -> None:
        mode = connection.get_execution_options().get(_BEGIN_OPTION, "DEFERRED")
        connection.exec_driver_sql(f"BEGIN {mode}")

    return engine


def writer(engine: Engine) -> Engine:
    """The same engine (pool, events) whose transactions begin with ``BEGIN IMMEDIATE``."""
    return engine.execution_options(**{_BEGIN_OPTION: "IMMEDIATE"})


class Database:
    """One engine on one SQLite file, and its two kinds of sessions."""

    def __init__(self, db_url: str, *, busy_timeout: float = BUSY_TIMEOUT_SECONDS) -> None:
        self.url = db_url
        self.engine = make_engine(db_url, busy_timeout=busy_timeout)
        self._writer = writer(self.engine)

    @contextmanager
    def write_session(self) -> Iterator[Session]:
        """A transaction holding the write lock from its first statement; commits on success. A transient
        database error (``transient``) leaves as ``StoreUnavailable``, the transaction rolled back."""
        try:
            with Session(self._writer, expire_on_commit=False, autoflush=True) as session, session.begin():
                yield session
        except DBAPIError as exc:
            if transient(exc):
                raise StoreUnavailable(f"the database is unavailable for now: {exc.orig or exc}") from exc
            raise

    @contextmanager
    def read_session(self) -> Iterator[Session]:
        """A read-only snapshot; rolled back at the end, so it can never write."""
        try:
            with Session(self.engine, expire_on_commit=False, autoflush=False) as session:
                try:
                    yield session
                finally:
                    session.rollback()
        except DBAPIError as exc:
            if transient(exc):
                raise StoreUnavailable(f"the database is unavailable for now: {exc.orig or exc}") from exc
            raise

    def dispose(self) -> None:
        self.engine.dispose()
