"""Whether anything was committed to the SQLite file since a moment: ``PRAGMA data_version``.

SQLite's ``data_version`` of a connection changes whenever *another* connection (of this process or of
another one: the queue worker's thread, ``motionlearn worker``) commits to the database, and only then.
``CommitStamp`` keeps a connection of its own that never writes, so two equal readings mean that no
transaction committed in between. The store stamps each ``ExperimentInfo`` it caches with the reading
taken before the snapshot it was read from; an equal reading later proves it is still current, without a
query of the experiment, a session or a thread hop (a status poll's cached path, ``unchanged_experiment``).
On that path the API's event loop is the only reader: it reads once per request and hands its reading to
``get_experiment`` in the thread pool (services/api/experiment_reads.py), so the loop never waits for a thread
to let go of the connection's lock.

A reading never waits: the connection has no busy timeout, and any SQLite error (a lock held during a
WAL recovery, a file gone) reads as None, which proves nothing (the caller takes the full path).
"""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path


class CommitStamp:
    """``CommitStamp(path)``: ``read()`` is the file's data_version as this connection sees it, or None."""

    def __init__(self, path: Path | None) -> None:
        self._lock = threading.Lock()
        self._connection: sqlite3.Connection | None = None
        if path is not None:  # an in-memory database has no second connection: never stamped
            try:
                self._connection = sqlite3.connect(str(path), timeout=0, isolation_level=None, check_same_thread=False)
            except sqlite3.Error:
                self._connection = None

    def read(self) -> int | None:
        with self._lock:
            if self._connection is None:
                return None
            try:
                row = self._connection.execute("PRAGMA data_version").fetchone()
            except sqlite3.Error:
                return None
        return int(row[0]) if row is not None else None

    def close(self) -> None:
        with self._lock:
            connection, self._connection = self._connection, None
        if connection is not None:
            connection.close()
