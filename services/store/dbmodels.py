"""The tables: experiments, their runs (the queue), one result row per run, and the runs' artifacts.

The schema is owned by Alembic (``migrations/versions``); these models must match
it exactly (``tests/services/store/test_migrations.py`` compares them with ``compare_metadata``).
Times are stored as naive UTC and handed out timezone-aware (``UTCDateTime``).
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    text,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from services.store.abstract_store import STATUSES

# Named constraints, so that batch (move-and-copy) migrations on SQLite can address them.
NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

_STATUS_CHECK = "status IN (" + ", ".join(f"'{s}'" for s in STATUSES) + ")"


class UTCDateTime(TypeDecorator[datetime]):
    """Aware UTC datetimes in Python, naive UTC in SQLite (so that text order is time order)."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: the store takes timezone-aware datetimes only")
        return value.astimezone(timezone.utc).replace(tzinfo=None)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        return None if value is None else value.replace(tzinfo=timezone.utc)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Experiment(Base):
    __tablename__ = "experiments"
    __table_args__ = (
        CheckConstraint(_STATUS_CHECK, name="status"),
        Index(None, "status", "created_at"),
        Index(None, "created_at"),
        Index(None, "protocol", "created_at"),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200))
    protocol: Mapped[str] = mapped_column(String(100))
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    """``ExperimentSpec.model_dump(mode="json")``."""
    cells: Mapped[int] = mapped_column(Integer)
    idempotency_key: Mapped[str | None] = mapped_column(String(200), unique=True)
    status: Mapped[str] = mapped_column(String(16))
    version: Mapped[int] = mapped_column(Integer)
    """Bumped by every change visible in the experiment's status (ETag, long-poll)."""
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    tags: Mapped[list[str]] = mapped_column(JSON, server_default=text("'[]'"))
    """Short labels, edited after submission (PATCH /experiments/{id}); ``[]`` by default."""
    notes: Mapped[str | None] = mapped_column(Text)


class Run(Base):
    """One (cell, run) of an experiment, and its place in the queue."""

    __tablename__ = "runs"
    __table_args__ = (
        UniqueConstraint("experiment_id", "cell_index", "run_index"),
        CheckConstraint(_STATUS_CHECK, name="status"),
        # The claim: equality on status, then the index order is the claim order (oldest first),
        # with not_before filtered from the index itself, so the first match ends the scan.
        Index("ix_runs_claim", "status", "created_at", "experiment_id", "cell_index", "run_index", "not_before"),
        Index("ix_runs_lease", "status", "lease_expires_at"),
        # Covers the per-experiment status counts (every GET, and every run that finishes).
        Index("ix_runs_experiment_status", "experiment_id", "status"),
    )

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    experiment_id: Mapped[str] = mapped_column(ForeignKey("experiments.id", ondelete="CASCADE"))
    cell_index: Mapped[int] = mapped_column(Integer)
    run_index: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(16))
    attempt: Mapped[int] = mapped_column(Integer)
    """Attempts started so far (a claim increments it); the fencing token together with owner."""
    max_attempts: Mapped[int] = mapped_column(Integer)
    owner: Mapped[str | None] = mapped_column(String(200))
    lease_expires_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    not_before: Mapped[datetime] = mapped_column(UTCDateTime)
    cancel_requested: Mapped[bool] = mapped_column(Boolean)
    progress: Mapped[dict[str, Any]] = mapped_column(JSON)
    error: Mapped[str | None] = mapped_column(Text)
    wall_seconds: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    """When the current (or last) attempt was claimed."""
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    checkpoint_attempt: Mapped[int | None] = mapped_column(Integer)
    # Last column: SQLite reads a row's columns in order, so queue scans never touch the blob's pages.
    checkpoint: Mapped[bytes | None] = mapped_column(LargeBinary, deferred=True)


class RunResultRow(Base):
    """The result of a succeeded run. ``run_id`` is unique: a second result row cannot exist."""

    __tablename__ = "run_results"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), unique=True)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON)
    groups: Mapped[list[Any]] = mapped_column(JSON)
    histories: Mapped[dict[str, Any]] = mapped_column(JSON)
    records: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime)


class Artifact(Base):
    """A binary result of a run, e.g. ``weights`` (format ``torch-state-dict``)."""

    __tablename__ = "artifacts"
    __table_args__ = (UniqueConstraint("run_id", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[str] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(200))
    format: Mapped[str] = mapped_column(String(64))
    sha256: Mapped[str] = mapped_column(String(64))
    size: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime)
    data: Mapped[bytes] = mapped_column(LargeBinary, deferred=True)
