"""Every CLI argument naming an experiment or a run (services.ids: one parser): an id, the id in upper case or
a pasted dashboard / API URL works against a real uvicorn server (tests/conftest.py: live_server); anything
else is one line naming the argument, exit 2, no traceback, no control character, and no request at all
(the commands point at a closed port: a request would be exit 1, "cannot reach")."""

from __future__ import annotations

import re

import pytest
import typer
from typer.testing import CliRunner

from services import ids
from services.api import deps
from services.cli.main import register
from tests.services.api.test_api import complete_all, spec

APP = typer.Typer()
register(APP)
NOWHERE = "http://127.0.0.1:9"  # the discard port: nothing listens there
ID = "be1f8d0a946a"
BAD_EXPERIMENT_IDS = {
    "trailing slash": ID + "/",
    "dot-dot path": "../healthz",
    "ESC": ID + "\x1b[31m",
    "ESC alone": "\x1b",
    "bidi override": ID + "\u202e",
    "NUL": ID + "\x00",
    "garbage": "not an id",
    "empty": "",
    "short": ID[:11],
    "long": ID + "0",
    "not hex": "be1f8d0a946g",
    "huge": "a" * 5000,
    "query": ID + "?x=1",
    "a run id": ID + "-c0-r0",
    "url of no experiment": "http://127.0.0.1:8000/#/experiments/zz",
    "url of a run": f"http://127.0.0.1:8000/runs/{ID}-c0-r0",
    "url with an ESC": f"http://127.0.0.1:8000/experiments/{ID}\x1b",
    "url of another path": f"http://127.0.0.1:8000/healthz/{ID}",
    "not http": f"ftp://127.0.0.1/experiments/{ID}",
}
BAD_RUN_IDS = {
    **{k: v for k, v in BAD_EXPERIMENT_IDS.items() if k not in ("a run id", "url of a run")},
    "an experiment id": ID,
    "run suffix": ID + "-c0",
    "url of an experiment": f"http://h/experiments/{ID}",
    "trailing slash (run)": ID + "-c0-r0/",
    "ESC (run)": ID + "-c0-r0\x1b",
}
COMMANDS = {  # every command taking an experiment or run id: its arguments, {} where the id goes
    "status": ["status", "{}"],
    "runs": ["runs", "{}"],
    "results": ["results", "{}"],
    "cancel": ["cancel", "{}"],
    "tag": ["tag", "{}", "week-51"],
    "compare first": ["compare", "{}", "0123456789ab"],
    "compare second": ["compare", "0123456789ab", "{}"],
    "weights": ["weights", "{}", "--out", "unused.pt"],
}
ARGUMENT = {"weights": "RUN_ID", "compare first": "EXPERIMENT_IDS", "compare second": "EXPERIMENT_IDS"}


def invoke(args, server):
    return CliRunner().invoke(APP, [*args, "--server", server], env={"COLUMNS": "200"})


def test_the_cli_and_the_api_check_the_same_forms():
    assert deps.EXPERIMENT_ID_PATTERN == ids.EXPERIMENT_ID_PATTERN and deps.RUN_ID_PATTERN == ids.RUN_ID_PATTERN


CASES = [
    (command, case)
    for command in sorted(COMMANDS)
    for case in sorted(BAD_RUN_IDS if command == "weights" else BAD_EXPERIMENT_IDS)
]


@pytest.mark.parametrize("command, case", CASES)
def test_a_bad_id_is_one_line_naming_the_argument_before_any_request(command, case, tmp_path):
    value = (BAD_RUN_IDS if command == "weights" else BAD_EXPERIMENT_IDS)[case]
    args = [a.replace("{}", value) if a == "{}" else a for a in COMMANDS[command]]
    args = [str(tmp_path / a) if a == "unused.pt" else a for a in args]
    result = invoke(args, NOWHERE)
    assert result.exit_code == 2, (result.output, result.exception)
    assert isinstance(result.exception, SystemExit), result.exception  # no traceback: a clean exit
    lines = result.output.splitlines()
    argument = ARGUMENT.get(command, "EXPERIMENT_ID")
    assert len(lines) == 1 and lines[0].startswith(f"error: {argument} '"), result.output
    assert "cannot reach" not in result.output  # no request was made
    assert re.search(r"[\x00-\x1f\x7f-\x9f\u202a-\u202e]", result.output.rstrip("\n")) is None, repr(result.output)
    assert len(lines[0]) < 200 and not (tmp_path / "unused.pt").exists()


def forms(experiment_id: str, server: str) -> dict[str, str]:
    return {
        "id": experiment_id,
        "upper case": experiment_id.upper(),
        "pasted with a newline": f" {experiment_id}\n",
        "dashboard URL": f"{server}/#/experiments/{experiment_id}",
        "dashboard URL under /ui": f"{server}/ui#/experiments/{experiment_id}",
        "API URL": f"{server}/experiments/{experiment_id}",
        "API URL, upper case": f"{server}/experiments/{experiment_id}".upper(),
        "API URL of its results": f"{server}/experiments/{experiment_id}/results",
        "API URL of its runs, slash": f"{server}/experiments/{experiment_id}/runs/",
        "API URL under a prefix": f"https://lab.example/motionlearn/experiments/{experiment_id}",
    }


def run_forms(run_id: str, server: str) -> dict[str, str]:
    return {
        "id": run_id,
        "upper case": run_id.upper(),
        "API URL": f"{server}/runs/{run_id}",
        "weights URL": f"{server}/runs/{run_id}/weights",
        "dashboard arm URL": f"{server}/#/runs/{run_id}/arm",
    }


def test_ids_upper_case_and_pasted_urls_work_in_every_command(fresh_api, tmp_path):
    api = fresh_api
    first = api.http.post("/experiments", json=spec(runs=1, name="first")).json()["id"]
    second = api.http.post("/experiments", json=spec(runs=1, name="second")).json()["id"]
    complete_all(api.store, weights=b"net")
    queued = api.http.post("/experiments", json=spec(runs=1, name="to cancel")).json()["id"]
    run_id = api.http.get(f"/experiments/{first}/runs").json()["items"][0]["id"]
    to_cancel = forms(queued, api.url)  # (cancelling a succeeded experiment is a 409)
    for label, given in forms(first, api.url).items():
        assert ids.experiment_id(given) == first and ids.experiment_id(to_cancel[label]) == queued, label
        for command in ("status", "runs", "results", "cancel", "tag", "compare first", "compare second"):
            named = to_cancel[label] if command == "cancel" else given
            args = [a if a != "{}" else named for a in COMMANDS[command]]
            args = [second if a == "0123456789ab" else a for a in args]
            result = invoke(args, api.url)
            assert result.exit_code == 0, (label, command, result.output)
            assert (
                (queued if command == "cancel" else first) in result.output
                or command.startswith("compare")
                or command == "results"
            ), (label, command)
            if command.startswith("compare"):
                assert "first" in result.output and "second" in result.output, (label, result.output)
    assert api.http.get(f"/experiments/{queued}").json()["status"] == "cancelled"
    assert "week-51" in api.http.get(f"/experiments/{first}").json()["tags"]
    for label, given in run_forms(run_id, api.url).items():
        assert ids.run_id(given) == run_id, label
        out = tmp_path / f"{len(label)}.pt"
        result = invoke(["weights", given, "--out", str(out)], api.url)
        assert result.exit_code == 0 and out.read_bytes() == b"net", (label, result.output)


def test_a_well_formed_unknown_id_reaches_the_server():
    result = invoke(["status", "0123456789ab"], NOWHERE)
    assert result.exit_code == 1 and "cannot reach" in result.output
