"""Why a request body that FastAPI could not decode is refused, naming the field or the limit.

FastAPI answers a bare 400 for a body ``json.loads`` raises on with something other than a syntax error:
bytes that are not UTF-8, an integer of more digits than Python converts (4,300: ``sys.int_info``), and
nesting deeper than its recursion limit. services/api/app.py turns that into a 422 with this module's
message: the path of a too-long integer (``set.sim.dt``), the nesting limit, or the encoding.
"""

from __future__ import annotations

import json
import re
import sys
from typing import Any

MAX_INT_DIGITS = sys.get_int_max_str_digits() or 4300
"""Python's limit on the digits of an integer read from text (4,300 by default)."""

MAX_NESTING = 64
"""The deepest nesting of arrays and objects a body may have (a spec needs 4: sweep, axis, value, item); deeper
bodies are refused before they are decoded (services/api/app.py), as Python's decoder cannot read 1,000."""

_TOKENS = re.compile(rb'"(?:[^"\\]|\\.)*"|[\[\]{}]')


class _LongInt:
    def __init__(self, digits: int) -> None:
        self.digits = digits


def _int(text: str) -> Any:
    digits = len(text.lstrip("-"))
    return _LongInt(digits) if digits > MAX_INT_DIGITS else int(text)


def _find_long(node: Any, loc: tuple[Any, ...]) -> tuple[tuple[Any, ...], int] | None:
    if isinstance(node, _LongInt):
        return loc, node.digits
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        found = _find_long(value, (*loc, key))
        if found:
            return found
    return None


def too_deep(body: bytes) -> bool:
    """Whether ``body`` nests arrays and objects deeper than MAX_NESTING (cheap for a body with few brackets)."""
    return body.count(b"[") + body.count(b"{") > MAX_NESTING and nesting(body) > MAX_NESTING


def nesting(body: bytes) -> int:
    """The deepest nesting of arrays and objects in a JSON text (brackets inside strings do not count)."""
    depth = deepest = 0
    for token in _TOKENS.finditer(body):
        mark = token.group()
        if mark in (b"[", b"{"):
            depth += 1
            deepest = max(deepest, depth)
        elif mark in (b"]", b"}"):
            depth -= 1
    return deepest


def body_problem(body: bytes) -> tuple[tuple[Any, ...], str]:
    """(loc inside the body, message) for a body that does not decode."""
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        return (), f"the body is not UTF-8 (byte {exc.start}); send JSON encoded as UTF-8"
    if too_deep(body):
        return (), (
            f"the body nests arrays and objects {nesting(body)} levels deep; the limit is {MAX_NESTING} "
            "(an experiment spec needs 4)"
        )
    try:
        found = _find_long(json.loads(text, parse_int=_int), ())
    except (ValueError, RecursionError):
        found = None
    if found:
        loc, digits = found
        return loc, (
            f"an integer of {digits} digits; the limit is {MAX_INT_DIGITS} digits (no field of a spec "
            "takes a number that large)"
        )
    return (), "the body is not valid JSON"
