"""The forms of the service's ids, and the one parser of what a user types or pastes for one.

The store makes experiment ids with ``secrets.token_hex(6)`` (12 lower-case hexadecimal digits) and run ids as
``{experiment}-c{cell}-r{run}``; the API's path parameters carry these patterns (services/api/deps.py imports
them from here). ``experiment_id`` / ``run_id`` turn what a user gives the CLI into such an id before any
request: the id itself, the id in upper case, or a pasted dashboard or API URL naming it
(``http://127.0.0.1:8000/#/experiments/ID``, ``…/ui#/experiments/ID``, ``…/experiments/ID/results``,
``…/runs/RUN_ID/weights``, ``…/#/runs/RUN_ID/arm``). Anything else is a ``BadId`` whose message shows a short,
escaped prefix of what was given. Nothing here imports more than the standard library (``motionlearn --help``
stays fast).
"""

from __future__ import annotations

import re
from urllib.parse import urlsplit

from motionlearn.core.text import printable

EXPERIMENT_ID_PATTERN = r"^[0-9a-f]{12}$"
RUN_ID_PATTERN = r"^[0-9a-f]{12}-c[0-9]{1,9}-r[0-9]{1,9}$"

_EXPERIMENT = r"[0-9a-f]{12}"
_RUN = r"[0-9a-f]{12}-c[0-9]{1,9}-r[0-9]{1,9}"
_EXPERIMENT_IN_URL = re.compile(rf"/experiments/({_EXPERIMENT})(?:/(?:runs|results|results\.csv|cancel))?/?$")
_RUN_IN_URL = re.compile(rf"/runs/({_RUN})(?:/(?:weights|trajectory|arm|artifacts/[a-z0-9._-]{{1,200}}))?/?$")
SHOWN = 40
"""At most this many characters of a refused value are repeated in its message (escaped)."""

EXPERIMENT_FORM = "12 hexadecimal digits, e.g. b25ff362ae1b"
RUN_FORM = "<experiment id>-c<cell>-r<run>, e.g. b25ff362ae1b-c0-r3"


class BadId(ValueError):
    """What was given is not an id of the expected kind (the message says the form, and a prefix of the value)."""


def shown(value: str) -> str:
    """A short, escaped quotation of a refused value: no control character, at most SHOWN characters."""
    cut = value if len(value) <= SHOWN else value[:SHOWN] + "…"
    return "'" + printable(cut).replace("'", "\\'") + "'"


def _parse(value: str, bare: str, in_url: re.Pattern[str]) -> str | None:
    text = value.strip().lower()  # pasted ids keep a newline or a space; upper case is the same id
    if re.fullmatch(bare, text):
        return text
    if not re.match(r"^https?://", text) or re.search(r"[\x00-\x20\x7f-\x9f]", text):
        return None
    parts = urlsplit(text)
    # …/experiments/ID (under a path prefix too), or the dashboard's #/experiments/ID (its own ?query dropped)
    for where in (parts.path, parts.fragment.partition("?")[0]):
        found = in_url.search(where)
        if found is not None:
            return found.group(1)
    return None


def experiment_id(value: str) -> str:
    """The experiment id ``value`` names (lower case), else BadId."""
    found = _parse(value, _EXPERIMENT, _EXPERIMENT_IN_URL)
    if found is None:
        raise BadId(f"{shown(value)}: not an experiment id ({EXPERIMENT_FORM}) nor a dashboard / API URL of one")
    return found


def run_id(value: str) -> str:
    """The run id ``value`` names (lower case), else BadId."""
    found = _parse(value, _RUN, _RUN_IN_URL)
    if found is None:
        raise BadId(f"{shown(value)}: not a run id ({RUN_FORM}) nor a dashboard / API URL of one")
    return found
