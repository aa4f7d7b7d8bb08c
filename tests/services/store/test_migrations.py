"""Alembic migrations on real SQLite files: the migrated schema is the models', revisions are checked."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext

from services.store import migrate
from services.store.db import make_engine
from services.store.dbmodels import Base
from services.store.sqlalchemy_store import SqlAlchemyStore

REPO = Path(__file__).resolve().parents[3]


def _url(path: Path) -> str:
    return f"sqlite:///{path}"


def _tables(path: Path) -> set[str]:
    with sqlite3.connect(path) as raw:
        return {name for (name,) in raw.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


def test_upgrade_creates_exactly_the_models_schema(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # scripts are found through the package, not the working directory
    path = tmp_path / "new" / "folder" / "db.sqlite"
    url = _url(path)
    assert migrate.current_revision(url) is None and not path.exists()
    head = migrate.upgrade(url)
    assert head == migrate.head_revision() == migrate.current_revision(url) == migrate.check_schema(url)
    assert migrate.upgrade(url) == head  # idempotent
    assert _tables(path) == {"alembic_version", "experiments", "runs", "run_results", "artifacts"}
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            context = MigrationContext.configure(conn, opts={"compare_type": True})
            assert compare_metadata(context, Base.metadata) == []
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    finally:
        engine.dispose()


def test_scripts_ship_with_the_package():
    names = {p.name for p in migrate.MIGRATIONS_DIR.iterdir()}
    assert {"__init__.py", "env.py", "script.py.mako", "alembic.ini", "versions"} <= names
    assert any(p.name.startswith(migrate.head_revision()) for p in (migrate.MIGRATIONS_DIR / "versions").glob("*.py"))


def test_empty_or_missing_database_is_older(tmp_path):
    url = _url(tmp_path / "missing.sqlite")
    with pytest.raises(migrate.SchemaMismatch) as err:
        migrate.check_schema(url)
    head = migrate.head_revision()
    assert str(err.value) == f"database is at revision <none>, code expects {head}: run `motionlearn db upgrade`"
    assert not (tmp_path / "missing.sqlite").exists()  # checking never creates the file
    with pytest.raises(migrate.SchemaMismatch, match="run `motionlearn db upgrade`"):
        SqlAlchemyStore(url)
    assert SqlAlchemyStore(url, check=False).close() is None


def test_downgraded_database_is_refused_by_the_store(tmp_path):
    url = _url(tmp_path / "db.sqlite")
    migrate.upgrade(url)
    with migrate.migration_connection(url) as conn:
        cfg = migrate.alembic_config(url)
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, "base")
    assert migrate.current_revision(url) is None
    with pytest.raises(migrate.SchemaMismatch, match="at revision <none>, code expects"):
        SqlAlchemyStore(url)
    migrate.upgrade(url)
    SqlAlchemyStore(url).close()


def test_newer_database_is_refused(tmp_path):
    path = tmp_path / "db.sqlite"
    url = _url(path)
    migrate.upgrade(url)
    with sqlite3.connect(path) as raw:
        raw.execute("UPDATE alembic_version SET version_num = 'f00dfeed9999'")
    head = migrate.head_revision()
    for call in (migrate.check_schema, migrate.upgrade, SqlAlchemyStore):
        with pytest.raises(migrate.SchemaMismatch) as err:
            call(url)
        assert f"database is at revision f00dfeed9999, code expects {head}" in str(err.value)
        assert "newer motionlearn" in str(err.value)
    assert migrate.current_revision(url) == "f00dfeed9999"  # untouched


def test_a_failed_upgrade_leaves_the_file_as_it_was(tmp_path):
    path = tmp_path / "db.sqlite"
    with sqlite3.connect(path) as raw:
        raw.execute("CREATE TABLE runs (x INTEGER)")  # the migration's CREATE TABLE runs will fail
    with pytest.raises(Exception, match="already exists"):
        migrate.upgrade(_url(path))
    assert _tables(path) == {"runs"}  # experiments, alembic_version: rolled back with it
    assert migrate.current_revision(_url(path)) is None


def test_alembic_command_line_from_another_folder(tmp_path):
    url = _url(tmp_path / "cli.sqlite")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    ini = str(migrate.MIGRATIONS_DIR / "alembic.ini")
    run = [sys.executable, "-m", "alembic", "-c", ini, "-x", f"url={url}"]
    done = subprocess.run([*run, "upgrade", "head"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert migrate.check_schema(url) == migrate.head_revision()


def test_backup_requires_an_existing_database(tmp_path):
    with pytest.raises(FileNotFoundError):
        migrate.backup(_url(tmp_path / "none.sqlite"), tmp_path / "copy.sqlite")
