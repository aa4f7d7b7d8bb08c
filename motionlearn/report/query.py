"""The experiment list's filter language, one for the API (``GET /experiments?filter=``), the CLI
(``motionlearn list --filter``) and the dashboard's filter box. Pure parsing and evaluation: the store compiles
the terms it can to SQL (``services/store/query_sql.py``), the API evaluates parameters and metrics per cell.

Grammar (MLflow's ``search_runs`` filter string, whose entity prefixes and comparators it follows)::

    filter := term ( AND term )*            AND in any case; there is no OR (MLflow has none either)
    term   := field comparator value
    field  := params.<config key> | metrics.<metric> | tags.<key> | tag | status | protocol | name | id
              | created | updated | finished
    value  := number | 'text' | "text" | true | false | ( value, ... )   (a list only after IN / NOT IN)

Prefixes: ``params``/``param``/``parameter(s)``, ``metrics``/``metric``, ``tags``/``tag``.

- ``params.<key>`` (``motionlearn schema --keys`` lists the keys): the cell's value, a field the experiment
  leaves alone at its protocol's default. ``= != < <= > >=`` with a number, ``= !=`` with true/false or a
  text (a list parameter as JSON text: ``params.network.hidden = '[8, 8]'``), ``like``/``ilike``, ``in``.
- ``metrics.<name>``: the cell's mean over its succeeded runs (a run reporting the metric per group only, e.g.
  per target: its mean over them, as GET /across takes it); ``= != < <= > >=`` with a number. A cell without a
  finite mean matches no term on that metric.
- An experiment matches when ONE of its cells satisfies every params and metrics term together (a sweep's
  cell at learning rate 0.05 with a mean DT_m under 30); the other terms are about the whole experiment.
- ``tag = 'x'`` (or ``tags = 'x'``): it has the tag x; ``!=``: it has not; ``like``, ``in`` likewise.
  ``tags.k = 'v'``: it has the tag ``k:v`` (tags are labels; ``key:value`` is the convention for pairs).
- ``status``: queued, running, succeeded, failed, cancelled, or ``finished`` (any of the last three).
- ``protocol``, ``name``, ``id``: text; ``= != like ilike in``. ``like`` is case-sensitive, ``ilike`` not;
  ``%`` any run of characters, ``_`` one.
- ``created``, ``updated``, ``finished``: ``= != < <= > >=`` with an ISO date or time in quotes, UTC where
  no offset is given (``created > '2026-12-01'``: after its midnight); ``=``/``!=`` with a date alone: that
  whole day.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import date, datetime, time, timedelta, timezone
from typing import Any

from motionlearn.core.text import did_you_mean, short, suggest

__all__ = [
    "QueryError",
    "Term",
    "Filter",
    "parse",
    "parse_sort",
    "CellFacts",
    "cell_facts",
    "matching_cells",
    "compare",
    "ATTRIBUTES",
    "MAX_FILTER",
]

MAX_FILTER = 2000
"""The longest filter accepted (characters)."""
MAX_TERMS = 50
ATTRIBUTES = ("status", "protocol", "name", "id", "created", "updated", "finished")
TIMES = ("created", "updated", "finished")
FINISHED = ("succeeded", "failed", "cancelled")
NUMERIC_OPS = ("=", "!=", "<", "<=", ">", ">=")
TEXT_OPS = ("=", "!=", "like", "ilike", "in", "not in")
_PREFIXES = {
    "params": "param",
    "param": "param",
    "parameters": "param",
    "parameter": "param",
    "metrics": "metric",
    "metric": "metric",
    "tags": "tag",
    "tag": "tag",
}
FIELDS_HELP = "params.<key>, metrics.<name>, tags.<key>, tag, status, protocol, name, id, created, updated, finished"
ECHO = 60


class QueryError(ValueError):
    """A filter that does not parse or names what is not there: ``term`` is the offending part as written."""

    def __init__(self, term: str, message: str):
        self.term = short(term.strip(), ECHO)
        self.message = message
        super().__init__(f"in {self.term!r}: {message}" if self.term else message)


@dataclass(frozen=True)
class Term:
    kind: str  # "param", "metric", "tag" or "attr"
    key: str  # the config key, metric name, tag key ("" for a whole tag) or attribute
    op: str  # one of NUMERIC_OPS or TEXT_OPS
    value: Any  # a number, text, bool, datetime, (start, end) of a day, or a tuple of values for in
    text: str  # the term as written

    @property
    def per_cell(self) -> bool:
        return self.kind in ("param", "metric")


@dataclass(frozen=True)
class Filter:
    terms: tuple[Term, ...] = ()

    @property
    def cell_terms(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if t.per_cell)

    @property
    def sql_terms(self) -> tuple[Term, ...]:
        return tuple(t for t in self.terms if not t.per_cell)


# ------------------------------------------------------------------ tokens

_TOKEN = re.compile(
    r"""
    (?P<space>\s+)
  | (?P<string>'(?:[^']|'')*'|"(?:[^"]|"")*")
  | (?P<number>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![A-Za-z_]))
  | (?P<op><=|>=|!=|<>|==|=|<|>)
  | (?P<punct>[(),])
  | (?P<word>[A-Za-z_][A-Za-z0-9_.\-]*)
""",
    re.VERBOSE,
)


@dataclass(frozen=True)
class _Token:
    kind: str
    text: str
    start: int
    end: int


def _tokens(text: str) -> list[_Token]:
    out, at = [], 0
    while at < len(text):
        match = _TOKEN.match(text, at)
        if match is None:
            rest = text[at:]
            if rest[0] in "'\"":
                raise QueryError(rest, "a text value without its closing quote")
            raise QueryError(
                rest,
                f"{rest[0]!r} is not part of the language: terms are field, comparator, value "
                "(metrics.DT_m < 30), joined by and",
            )
        kind = match.lastgroup or ""
        if kind != "space":
            out.append(_Token(kind, match.group(), at, match.end()))
        at = match.end()
    return out


def _unquote(token: str) -> str:
    quote = token[0]
    return token[1:-1].replace(quote * 2, quote)


def _is_word(token: _Token | None, *words: str) -> bool:
    return token is not None and token.kind == "word" and token.text.lower() in words


# ------------------------------------------------------------------ parser


def parse(
    text: str | None,
    *,
    metrics: Collection[str] | None = None,
    params: Collection[str] | None = None,
    statuses: Collection[str] = ("queued", "running", "succeeded", "failed", "cancelled"),
) -> Filter:
    """The terms of ``text`` (empty: no term); QueryError naming the bad term and what is allowed.

    ``metrics`` / ``params``: the names known (None: any name is taken)."""
    if text is None or not text.strip():
        return Filter()
    if len(text) > MAX_FILTER:
        raise QueryError("", f"the filter has {len(text)} characters; at most {MAX_FILTER}")
    tokens = _tokens(text)
    terms: list[Term] = []
    i = 0
    while i < len(tokens):
        start = tokens[i].start
        term, i = _term(text, tokens, i, metrics, params, statuses)
        terms.append(term)
        if i < len(tokens):
            if _is_word(tokens[i], "or"):
                raise QueryError(
                    text[start : tokens[i].end], "there is no or: join terms with and (or make two queries)"
                )
            if not _is_word(tokens[i], "and"):
                raise QueryError(text[start : tokens[i].end], f"{tokens[i].text!r} after a term: join terms with and")
            i += 1
            if i == len(tokens):
                raise QueryError(text[start:], "and needs a term after it")
    if len(terms) > MAX_TERMS:
        raise QueryError("", f"{len(terms)} terms; at most {MAX_TERMS}")
    return Filter(tuple(terms))


def _field(
    token: _Token, metrics: Collection[str] | None, params: Collection[str] | None, where: str
) -> tuple[str, str]:
    name = token.text
    head, dot, key = name.partition(".")
    kind = _PREFIXES.get(head.lower())
    if not dot:
        if name.lower() in ATTRIBUTES:
            return "attr", name.lower()
        if name.lower() in ("tag", "tags"):
            return "tag", ""
        if kind is not None:
            raise QueryError(where, f"{name} needs a name after a dot: {head}.<name>")
        raise QueryError(where, f"{name!r} is not a field; filter on {FIELDS_HELP}")
    if kind is None:
        raise QueryError(where, f"{head!r} is not a field prefix; filter on {FIELDS_HELP}")
    if not key:
        raise QueryError(where, f"{head}. needs a name after the dot")
    if kind == "metric" and metrics is not None and key not in metrics:
        raise QueryError(where, _unknown_metric(key, metrics))
    if kind == "param" and params is not None and key not in params:
        raise QueryError(
            where, f"{key!r} is not a key of the run config" + did_you_mean(key, params, "motionlearn schema --keys")
        )
    return kind, key


def _unknown_metric(name: str, metrics: Collection[str]) -> str:
    found = suggest(name, metrics)
    return (
        f"no protocol reports a metric {name!r}"
        + (f" (did you mean {found[0]!r}?)" if found else "")
        + "; known metrics: "
        + ", ".join(sorted(metrics))
    )


def _term(
    text: str,
    tokens: list[_Token],
    i: int,
    metrics: Collection[str] | None,
    params: Collection[str] | None,
    statuses: Collection[str],
) -> tuple[Term, int]:
    first = tokens[i]
    if first.kind != "word" or _is_word(first, "and", "or", "not", "in", "like", "ilike"):
        raise QueryError(text[first.start :], f"a term starts with a field ({FIELDS_HELP}), not {first.text!r}")
    # the term's text, for messages: up to the next and (or the end)
    stop = next((t.start for t in tokens[i + 1 :] if _is_word(t, "and", "or")), len(text))
    whole = where = text[first.start : stop].strip()
    kind, key = _field(first, metrics, params, where)
    i += 1
    if i >= len(tokens):
        raise QueryError(
            where, "a comparator and a value must follow the field: = != < <= > >= like ilike in (...) not in (...)"
        )
    tok = tokens[i]
    if tok.kind == "op":
        op = {"==": "=", "<>": "!="}.get(tok.text, tok.text)
        i += 1
    elif _is_word(tok, "like", "ilike", "in"):
        op, i = tok.text.lower(), i + 1
    elif _is_word(tok, "not") and _is_word(tokens[i + 1] if i + 1 < len(tokens) else None, "in"):
        op, i = "not in", i + 2
    else:
        raise QueryError(
            where, f"{tok.text!r} is not a comparator: use = != < <= > >= like ilike in (...) not in (...)"
        )
    if op in ("in", "not in"):
        values, i = _list(tokens, i, where)
    else:
        if i >= len(tokens) or tokens[i].kind not in ("string", "number", "word") or _is_word(tokens[i], "and"):
            raise QueryError(where, f"{op} needs a value after it (a number, 'text', true or false)")
        values, i = (_literal(tokens[i], where),), i + 1
    term = Term(kind, key, op, values if op in ("in", "not in") else values[0], whole)
    return _checked(term, where, statuses), i


def _literal(token: _Token, where: str) -> Any:
    if token.kind == "number":
        number = float(token.text)
        if not math.isfinite(number):
            raise QueryError(where, f"{token.text} is not a finite number")
        return int(number) if re.fullmatch(r"[-+]?\d+", token.text) else number
    if token.kind == "string":
        return _unquote(token.text)
    if _is_word(token, "true", "false"):
        return token.text.lower() == "true"
    raise QueryError(
        where, f"{token.text!r} is not a value: quote a text ('{token.text}'), or give a number, true or false"
    )


def _list(tokens: list[_Token], i: int, where: str) -> tuple[tuple[Any, ...], int]:
    if i >= len(tokens) or tokens[i].text != "(":
        raise QueryError(where, "in takes a list in parentheses: in ('a', 'b')")
    values: list[Any] = []
    i += 1
    while True:
        if i >= len(tokens):
            raise QueryError(where, "the list has no closing parenthesis")
        values.append(_literal(tokens[i], where))
        i += 1
        if i < len(tokens) and tokens[i].text == ",":
            i += 1
            continue
        if i < len(tokens) and tokens[i].text == ")":
            return tuple(values), i + 1
        raise QueryError(where, "a list's values are separated by commas and end with )")


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _checked(term: Term, where: str, statuses: Collection[str]) -> Term:
    kind, key, op, value = term.kind, term.key, term.op, term.value
    values = value if op in ("in", "not in") else (value,)
    if kind == "metric":
        if op not in NUMERIC_OPS:
            raise QueryError(where, f"a metric compares with {' '.join(NUMERIC_OPS)}, not {op}")
        if not _number(value):
            raise QueryError(where, f"metrics.{key} compares with a number, not {value!r}")
    elif kind == "param":
        if op in ("<", "<=", ">", ">=") and not _number(value):
            raise QueryError(where, f"{op} compares numbers: give params.{key} a number, or use = != like")
        if op in ("like", "ilike") and not isinstance(value, str):
            raise QueryError(where, f"{op} takes a quoted pattern ('%text%')")
    elif kind == "tag":
        if op not in TEXT_OPS:
            raise QueryError(where, f"a tag compares with {', '.join(TEXT_OPS)}, not {op}")
        if not all(isinstance(v, str) for v in values):
            raise QueryError(where, "a tag is a quoted text: tag = 'faithful'")
        if key:
            term = Term(
                kind,
                key,
                op,
                tuple(f"{key}:{v}" for v in value) if op in ("in", "not in") else f"{key}:{value}",
                term.text,
            )
    elif key in TIMES:
        if op not in NUMERIC_OPS:
            raise QueryError(where, f"{key} compares with {' '.join(NUMERIC_OPS)} and a quoted date, not {op}")
        term = Term(kind, key, op, _when(value, op, where), term.text)
    else:
        if op not in TEXT_OPS:
            raise QueryError(where, f"{key} compares with {', '.join(TEXT_OPS)}, not {op}")
        if not all(isinstance(v, str) for v in values):
            raise QueryError(where, f"{key} is a quoted text: {key} = '...'")
        if key == "status":
            allowed = (*statuses, "finished")
            bad = [v for v in values if v not in allowed]
            if op in ("like", "ilike"):
                raise QueryError(where, "status compares with = != in, not like")
            if bad:
                raise QueryError(where, f"status {bad[0]!r} is not one; status is one of {', '.join(allowed)}")
            expanded = tuple(dict.fromkeys(s for v in values for s in (FINISHED if v == "finished" else (v,))))
            negate = op in ("!=", "not in")
            term = Term(kind, key, "not in" if negate else "in", expanded, term.text)
    return term


def _when(value: Any, op: str, where: str) -> Any:
    if not isinstance(value, str):
        raise QueryError(
            where, f"a time is a quoted ISO date or time ('2026-12-01', '2026-12-01T09:30'), not {value!r}"
        )
    try:
        if re.fullmatch(r"\d{4}-\d{2}-\d{2}", value):
            day = datetime.combine(date.fromisoformat(value), time(), timezone.utc)
            return (day, day + timedelta(days=1)) if op in ("=", "!=") else day
        moment = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise QueryError(where, f"{value!r} is not an ISO date or time ('2026-12-01', '2026-12-01T09:30Z')") from None
    return moment.replace(tzinfo=timezone.utc) if moment.tzinfo is None else moment.astimezone(timezone.utc)


def parse_sort(text: str, *, keys: Sequence[str], metrics: Collection[str] | None = None) -> str:
    """A sort key: one of ``keys`` or ``metrics.<name>`` (the known metric names); QueryError otherwise."""
    if text in keys:
        return text
    head, dot, name = text.partition(".")
    if dot and _PREFIXES.get(head.lower()) == "metric" and name:
        if metrics is not None and name not in metrics:
            raise QueryError(text, _unknown_metric(name, metrics))
        return f"metrics.{name}"
    raise QueryError(text, f"sort by {', '.join(keys)} or metrics.<name> (metrics.DT_m)")


# ------------------------------------------------------------------ evaluation (per cell)


@dataclass(frozen=True)
class CellFacts:
    """What the per-cell terms see of one cell: its parameters (the validated config) and metric means."""

    index: int
    label: str
    params: Mapping[str, Any]  # the validated config as JSON (``model_dump(mode="json")``)
    metrics: Mapping[str, float]  # metric -> mean over the cell's succeeded runs (finite means only)
    runs: int  # succeeded runs


def _param(params: Mapping[str, Any], key: str) -> Any:
    """The value at a dotted key of the config's JSON (a flat key as it is, else walked part by part)."""
    if key in params:
        return params[key]
    node: Any = params
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _run_value(result: Any, metric: str) -> float | None:
    """The run's number for ``metric``: over the whole run, else its mean over the groups that report it."""
    value = result.metrics.get(metric)
    if _number(value):
        return float(value)
    grouped = [
        float(g["metrics"][metric])
        for g in result.groups
        if _number(g["metrics"].get(metric)) and math.isfinite(g["metrics"][metric])
    ]
    return sum(grouped) / len(grouped) if grouped else None


def cell_facts(cells: Sequence[Any], results: Mapping[tuple[int, int], Any], protocol: Any) -> list[CellFacts]:
    """Per planned cell (``motionlearn.core.results.Cell``) its parameters and the mean of each metric of
    ``protocol.metrics`` over its succeeded runs (``results``: (cell, run) -> RunResult, completed by
    ``protocol.complete`` as the summary and the export do; non-finite run values left out)."""
    out = []
    for cell in cells:
        runs = [res for (c, _), res in sorted(results.items()) if c == cell.index]
        if protocol.complete is not None:
            runs = [protocol.complete(cell.config, res) for res in runs]
        means: dict[str, float] = {}
        for metric in protocol.metrics:
            values = [v for v in (_run_value(res, metric) for res in runs) if v is not None and math.isfinite(v)]
            if values:
                means[metric] = math.fsum(values) / len(values)
        out.append(CellFacts(cell.index, cell.label, cell.config.model_dump(mode="json"), means, len(runs)))
    return out


def _like(pattern: str, flags: int = 0) -> re.Pattern[str]:
    body = "".join(".*" if ch == "%" else "." if ch == "_" else re.escape(ch) for ch in pattern)
    return re.compile(body, flags | re.DOTALL)


def compare(actual: Any, op: str, wanted: Any) -> bool:
    """``actual op wanted`` as the language means it (None: no value, matches nothing)."""
    if actual is None:
        return False
    if op in ("in", "not in"):
        found = any(compare(actual, "=", w) for w in wanted)
        return found if op == "in" else not found
    if isinstance(actual, (list, dict)) and isinstance(wanted, str):
        try:
            wanted = json.loads(wanted)
        except ValueError:
            pass
    if op in ("like", "ilike"):
        if not isinstance(actual, str):
            actual = json.dumps(actual)
        return _like(wanted, re.IGNORECASE if op == "ilike" else 0).fullmatch(actual) is not None
    if _number(actual) and _number(wanted):
        a, w = float(actual), float(wanted)
        return {"=": a == w, "!=": a != w, "<": a < w, "<=": a <= w, ">": a > w, ">=": a >= w}[op]
    if op == "=":
        return bool(actual == wanted and type(actual) is type(wanted))
    if op == "!=":
        return not (actual == wanted and type(actual) is type(wanted))
    return False  # an order between a number and a text: no match


def _holds(term: Term, cell: CellFacts) -> bool:
    if term.kind == "metric":
        return compare(cell.metrics.get(term.key), term.op, term.value)
    return compare(_param(cell.params, term.key), term.op, term.value)


def matching_cells(terms: Iterable[Term], cells: Sequence[CellFacts]) -> list[CellFacts]:
    """The cells that satisfy every per-cell term (all of them when there is none)."""
    terms = [t for t in terms if t.per_cell]
    return [cell for cell in cells if all(_holds(t, cell) for t in terms)]
