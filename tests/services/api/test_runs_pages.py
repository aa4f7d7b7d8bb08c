"""GET /experiments/{id}/runs a page at a time (keyset cursor + next link), through the API, the client and the
CLI, against a real uvicorn server and SQLite file (test_api.live_server)."""

from __future__ import annotations

import json
import shutil

import pytest
import typer
from typer.testing import CliRunner

from services.cli.main import register
from services.client import Client
from services.settings import Settings
from tests.services.api.test_api import CELLS, spec

RUNS = 3  # haea-grid: 6 cells x 3 runs = 18 runs


@pytest.fixture
def api(tmp_path, migrated_db, live_server):
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path)) as server:
        created = server.http.post("/experiments", json=spec(runs=RUNS))
        assert created.status_code == 202, created.text
        server.experiment_id = created.json()["id"]
        yield server


def all_pages(api, **params) -> tuple[list[dict], list[dict]]:
    """(every run over the pages, every page) following the next links."""
    pages = [api.http.get(f"/experiments/{api.experiment_id}/runs", params=params).json()]
    while pages[-1]["next"]:
        assert pages[-1]["next"].startswith(api.url)
        pages.append(api.http.get(pages[-1]["next"]).json())
        assert len(pages) < 100
    return [run for page in pages for run in page["items"]], pages


def test_pages_cover_every_run_once_in_order(api):
    expected = [(c, r) for c in range(CELLS) for r in range(RUNS)]
    runs, pages = all_pages(api, limit=5)
    assert [(x["cell_index"], x["run_index"]) for x in runs] == expected
    assert [len(p["items"]) for p in pages] == [5, 5, 5, 3]
    assert all(p["limit"] == 5 for p in pages) and pages[-1]["next"] is None and pages[-1]["next_cursor"] is None
    assert pages[0]["next_cursor"] == "c1-r1"  # the last run of the first page: cell 1, run 1
    whole = api.http.get(f"/experiments/{api.experiment_id}/runs").json()  # default: 100 a page
    assert [x["id"] for x in whole["items"]] == [x["id"] for x in runs] and whole["next"] is None


def test_filters_carry_over_to_the_next_page_and_pages_do_not_shift(api):
    runs, pages = all_pages(api, cell=2, limit=2)
    assert [(x["cell_index"], x["run_index"]) for x in runs] == [(2, r) for r in range(RUNS)]
    assert "cell=2" in pages[0]["next"]
    first = api.http.get(f"/experiments/{api.experiment_id}/runs", params={"limit": 4}).json()
    api.http.post(f"/experiments/{api.experiment_id}/cancel")  # every run changes status between two pages
    second = api.http.get(first["next"]).json()
    assert [(x["cell_index"], x["run_index"]) for x in second["items"]] == [(1, 1), (1, 2), (2, 0), (2, 1)]
    cancelled, _ = all_pages(api, status="cancelled", limit=7)
    assert len(cancelled) == CELLS * RUNS and {x["status"] for x in cancelled} == {"cancelled"}
    none, pages = all_pages(api, status="succeeded")
    assert none == [] and pages[0]["next"] is None


@pytest.mark.parametrize(
    "params, field",
    [
        ({"cursor": "x"}, "cursor"),
        ({"cursor": "c1-r"}, "cursor"),
        ({"limit": 0}, "limit"),
        ({"limit": 1001}, "limit"),
        ({"cell": -1}, "cell"),
        ({"status": "done"}, "status"),
    ],
)
def test_bad_page_parameters_are_a_422_naming_them(api, params, field):
    response = api.http.get(f"/experiments/{api.experiment_id}/runs", params=params)
    assert response.status_code == 422 and [p["field"] for p in response.json()["detail"]] == [field]


def test_the_client_follows_the_pages_and_the_cli_prints_one(api):
    client = Client(api.url)
    assert len(client.runs(api.experiment_id)) == CELLS * RUNS
    assert [r["run_index"] for r in client.runs(api.experiment_id, cell=3)] == list(range(RUNS))
    app = typer.Typer()
    register(app)
    runner = CliRunner()
    first = runner.invoke(app, ["runs", api.experiment_id, "--limit", "4", "--server", api.url], env={"COLUMNS": "200"})
    assert first.exit_code == 0, first.output
    assert f"{api.experiment_id}-c0-r0" in first.stdout and f"{api.experiment_id}-c1-r1" not in first.stdout
    assert "--cursor c1-r0 --limit 4" in first.stderr
    second = runner.invoke(
        app, ["runs", api.experiment_id, "--limit", "4", "--cursor", "c1-r0", "--json", "--server", api.url]
    )
    page = json.loads(second.stdout)
    assert [r["id"].split("-", 1)[1] for r in page["items"]] == ["c1-r1", "c1-r2", "c2-r0", "c2-r1"]


def test_bench_reads_every_page_of_runs(api):
    """bench.service.all_runs (used by bench.service and bench.service_batch, which once iterated the first page's
    reply as if it were the list of runs) follows the next links: every run once, in order, at 5 a page."""
    from bench.service import all_runs

    expected = [(c, r) for c in range(CELLS) for r in range(RUNS)]
    for limit in (5, None):
        runs = all_runs(api.http, api.experiment_id, limit=limit)
        assert [(x["cell_index"], x["run_index"]) for x in runs] == expected, limit
