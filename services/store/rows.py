"""Small helpers shared by the SQL store and its query and claim modules (``sqlalchemy_store``,
``claim_mixed``): the clock, a stored spec read back without validation, and the bulk-update option."""

from __future__ import annotations

from datetime import datetime, timezone
from collections.abc import Iterable
from typing import Any

from motionlearn.core.spec import ExperimentSpec

NO_SYNC = {"synchronize_session": False}  # bulk UPDATEs; sessions are short and hold no objects to refresh


def now() -> datetime:
    """The store's clock: timezone-aware UTC."""
    return datetime.now(timezone.utc)


def stored_spec(data: dict[str, Any]) -> ExperimentSpec:
    """A spec as stored (validated when it was submitted): constructed, not validated again."""
    return ExperimentSpec.model_construct(**data)


IN_CHUNK = 500
"""Ids per ``IN (...)`` list (SQLite's bound-parameter limit is far above; a long list is cut into these)."""


def chunks(items: list[str], size: int) -> Iterable[list[str]]:
    """``items`` in consecutive lists of at most ``size``."""
    for start in range(0, len(items), size):
        yield items[start : start + size]
