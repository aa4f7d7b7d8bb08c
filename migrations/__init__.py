"""Alembic migrations of the store's SQLite schema (run them with ``services.store.migrate.upgrade``)."""
