"""Alembic environment: the store's metadata, batch mode (SQLite), one transaction around all migrations.

``services.store.migrate.upgrade`` passes its own connection (already inside
``BEGIN IMMEDIATE``) in ``config.attributes["connection"]``; the ``alembic``
command gets the same kind of connection from ``migration_connection``.
"""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context
from alembic.autogenerate.api import AutogenContext
from sqlalchemy import Connection

from services.store.dbmodels import Base, UTCDateTime

config = context.config
target_metadata = Base.metadata

if config.config_file_name is not None:  # the `alembic` command; the service configures its own logging
    fileConfig(config.config_file_name, disable_existing_loggers=False)


def _url() -> str:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option("sqlalchemy.url")
    if url:
        return url
    from services.settings import get_settings

    return get_settings().db_url


def _render_item(type_: str, obj: object, autogen_context: AutogenContext) -> str | bool:
    """Autogenerate writes the stored type, so that revisions never import the models."""
    if type_ == "type" and isinstance(obj, UTCDateTime):
        return "sa.DateTime()"
    return False


def _configure(**kwargs: object) -> None:
    context.configure(
        target_metadata=target_metadata,
        render_item=_render_item,
        render_as_batch=True,  # SQLite alters tables by move-and-copy
        compare_type=True,
        transactional_ddl=True,  # SQLite's DDL is transactional once we, not sqlite3, emit BEGIN
        **kwargs,
    )


def _run(connection: Connection) -> None:
    _configure(connection=connection)
    with context.begin_transaction():  # a no-op inside the caller's transaction
        context.run_migrations()


def run_offline() -> None:
    _configure(url=_url(), literal_binds=True, dialect_opts={"paramstyle": "named"})
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    from services.store.migrate import migration_connection

    with migration_connection(_url()) as connection:
        _run(connection)


if context.is_offline_mode():
    run_offline()
else:
    run_online()
