"""The filter language (motionlearn.report.query): good terms parse to what they say, bad ones are refused naming the
term and what is allowed; per-cell evaluation against cells written by hand."""

from __future__ import annotations

from datetime import datetime, timezone

import pytest

from motionlearn.report.query import CellFacts, QueryError, compare, matching_cells, parse, parse_sort

METRICS = {"DT_m", "f_m", "TS_Total"}
PARAMS = {"network.learning_rate", "robot.joints", "network.hidden", "targets.sampler"}
UTC = timezone.utc


def terms(text: str):
    return parse(text, metrics=METRICS, params=PARAMS).terms


def test_the_issue_example_parses_to_its_six_terms():
    got = terms(
        "params.network.learning_rate = 0.05 and metrics.DT_m < 30 and tags.x = 'y' and "
        "status = 'finished' and protocol = 'nn-seeded' and created > '2026-12-01'"
    )
    assert [(t.kind, t.key, t.op, t.value) for t in got] == [
        ("param", "network.learning_rate", "=", 0.05),
        ("metric", "DT_m", "<", 30),
        ("tag", "x", "=", "x:y"),  # tags are labels: key:value
        ("attr", "status", "in", ("succeeded", "failed", "cancelled")),  # finished: any terminal status
        ("attr", "protocol", "=", "nn-seeded"),
        ("attr", "created", ">", datetime(2026, 12, 1, tzinfo=UTC)),
    ]
    assert got[1].text == "metrics.DT_m < 30" and got[1].per_cell and not got[2].per_cell


@pytest.mark.parametrize(
    "text, expected",
    [
        ("METRIC.DT_m >= -1.5e1", ("metric", "DT_m", ">=", -15.0)),  # prefixes as MLflow's, any case
        ("param.robot.joints != 3", ("param", "robot.joints", "!=", 3)),
        ('parameters.targets.sampler = "front"', ("param", "targets.sampler", "=", "front")),
        ("tag = 'it''s'", ("tag", "", "=", "it's")),  # a doubled quote inside a text
        ("tags in ('a', 'b')", ("tag", "", "in", ("a", "b"))),
        ("status != 'running'", ("attr", "status", "not in", ("running",))),
        (
            "status not in ('queued', 'finished')",
            ("attr", "status", "not in", ("queued", "succeeded", "failed", "cancelled")),
        ),
        ("name ilike '%sweep%'", ("attr", "name", "ilike", "%sweep%")),
        (
            "finished <= '2026-12-24T10:30:00+01:00'",
            ("attr", "finished", "<=", datetime(2026, 12, 24, 9, 30, tzinfo=UTC)),
        ),
        (
            "created = '2026-12-24'",
            ("attr", "created", "=", (datetime(2026, 12, 24, tzinfo=UTC), datetime(2026, 12, 25, tzinfo=UTC))),
        ),
        ("params.robot.joints in (2, 3)", ("param", "robot.joints", "in", (2, 3))),
    ],
)
def test_good_terms(text, expected):
    (term,) = terms(text)
    assert (term.kind, term.key, term.op, term.value) == expected


def test_and_joins_in_any_case_and_an_empty_filter_is_no_term():
    assert len(terms("metrics.DT_m < 3 AND metrics.f_m > 0 And tag = 'a'")) == 3
    assert parse("").terms == () and parse("   ").terms == () and parse(None).terms == ()


@pytest.mark.parametrize(
    "text, term, needle",
    [
        (
            "metrics.DT < 30",
            "metrics.DT < 30",
            "no protocol reports a metric 'DT' (did you mean 'DT_m'?); known metrics: DT_m, TS_Total, f_m",
        ),
        ("params.robot.joint = 3", "params.robot.joint = 3", "did you mean 'robot.joints'?"),
        ("colour = 'red'", "colour = 'red'", "'colour' is not a field; filter on params.<key>, metrics.<name>"),
        ("foo.bar = 1", "foo.bar = 1", "'foo' is not a field prefix"),
        ("metrics.DT_m < 'low'", "metrics.DT_m < 'low'", "metrics.DT_m compares with a number"),
        ("metrics.DT_m like '3%'", "metrics.DT_m like '3%'", "a metric compares with = != < <= > >=, not like"),
        (
            "status = 'done'",
            "status = 'done'",
            "status is one of queued, running, succeeded, failed, cancelled, finished",
        ),
        ("metrics.DT_m < 3 or tag = 'a'", "metrics.DT_m < 3 or", "there is no or: join terms with and"),
        ("metrics.DT_m < 3 tag = 'a'", "metrics.DT_m < 3 tag", "'tag' after a term: join terms with and"),
        ("metrics.DT_m < 3 and", "metrics.DT_m < 3 and", "and needs a term after it"),
        ("metrics.DT_m", "metrics.DT_m", "a comparator and a value must follow the field"),
        ("metrics.DT_m is 3", "metrics.DT_m is 3", "'is' is not a comparator"),
        ("name = sweep", "name = sweep", "'sweep' is not a value: quote a text ('sweep')"),
        ("name = 'open", "'open", "a text value without its closing quote"),
        ("created > 'last week'", "created > 'last week'", "'last week' is not an ISO date or time"),
        ("created like '2026%'", "created like '2026%'", "created compares with = != < <= > >= and a quoted date"),
        ("params.robot.joints > 'three'", "params.robot.joints > 'three'", "> compares numbers"),
        ("tag = 3", "tag = 3", "a tag is a quoted text"),
        ("protocol in 'a'", "protocol in 'a'", "in takes a list in parentheses"),
        ("metrics.DT_m ~ 3", "~ 3", "'~' is not part of the language"),
        ("metrics. = 3", "metrics. = 3", "needs a name after the dot"),
    ],
)
def test_bad_terms_name_the_term_and_what_is_allowed(text, term, needle):
    with pytest.raises(QueryError) as caught:
        parse(text, metrics=METRICS, params=PARAMS)
    assert caught.value.term == term and needle in str(caught.value), str(caught.value)
    assert str(caught.value).startswith(f"in {term!r}: ")


def test_a_long_filter_and_many_terms_are_refused_with_the_limit():
    with pytest.raises(QueryError, match="at most 2000"):
        parse("tag = 'a' and " * 200 + "tag = 'b'")
    with pytest.raises(QueryError, match="51 terms; at most 50"):
        parse(" and ".join(["tag = 'a'"] * 51))


def test_sort_keys():
    keys = ("created", "name", "protocol", "status")
    assert parse_sort("name", keys=keys) == "name"
    assert parse_sort("metric.DT_m", keys=keys, metrics=METRICS) == "metrics.DT_m"
    with pytest.raises(QueryError, match="no protocol reports a metric 'DTm'"):
        parse_sort("metrics.DTm", keys=keys, metrics=METRICS)
    with pytest.raises(QueryError, match="sort by created, name, protocol, status or metrics.<name>"):
        parse_sort("size", keys=keys)


def cell(index: int, rate: float, dt: float | None, hidden=(8, 8)) -> CellFacts:
    """A cell's facts as cell_facts makes them: the config's JSON, nested by group."""
    return CellFacts(
        index,
        f"cell {index}",
        {
            "network": {"learning_rate": rate, "hidden": list(hidden)},
            "robot": {"joints": 3},
            "targets": {"sampler": "front"},
        },
        {} if dt is None else {"DT_m": dt},
        2,
    )


def test_every_per_cell_term_must_hold_in_one_and_the_same_cell():
    cells = [cell(0, 0.02, 25.0), cell(1, 0.05, 40.0), cell(2, 0.05, 20.0), cell(3, 0.05, None)]
    match = lambda text: [c.index for c in matching_cells(terms(text), cells)]  # noqa: E731
    assert match("params.network.learning_rate = 0.05 and metrics.DT_m < 30") == [2]
    assert match("params.network.learning_rate = 0.02 and metrics.DT_m > 30") == []  # not cell 0 with cell 1
    assert match("metrics.DT_m != 40") == [0, 2]  # a cell without the metric matches no term on it
    assert match("params.network.hidden = '[8, 8]' and params.targets.sampler like 'fr%'") == [0, 1, 2, 3]
    assert match("params.targets.sampler like 'FR%'") == [] and len(match("params.targets.sampler ilike 'FR%'")) == 4
    assert match("params.robot.joints in (2, 4)") == [] and len(match("params.robot.joints not in (2, 4)")) == 4
    assert match("tag = 'x'") == [0, 1, 2, 3]  # not a per-cell term: every cell


def test_compare_keeps_types_apart():
    assert compare(3, "=", 3.0) and not compare(True, "=", 1) and not compare("3", "=", 3)
    assert not compare(None, "!=", 1) and not compare("a", "<", 3)
