"""GET /experiments?filter=…&sort=metrics.… and `motionlearn list --filter` against a real uvicorn server and SQLite
file: runs are completed through the store's queue calls with numbers written here, so every cell mean the
filter compares is known by hand (cell c, run r of experiment A: distance 10 c + r, mean 10 c + 0.5; of B:
5 + c + r, mean 5.5 + c). Then the filtered experiments go to GET /across (the issue's done-when)."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from motionlearn.core.results import RunResult
from services.cli.main import register
from tests.services.api.test_api import PROTOCOL, empty_api, spec, submit  # noqa: F401 (empty_api: a fixture)

APP = typer.Typer()
register(APP)


def result(distance: float, grouped: bool = False) -> RunResult:
    """A run whose distance is ``distance``: over the whole run, or (grouped) only per target, two targets
    around it (their mean is it)."""
    if grouped:
        return RunResult(
            metrics={},
            groups=[{"key": {"target": t}, "metrics": {"distance": distance + d}} for t, d in ((0, -1.0), (1, 1.0))],
            histories={},
            records={},
            artifacts={},
        )
    return RunResult(
        metrics={"distance": distance, "best_fitness": -distance}, groups=[], histories={}, records={}, artifacts={}
    )


def complete(store, values) -> None:
    """Complete every queued run with values(experiment id, cell, run) -> RunResult."""
    while (claim := store.claim_run("test-worker", 30.0)) is not None:
        store.complete_run(claim, values(claim.experiment_id, claim.cell_index, claim.run_index), 0.01)


@pytest.fixture
def three(fresh_api):
    """A (tagged faithful, study:faithful), B (haea.generations 3, grouped metric), both succeeded, 6 cells x 2
    runs; C queued (no results)."""
    api = fresh_api
    a = submit(api, spec(name="Faithful A")).json()["id"]
    b = submit(api, spec(name="faithful B", set={"haea.generations": 3})).json()["id"]
    api.http.patch(f"/experiments/{a}", json={"tags": ["faithful", "study:faithful"]})
    complete(api.store, lambda e, c, r: result(10.0 * c + r) if e == a else result(5.0 + c + r, grouped=True))
    c = submit(api, spec(name="queued C")).json()["id"]
    return api, a, b, c


def listed(api, **params) -> dict:
    response = api.http.get("/experiments", params=params)
    assert response.status_code == 200, response.text
    return response.json()


def ids(api, **params) -> list[str]:
    return [item["id"] for item in listed(api, **params)["items"]]


def test_a_metric_and_a_parameter_must_hold_in_the_same_cell(three):
    api, a, b, c = three
    # population 10 is cells 2 (bits 8, mean 20.5) and 3 (bits 5, 30.5) of A; B's are 7.5 and 8.5
    page = listed(api, filter="params.haea.population = 10 and metrics.distance < 25")
    assert [i["id"] for i in page["items"]] == [b, a] and page["total"] == 2
    assert [(m["experiment"], m["cell"], m["label"], m["runs"], m["metrics"]) for m in page["cells"]] == [
        (b, 2, "population=10 bits=8", 2, {"distance": 7.5}),
        (b, 3, "population=10 bits=5", 2, {"distance": 8.5}),
        (a, 2, "population=10 bits=8", 2, {"distance": 20.5}),
    ]
    assert ids(api, filter="metrics.distance > 6 and metrics.distance < 9") == [b]  # A's means: 0.5, 10.5, …
    assert ids(api, filter="metrics.distance >= 50.5") == [a]  # A's cell 5
    assert ids(api, filter="metrics.distance < 0") == []
    # B's distance is per target only: each run's mean over its targets (5 + c + r), as GET /across takes it
    assert ids(api, filter="metrics.distance = 5.5") == [b]


def test_a_parameter_left_at_its_default_matches_its_default(three):
    api, a, b, c = three
    assert ids(api, filter="params.haea.generations = 3") == [b]
    assert ids(api, filter="params.haea.generations = 20") == [c, a]  # the protocol's default, never set
    assert ids(api, filter="params.haea.generations != 3 and params.haea.bits in (5, 8)") == [c, a]
    assert listed(api, filter="params.haea.generations = 20")["cells"][0]["metrics"] == {}


def test_experiment_wide_terms(three):
    api, a, b, c = three
    assert ids(api, filter="status = 'finished'") == [b, a]
    assert ids(api, filter="status = 'queued'") == [c] and ids(api, filter="status != 'succeeded'") == [c]
    assert ids(api, filter="tag = 'faithful'") == [a] and ids(api, filter="tags.study = 'faithful'") == [a]
    assert ids(api, filter="tag != 'faithful'") == [c, b] and ids(api, filter="tag like 'study:%'") == [a]
    assert ids(api, filter="name like 'Faith%'") == [a]  # like: case-sensitive
    assert ids(api, filter="name ilike 'faith%'") == [b, a]
    assert ids(api, filter=f"id in ('{a}', '{c}')") == [c, a]
    assert ids(api, filter=f"protocol = '{PROTOCOL}' and created > '2000-01-01'") == [c, b, a]
    assert ids(api, filter="created < '2000-01-01'") == [] and ids(api, filter="finished < '2000-01-01'") == []
    day = api.store.get_experiment(a).created_at.date().isoformat()
    assert ids(api, filter=f"created = '{day}'") == [c, b, a]  # a date alone: that whole day
    # with the older filters and the text search
    assert ids(api, filter="status = 'finished'", q="faithful", tag="faithful") == [a]


def test_sort_by_a_metric_walks_by_cursor_consistently(three):
    api, a, b, c = three
    # asc: each experiment by its smallest cell mean (A 0.5, B 5.5), C has none: last
    assert ids(api, sort="metrics.distance", order="asc") == [a, b, c]
    # desc: by the largest (A 50.5, B 10.5), C still last
    assert ids(api, sort="metrics.distance", order="desc") == [a, b, c]
    # over the matching cells only: B's cells under 9 reach 8.5, A's only 0.5
    assert ids(api, sort="metrics.distance", order="desc", filter="metrics.distance < 9") == [b, a]
    walked, cursor, cursors = [], None, []
    while True:
        page = listed(api, sort="metrics.distance", order="asc", limit=1, **({"cursor": cursor} if cursor else {}))
        assert page["total"] == 3
        walked += [i["id"] for i in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
        cursors.append(cursor)
    assert walked == [a, b, c] and len(cursors) == 2  # C's page: after a position without a value
    assert listed(api, sort="metrics.distance", order="asc", limit=1, offset=1)["items"][0]["id"] == b
    wrong = api.http.get("/experiments", params={"sort": "metrics.best_fitness", "order": "asc", "cursor": cursors[0]})
    assert wrong.status_code == 422 and "sort=metrics.distance" in wrong.json()["detail"][0]["msg"]


@pytest.mark.parametrize(
    "params, field, needles",
    [
        (
            {"filter": "metrics.distanse < 3"},
            "filter",
            ["metrics.distanse < 3", "did you mean 'distance'?", "known metrics: ", "DT_m"],
        ),
        ({"filter": "colour = 'red'"}, "filter", ["'colour' is not a field", "params.<key>, metrics.<name>"]),
        ({"filter": "status = 'done'"}, "filter", ["status = 'done'", "queued, running, succeeded, failed, cancelled"]),
        ({"filter": "params.haea.populaton = 5"}, "filter", ["did you mean 'haea.population'?"]),
        ({"filter": "metrics.DT_m < 3 or tag = 'x'"}, "filter", ["there is no or"]),
        ({"sort": "metrics.nope"}, "sort", ["no protocol reports a metric 'nope'"]),
        ({"sort": "size"}, "sort", ["metrics"]),
        ({"filter": "x" * 2001}, "filter", ["2000"]),
    ],
)
def test_a_bad_filter_or_sort_is_a_422_naming_the_term(empty_api, params, field, needles):
    response = empty_api.http.get("/experiments", params=params)
    assert response.status_code == 422, response.text
    error = response.json()["detail"][0]
    assert error["loc"] == ["query", field], error
    for needle in needles:
        assert needle in error["msg"], error["msg"]


def test_the_filtered_experiments_plot_across(three):
    """Find by a metric, then GET /across over what was found: the done-when's path."""
    api, a, b, c = three
    found = ids(api, filter="metrics.distance < 9 and params.haea.bits = 8")
    assert found == [b, a]
    across = api.http.get(
        "/across", params={"ids": ",".join(found), "x": "param.haea.population", "metric": "distance"}
    )
    assert across.status_code == 200, across.text
    body = across.json()
    assert {p["experiment"] for p in body["points"]} == {a, b}
    # population 5 pools A's cells 0, 1 (runs 0, 1, 10, 11) and B's 0, 1 (runs 5, 6, 6, 7): their mean
    five = next(v for v in body["values"] if v["x"] == "5")
    assert five["n"] == 8 and five["mean"] == pytest.approx((0 + 1 + 10 + 11 + 5 + 6 + 6 + 7) / 8)


def cli(api, *args: str):
    return CliRunner().invoke(APP, [*args, "--server", api.url], env={"COLUMNS": "250"})


def test_cli_list_filter_sort_and_error(three):
    api, a, b, c = three
    out = cli(api, "list", "--filter", "params.haea.population = 10 and metrics.distance < 25", "--json")
    assert out.exit_code == 0, out.output
    assert [i["id"] for i in json.loads(out.stdout)["items"]] == [b, a]
    table = cli(api, "list", "-f", "metrics.distance >= 50", "--sort", "metrics.distance", "--asc")
    assert table.exit_code == 0, table.output
    assert (
        a in table.stdout and b not in table.stdout and "population=15 bits=5 (2 runs): distance 50.5" in table.stdout
    )
    assert "cells" in table.stdout
    several = cli(api, "list", "-f", "metrics.distance >= 0", "--sort", "metrics.distance", "--asc")
    assert several.exit_code == 0 and "; " in several.stdout, several.output  # an experiment's cells, one by one
    assert "\\x0a" not in several.stdout and "\\n" not in several.stdout, several.stdout  # never an escaped newline
    plain = cli(api, "list", "--query", "queued", "--json")  # the plain word still searches names
    assert [i["id"] for i in json.loads(plain.stdout)["items"]] == [c]
    bad = cli(api, "list", "--filter", "metrics.distanse < 3")
    assert bad.exit_code == 2
    lines = bad.output.strip().splitlines()
    assert len(lines) == 1 and "metrics.distanse < 3" in lines[0] and "did you mean 'distance'?" in lines[0], bad.output
    paged = cli(api, "list", "--filter", "status = 'finished'", "--limit", "1")
    assert paged.exit_code == 0 and "--filter 'status = '\"'\"'finished'\"'\"''" in paged.output, paged.output


def test_cli_list_help_says_what_a_metric_means():
    out = CliRunner().invoke(APP, ["list", "--help"], env={"COLUMNS": "200"})
    assert out.exit_code == 0
    flat = " ".join(out.stdout.replace("│", " ").split())  # rich wraps the help in a box
    assert "a cell's mean over its succeeded runs" in flat and "one of its cells satisfies every params and" in flat
