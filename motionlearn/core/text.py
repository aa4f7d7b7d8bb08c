"""Free text that reaches terminals and pages: the one rule of what is refused on the way in, and escaped on the
way out (experiment names and notes, tags, run errors: the API's models and the CLI's printing all use it).

A name with control characters could rewrite a terminal: ESC / CSI sequences recolour or move the cursor, OSC
sequences set the window title or links, NUL and BEL misbehave; the bidirectional controls (U+202A..U+202E,
U+2066..U+2069, the marks U+200E, U+200F, U+061C) reorder what is shown, so that one user's experiment name
spoofs another's output; invisible characters (U+200B zero width space, U+FEFF, U+2060 word joiner, the tag
characters U+E0000..U+E007F) make two names that look alike differ. The rule is Unicode's general categories:
every Cc (C0, DEL, C1), Cf (format: bidi controls and marks, zero-width characters, soft hyphen, tag
characters...), Cs (lone surrogates, which JSON's ``\\ud800`` escapes can carry) and Zl / Zp (U+2028, U+2029)
character is refused, as ``REFUSED_RANGES`` lists them for Unicode 14 (tests/core/test_free_text.py checks the
list against ``unicodedata`` over every code point). Multi-line text (notes, an error's traceback) keeps tab
and newline.
"""

from __future__ import annotations

import difflib
import re
from typing import Iterable

REFUSED_RANGES: tuple[tuple[int, int], ...] = (
    (0x0000, 0x001F),
    (0x007F, 0x009F),
    (0x00AD, 0x00AD),
    (0x0600, 0x0605),
    (0x061C, 0x061C),
    (0x06DD, 0x06DD),
    (0x070F, 0x070F),
    (0x0890, 0x0891),
    (0x08E2, 0x08E2),
    (0x180E, 0x180E),
    (0x200B, 0x200F),
    (0x2028, 0x202E),
    (0x2060, 0x2064),
    (0x2066, 0x206F),
    (0xD800, 0xDFFF),
    (0xFEFF, 0xFEFF),
    (0xFFF9, 0xFFFB),
    (0x110BD, 0x110BD),
    (0x110CD, 0x110CD),
    (0x13430, 0x13438),
    (0x1BCA0, 0x1BCA3),
    (0x1D173, 0x1D17A),
    (0xE0001, 0xE0001),
    (0xE0020, 0xE007F),
)
"""The code points of categories Cc, Cf, Cs, Zl and Zp (Unicode 14, Python 3.11's unicodedata), as ranges."""


def _class(ranges: Iterable[tuple[int, int]]) -> str:
    """The inside of a regular-expression character class: ``\\uXXXX`` escapes in the BMP, the characters
    themselves beyond it (Python's and ECMA-262's Unicode-mode expressions read both alike; JSON Schema asks for
    Unicode mode)."""

    def one(code: int) -> str:
        return f"\\u{code:04x}" if code <= 0xFFFF else chr(code)

    return "".join(one(a) if a == b else f"{one(a)}-{one(b)}" for a, b in ranges)


def _without(ranges: Iterable[tuple[int, int]], keep: Iterable[int]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    keep = sorted(keep)
    for a, b in ranges:
        for k in keep:
            if a <= k <= b:
                if a < k:
                    out.append((a, k - 1))
                a = k + 1
        if a <= b:
            out.append((a, b))
    return out


CONTROL_CLASS = _class(REFUSED_RANGES)
"""The refused characters as the inside of a regular-expression character class."""

CONTROL_RE = re.compile(f"[{CONTROL_CLASS}]")

_PATTERN_RANGES = tuple(r for r in REFUSED_RANGES if r != (0xD800, 0xDFFF))
"""What the schema's pattern states: the refused characters but the surrogates, which no Unicode string holds
(UTF-8 JSON text cannot carry them; only a ``\\ud800`` escape can, which ``control_error`` refuses) and which
regular-expression engines working on code points (Rust's, behind jsonschema-rs and schemathesis) refuse to
compile, dropping the whole pattern."""
NO_CONTROL_PATTERN = f"^[^{_class(_PATTERN_RANGES)}]*$"
"""A JSON Schema ``pattern`` that free-text fields carry (the set ``control_error`` refuses, surrogates aside)."""

LINES_CONTROL_CLASS = _class(_without(REFUSED_RANGES, (0x09, 0x0A)))
"""CONTROL_CLASS without tab and newline: what multi-line text (an experiment's notes) refuses."""
LINES_CONTROL_RE = re.compile(f"[{LINES_CONTROL_CLASS}]")
NO_CONTROL_LINES_PATTERN = f"^[^{_class(_without(_PATTERN_RANGES, (0x09, 0x0A)))}]*$"


def control_error(value: str, *, lines: bool = False) -> str | None:
    """None for acceptable text; else a message naming the first refused character and where it is
    (with ``lines``, tabs and newlines are accepted: multi-line text)."""
    match = (LINES_CONTROL_RE if lines else CONTROL_RE).search(value)
    if match is None:
        return None
    return (
        f"control character U+{ord(match.group()):04X} at position {match.start()} is not allowed "
        "(control, format, bidirectional and invisible characters are refused)"
    )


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
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code <= 0xFFFF else f"\\U{code:08x}"


def printable(value: object, *, lines: bool = False) -> str:
    """``value`` as text safe for a terminal: each refused character shown as ``\\xNN`` / ``\\uNNNN``
    (with ``lines``, newlines and tabs are kept: multi-line text such as an error's traceback)."""
    text = str(value)
    if CONTROL_RE.search(text) is None:
        return text
    return (LINES_CONTROL_RE if lines else CONTROL_RE).sub(_escape, text)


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
    return text if len(text) <= limit else f"{text[: limit - 1]}…"


def _repr_number(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**15:
        try:  # an 80-digit integer: its magnitude, not its digits (str() of a 5,000-digit one raises)
            return f"{float(value):.6g}"
        except OverflowError:
            return f"{'-' if value < 0 else ''}an integer of {int(value.bit_length() * 0.30103) + 1} digits"
    return str(value)
