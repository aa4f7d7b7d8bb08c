"""`motionlearn list --protocol/--tag/--query`, `motionlearn tag` and `motionlearn compare` against a real uvicorn
server and SQLite file (runs completed through the store with tests/services/api/test_api.py's known numbers)."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from services.cli.main import register
from tests.services.api.test_api import METRICS, PROTOCOL, complete_all

APP = typer.Typer()
register(APP)


@pytest.fixture
def api(fresh_api):
    return fresh_api


def cli(api, *args: str):
    return CliRunner().invoke(APP, [*args, "--server", api.url], env={"COLUMNS": "250"})


def submitted(api, *args: str) -> str:
    result = cli(api, "submit", *args)
    assert result.exit_code == 0, result.output
    return result.stdout.strip()


def test_tag_then_find_by_tag_protocol_and_word(api):
    sweep = submitted(api, PROTOCOL, "--runs", "1", "--name", "Last week's sweep")
    other = submitted(api, "haea-convergence", "--runs", "1", "--name", "convergence check")
    tagged = cli(api, "tag", sweep, "week-51", "baseline", "--notes", "population x bits\nrerun pending")
    assert tagged.exit_code == 0, tagged.output
    assert tagged.stdout.strip() == f"{sweep}: tags week-51 baseline; notes set"
    assert api.store.get_experiment(sweep).tags == ("week-51", "baseline")
    shown = cli(api, "status", sweep)
    assert shown.exit_code == 0 and "week-51 baseline" in shown.stdout and "rerun pending" in shown.stdout
    removed = cli(api, "tag", sweep, "--remove", "baseline", "final")
    assert removed.exit_code == 0 and api.store.get_experiment(sweep).tags == ("week-51", "final")

    by_tag = json.loads(cli(api, "list", "--tag", "week-51", "--json").stdout)
    assert [i["id"] for i in by_tag["items"]] == [sweep]
    by_word = json.loads(cli(api, "list", "--query", "SWEEP", "--json").stdout)
    assert [i["id"] for i in by_word["items"]] == [sweep]
    by_notes = json.loads(cli(api, "list", "-q", "rerun pending", "--json").stdout)
    assert [i["id"] for i in by_notes["items"]] == [sweep]
    by_protocol = json.loads(cli(api, "list", "--protocol", "haea-convergence", "--json").stdout)
    assert [i["id"] for i in by_protocol["items"]] == [other]
    by_name = json.loads(cli(api, "list", "--sort", "name", "--asc", "--json").stdout)
    assert [i["id"] for i in by_name["items"]] == [other, sweep]
    table = cli(api, "list", "--tag", "final")
    assert table.exit_code == 0 and sweep in table.stdout and "week-51 final" in table.stdout
    assert other not in table.stdout and "(1-1 of 1)" in table.stdout

    cleared = cli(api, "tag", sweep, "--clear", "--name", "renamed", "--notes", "")
    assert cleared.exit_code == 0, cleared.output
    info = api.store.get_experiment(sweep)
    assert (info.tags, info.name, info.notes) == ((), "renamed", None)


def test_tag_refusals_name_the_field(api):
    experiment = submitted(api, PROTOCOL, "--runs", "1")
    bad = cli(api, "tag", experiment, "has space")
    assert bad.exit_code == 2 and "tags" in bad.stderr, bad.output
    control = cli(api, "tag", experiment, "--name", "red \x1b[31m")
    assert control.exit_code == 2 and "name" in control.stderr and "\x1b" not in control.output
    assert api.store.get_experiment(experiment).tags == ()
    assert cli(api, "list", "--sort", "size").exit_code == 2
    missing = cli(api, "tag", "0123456789ab", "x")
    assert missing.exit_code == 1 and "0123456789ab" in missing.stderr


def test_compare_two_experiments(api):
    first = submitted(api, PROTOCOL, "--runs", "2", "--seed", "7", "--name", "seed 7")
    complete_all(api.store)
    second = submitted(api, PROTOCOL, "--runs", "3", "--seed", "8", "--name", "seed 8")
    complete_all(api.store)
    body = json.loads(cli(api, "compare", first, second, "--json").stdout)
    assert body["differences"] == ["name", "runs", "seed"]
    row = next(
        r
        for r in body["rows"]
        if r["group"] == {"target": 1} and r["metric"] == METRICS[0] and r["label"] == body["rows"][0]["label"]
    )
    # fake_result: 10 cell + target + run / 10 (+ metric index): runs 0-1 vs 0-2 differ by 0.05
    assert row["difference"][1] == pytest.approx(0.05)
    table = cli(api, "compare", first, second)
    assert table.exit_code == 0, table.output
    assert "the specs differ in" in table.stdout and "seed" in table.stdout and "Δ" in table.stdout
    assert "0.05" in table.stdout and METRICS[0] in table.stdout
    # the interval and the test named under the table; two runs against three get the warning
    assert "Welch: Welch t interval and p (other seeds: unpaired)" in table.stdout
    assert "fewer than 5 runs on a side" in table.stdout and "[95 % CI]" in table.stdout
    assert row["tests"][1]["test"] == "Welch t interval and p" and row["tests"][1]["warning"]
    one = cli(api, "compare", first)
    assert one.exit_code == 2 and "two" in one.stderr
