"""Schema versions: upgrade a database file, check it at start-up, read its revision, back it up.

The Alembic scripts live in the ``migrations`` package and are found through it
(not the working directory), so all of this works from any folder. ``upgrade``
runs every migration in one ``BEGIN IMMEDIATE`` transaction with foreign keys
off (batch mode rebuilds referenced tables) and checks them before committing:
a failed migration leaves the file as it was.

``python -m services.store.migrate upgrade|current|check|backup PATH [--url URL]``
does the same from a shell (``motionlearn db upgrade`` is the CLI's name for it).
"""

from __future__ import annotations

import argparse
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine

import migrations
from services.settings import get_settings
from services.store.db import make_engine, sqlite_path, writer

MIGRATIONS_DIR = Path(migrations.__file__).resolve().parent
UPGRADE_HINT = "run `motionlearn db upgrade`"


class SchemaMismatch(RuntimeError):
    """The database's schema revision is not the one this code was written for."""

    def __init__(self, current: str | None, head: str, hint: str) -> None:
        self.current, self.head = current, head
        super().__init__(f"database is at revision {current or '<none>'}, code expects {head}: {hint}")


def alembic_config(db_url: str) -> Config:
    """A Config with absolute script location (alembic.ini is only for the ``alembic`` command)."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("path_separator", "os")
    cfg.set_main_option("sqlalchemy.url", db_url.replace("%", "%%"))
    return cfg


def head_revision() -> str:
    head = ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()
    assert head is not None, "migrations/versions holds no revision"
    return head


def _known_revisions() -> set[str]:
    return {script.revision for script in ScriptDirectory.from_config(alembic_config("sqlite://")).walk_revisions()}


def _revision_of(connection: Connection) -> str | None:
    return MigrationContext.configure(connection).get_current_revision()


def _mismatch(current: str | None, head: str) -> SchemaMismatch | None:
    if current == head:
        return None
    if current is not None and current not in _known_revisions():
        return SchemaMismatch(current, head, "the database was migrated by a newer motionlearn; upgrade the code")
    return SchemaMismatch(current, head, UPGRADE_HINT)


@contextmanager
def migration_connection(db_url: str) -> Iterator[Connection]:
    """A connection in one write transaction, foreign keys off, checked before commit (also used by env.py)."""
    path = sqlite_path(db_url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
    engine = make_engine(db_url, foreign_keys=False)
    try:
        with writer(engine).connect() as connection, connection.begin():
            yield connection
            problems = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
            if problems:
                raise RuntimeError(f"migration left foreign keys broken (table, rowid, parent, fk): {problems[:10]}")
    finally:
        engine.dispose()


def upgrade(db_url: str) -> str:
    """Create the file (and its folder) if needed and migrate it to the code's head; returns the head.

    Refuses a database at a revision the code does not know (migrated by a newer version)."""
    head = head_revision()
    with migration_connection(db_url) as connection:
        current = _revision_of(connection)
        if current is not None and current not in _known_revisions():
            raise SchemaMismatch(
                current,
                head,
                "the database was migrated by a newer motionlearn; refusing to touch it (upgrade the code)",
            )
        cfg = alembic_config(db_url)
        cfg.attributes["connection"] = connection
        command.upgrade(cfg, "head")
    return head


def current_revision(db: str | Engine) -> str | None:
    """The database's revision, or None for an empty (never migrated) one."""
    if isinstance(db, Engine):
        with db.connect() as connection:
            return _revision_of(connection)
    path = sqlite_path(db)
    if path is not None and not path.exists():
        return None
    engine = make_engine(db)
    try:
        return current_revision(engine)
    finally:
        engine.dispose()


def check_schema(db: str | Engine) -> str:
    """Raise SchemaMismatch unless the database is at the code's head; returns the revision."""
    head = head_revision()
    problem = _mismatch(current_revision(db), head)
    if problem is not None:
        raise problem
    return head


def backup(db_url: str, path: str | Path) -> Path:
    """A consistent copy of the live database (SQLite online backup API; writers go on meanwhile)."""
    source_path = sqlite_path(db_url)
    if source_path is None or not source_path.exists():
        raise FileNotFoundError(f"no database file at {db_url}")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    source = sqlite3.connect(source_path, timeout=30.0)
    try:
        destination = sqlite3.connect(target)
        try:
            # One step: SQLite restarts a stepwise copy whenever another connection writes, so on a busy
            # database steps of 1024 pages took 10-30 s for 40 MB; a single step took 0.37 s.
            source.backup(destination, pages=-1)
        finally:
            destination.close()
    finally:
        source.close()
    return target


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m services.store.migrate", description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=["upgrade", "current", "check", "backup"])
    parser.add_argument("path", nargs="?", help="backup: the copy to write")
    parser.add_argument("--url", help="database URL (default: MOTIONLEARN_DATABASE_URL / data_dir)")
    args = parser.parse_args(argv)
    url = args.url or get_settings().db_url
    try:
        if args.action == "upgrade":
            print(f"database at revision {upgrade(url)}")
        elif args.action == "current":
            print(current_revision(url) or "<none>")
        elif args.action == "check":
            print(f"database at revision {check_schema(url)} (up to date)")
        else:
            if not args.path:
                parser.error("backup needs the PATH of the copy")
            print(backup(url, args.path))
    except (SchemaMismatch, FileNotFoundError) as exc:
        parser.exit(1, f"error: {exc}\n")


if __name__ == "__main__":
    main()
