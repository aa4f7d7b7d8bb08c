"""Free text (names) that reaches terminals: what is refused on the way in, and neutralised on the way out.

A name with control characters could rewrite a terminal: ESC / CSI sequences recolour or move the
cursor, OSC sequences set the window title or links, NUL and BEL misbehave, and the bidirectional
overrides (U+202A..U+202E, U+2066..U+2069) reorder what is shown, so that one user's experiment name
spoofs another's output. Refused on input: C0 (U+0000..U+001F), DEL and C1 (U+007F..U+009F), the
bidi embeddings, overrides and isolates, and the line / paragraph separators U+2028 / U+2029.
"""

from __future__ import annotations

import difflib
import re
from typing import Iterable

CONTROL_CLASS = r"\u0000-\u001f\u007f-\u009f\u2028\u2029\u202a-\u202e\u2066-\u2069"
"""The refused characters as the inside of a regular-expression character class (escapes, not the characters)."""

CONTROL_RE = re.compile(f"[{CONTROL_CLASS}]")
NO_CONTROL_PATTERN = f"^[^{CONTROL_CLASS}]*$"
"""A JSON Schema ``pattern`` that free-text fields carry (Python and ECMA regular expressions alike)."""

LINES_CONTROL_CLASS = r"\u0000-\u0008\u000b-\u001f\u007f-\u009f\u2028\u2029\u202a-\u202e\u2066-\u2069"
"""CONTROL_CLASS without tab and newline: what multi-line text (an experiment's notes) refuses."""
LINES_CONTROL_RE = re.compile(f"[{LINES_CONTROL_CLASS}]")
NO_CONTROL_LINES_PATTERN = f"^[^{LINES_CONTROL_CLASS}]*$"


def control_error(value: str, *, lines: bool = False) -> str | None:
    """None for acceptable text; else a message naming the first refused character and where it is
    (with ``lines``, tabs and newlines are accepted: multi-line text)."""
    match = (LINES_CONTROL_RE if lines else CONTROL_RE).search(value)
    if match is None:
        return None
    return (f"control character U+{ord(match.group()):04X} at position {match.start()} is not allowed "
            "(C0/C1 controls, DEL and bidirectional overrides are refused)")


def checked_text(value: str | None, *, lines: bool = False) -> str | None:
    """``value`` if it has no refused character (None passes), else ValueError naming it: a pydantic validator."""
    problem = None if value is None else control_error(value, lines=lines)
    if problem:
        raise ValueError(problem)
    return value


def checked_lines(value: str | None) -> str | None:
    """``checked_text`` for multi-line text (tabs and newlines accepted)."""
    return checked_text(value, lines=True)


def _escape(match: re.Match) -> str:
    code = ord(match.group())
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(value: object, *, lines: bool = False) -> str:
    """``value`` as text safe for a terminal: each refused character shown as ``\\xNN`` / ``\\uNNNN``
    (with ``lines``, newlines and tabs are kept: multi-line text such as an error's traceback)."""
    text = str(value)
    if CONTROL_RE.search(text) is None:
        return text
    if lines:
        return "\n".join("\t".join(CONTROL_RE.sub(_escape, part) for part in line.split("\t"))
                         for line in text.split("\n"))
    return CONTROL_RE.sub(_escape, text)


def suggest(word: str, choices: Iterable[str], *, n: int = 1) -> list[str]:
    """Close matches of a mistyped word among the valid ones, best first (difflib)."""
    choices = list(choices)
    found = difflib.get_close_matches(word, choices, n=n, cutoff=0.6)
    if not found:  # a prefix or a last segment typed alone: robot.joint, joints
        tail = word.rsplit(".", 1)[-1]
        found = [c for c in choices if c.rsplit(".", 1)[-1].startswith(tail) or c.startswith(word)][:n]
    return found


def did_you_mean(word: str, choices: Iterable[str], listing: str) -> str:
    """``; did you mean 'robot.joints'? (motionlearn schema --keys lists them)`` or just the listing hint."""
    found = suggest(word, choices)
    hint = f" ({listing} lists them)"
    if not found:
        return hint
    return "; did you mean " + " or ".join(repr(f) for f in found) + "?" + hint


SHORT_ECHO = 40
"""At most this many characters of an input are repeated in an error message (a 5,000-character id or an
80-digit number is not echoed back whole)."""


def short(value: object, limit: int = SHORT_ECHO) -> str:
    """``value`` as text (``printable``), cut to its first ``limit`` characters with an ellipsis when longer:
    what an error message may repeat of an input."""
    text = printable(value if isinstance(value, str) else _repr_number(value))
    return text if len(text) <= limit else f"{text[:limit - 1]}…"


def _repr_number(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**15:
        try:   # an 80-digit integer: its magnitude, not its digits (str() of a 5,000-digit one raises)
            return f"{float(value):.6g}"
        except OverflowError:
            return f"{'-' if value < 0 else ''}an integer of {int(value.bit_length() * 0.30103) + 1} digits"
    return str(value)
