"""The experiment list's keyset cursor: the position of a page's last experiment in the list's order
(``services.store.abstract_store.list_position``: the sort key's value, created_at, id) and the sort and order it
belongs to, as URL-safe base64 of a short JSON array. The next page is every experiment strictly after that
position, so a client walking the list while others submit or finish experiments sees no experiment twice and
misses none that was there when it started (a new experiment comes before the position in the default newest-
first order; only an experiment whose own sort key changes meanwhile, e.g. renamed under ``sort=name``, can
move across it)."""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from datetime import datetime, timezone
from typing import Any

from services.store.abstract_store import SORT_KEYS

MAX_CURSOR_LENGTH = 2000
"""A name of 200 characters of 4 UTF-8 bytes each fits (base64 of about 900 bytes)."""

_ID = re.compile(r"[0-9a-f]{12}")
_METRIC_SORT = re.compile(r"metrics\.[A-Za-z0-9_.\-]{1,100}")


def encode_cursor(sort: str, order: str, position: tuple[Any, datetime, str]) -> str:
    key, created_at, experiment_id = position
    values = [sort, order, None if sort == "created" else key, created_at.isoformat(), experiment_id]
    raw = json.dumps(values, ensure_ascii=False, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _utf8(value: Any) -> bool:
    """A string SQLite can bind (a lone surrogate, which JSON's escapes can carry, cannot)."""
    if not isinstance(value, str):
        return False
    value.encode()  # UnicodeEncodeError (a ValueError) for a lone surrogate
    return True


def _metric_key(value: Any) -> bool:
    """A metric sort's key: the experiment's value, or null where it has none."""
    return value is None or (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value))


class BadCursor(ValueError):
    """The message says what is wrong without repeating the cursor."""


def decode_cursor(cursor: str, sort: str, order: str) -> tuple[Any, datetime, str]:
    """The position ``encode_cursor`` made; BadCursor for anything else, or for a cursor of another sort or order."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        values = json.loads(raw.decode())
        given_sort, given_order, key, created, experiment_id = values
        created_at = datetime.fromisoformat(created)
        by_metric = isinstance(given_sort, str) and _METRIC_SORT.fullmatch(given_sort) is not None
        valid = (
            (given_sort in SORT_KEYS or by_metric)
            and given_order in ("asc", "desc")
            and created_at.tzinfo is not None
            and isinstance(experiment_id, str)
            and _ID.fullmatch(experiment_id) is not None
            and (key is None if given_sort == "created" else _metric_key(key) if by_metric else _utf8(key))
        )
        created_at = created_at.astimezone(timezone.utc)  # the store's time (year 9999 -05:00: OverflowError)
    except (binascii.Error, UnicodeDecodeError, ValueError, TypeError, OverflowError, RecursionError):
        # RecursionError: a cursor of nothing but "[" nests deeper than json's limit
        valid = False
    if not valid or not re.fullmatch(r"[A-Za-z0-9_-]+", cursor):
        raise BadCursor("not a cursor of this list: pass the next_cursor of a previous page as it is")
    if (given_sort, given_order) != (sort, order):
        raise BadCursor(
            f"this cursor is a page of sort={given_sort}&order={given_order}; the next page needs "
            "the same sort and order"
        )
    return (created_at if sort == "created" else key), created_at, experiment_id
