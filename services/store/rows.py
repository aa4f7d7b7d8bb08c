"""Small helpers shared by the SQL store and its query and claim modules (``sqlalchemy_store``,
``claim_mixed``): the clock, a stored spec read back without validation, and the bulk-update option."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any

from motionlearn.core.spec import ExperimentSpec

NO_SYNC = {"synchronize_session": False}  # bulk UPDATEs; sessions are short and hold no objects to refresh


def now() -> datetime:
    """The store's clock: timezone-aware UTC."""
    return datetime.now(timezone.utc)


def stored_spec(data: dict[str, Any]) -> ExperimentSpec:
    """A spec as stored (validated when it was submitted): constructed, not validated again."""
    return ExperimentSpec.model_construct(**data)
