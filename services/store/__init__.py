"""The store: where experiments, runs and results live, opened by URL.

``open_store(url)`` picks the store class by the URL's scheme (as MLflow's store
registry does): ``sqlite:///path/file.sqlite`` is the ``SqlAlchemyStore``
(``sqlalchemy_store.py``) on a file migrated by Alembic (``migrate.py``). Every part
of the service opens its store here: ``serve`` (``upgrade=True``: migrate first), the
API and the worker (the schema must already be current), tests and benchmarks.
Another backend registers a factory for its scheme with ``register_store``; it
implements ``abstract_store.AbstractStore``.
"""

from __future__ import annotations

from collections.abc import Callable

from services.store import migrate
from services.store.abstract_store import AbstractStore
from services.store.sqlalchemy_store import SqlAlchemyStore

StoreFactory = Callable[..., AbstractStore]
"""factory(url, *, upgrade: bool, **options) -> an open store."""

_FACTORIES: dict[str, StoreFactory] = {}


class UnknownStore(ValueError):
    """No store is registered for the URL's scheme."""


def register_store(scheme: str, factory: StoreFactory) -> None:
    _FACTORIES[scheme] = factory


def scheme_of(url: str) -> str:
    """``sqlite`` for ``sqlite:///x`` and ``sqlite+pysqlite:///x`` (the driver after ``+`` is the backend's)."""
    head, sep, _ = url.partition("://")
    if not sep or not head:
        raise UnknownStore(f"{url!r} is not a store URL (for example sqlite:///data/motionlearn.sqlite)")
    return head.partition("+")[0].lower()


def open_store(url: str, *, upgrade: bool = False, **options) -> AbstractStore:
    """The store at ``url``; ``upgrade``: migrate its schema first (else it must be current: ``SchemaMismatch``).

    ``options`` go to the backend (the SQL store: ``poll_seconds``).
    """
    scheme = scheme_of(url)
    try:
        factory = _FACTORIES[scheme]
    except KeyError:
        raise UnknownStore(
            f"no store for the scheme {scheme!r} of {url!r}; known: {', '.join(sorted(_FACTORIES))}"
        ) from None
    return factory(url, upgrade=upgrade, **options)


def _sql_store(url: str, *, upgrade: bool, **options) -> SqlAlchemyStore:
    if upgrade:
        migrate.upgrade(url)
    else:
        migrate.check_schema(url)  # SchemaMismatch saying what to do, also for a missing file
    return SqlAlchemyStore(url, check=False, **options)


register_store("sqlite", _sql_store)
