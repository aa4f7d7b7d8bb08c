"""services.store.open_store: one factory for every part of the service, a store class by URL scheme."""

from __future__ import annotations

import pytest

from services.store import UnknownStore, migrate, open_store, register_store, scheme_of
from services.store.abstract_store import AbstractStore
from services.store.sqlalchemy_store import SqlAlchemyStore


def test_scheme_of_a_store_url():
    assert scheme_of("sqlite:///data/motionlearn.sqlite") == "sqlite"
    assert scheme_of("sqlite+pysqlite:////abs/file.sqlite") == "sqlite"
    for bad in ("data/motionlearn.sqlite", "://x", ""):
        with pytest.raises(UnknownStore, match="not a store URL"):
            scheme_of(bad)


def test_sqlite_urls_open_the_sql_store_migrated_or_checked(tmp_path):
    url = f"sqlite:///{tmp_path / 'db' / 'store.sqlite'}"
    with pytest.raises(migrate.SchemaMismatch, match="motionlearn db upgrade"):
        open_store(url)  # a missing (or old) file is not migrated behind one's back
    store = open_store(url, upgrade=True)  # serve: migrate first
    try:
        assert isinstance(store, SqlAlchemyStore) and migrate.current_revision(url) == migrate.head_revision()
    finally:
        store.close()
    again = open_store(url, poll_seconds=0.01)  # the API and the worker: the schema is current now
    try:
        assert again.poll_seconds == 0.01 and again.list_experiments()[1] == 0
    finally:
        again.close()


def test_an_unknown_scheme_names_the_known_ones_and_a_backend_registers_by_scheme(tmp_path):
    with pytest.raises(UnknownStore, match=r"no store for the scheme 'postgresql'.*known: .*sqlite"):
        open_store("postgresql://host/db")
    opened = []

    def memory(url: str, *, upgrade: bool, **options) -> AbstractStore:
        opened.append((url, upgrade, options))
        return SqlAlchemyStore(f"sqlite:///{tmp_path / 'm.sqlite'}", check=False)

    register_store("memory-test", memory)
    migrate.upgrade(f"sqlite:///{tmp_path / 'm.sqlite'}")
    store = open_store("memory-test://x", upgrade=True, poll_seconds=0.5)
    store.close()
    assert opened == [("memory-test://x", True, {"poll_seconds": 0.5})]
