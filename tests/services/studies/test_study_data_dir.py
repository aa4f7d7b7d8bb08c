"""`reproduce --data-dir` and `ablate --data-dir`: the embedded service keeps a study's experiments in the user's
data folder (the one `motionlearn serve` uses), so that `list` and the dashboard see them (issue 27 item 4).
One real embedded service (uvicorn, the queue worker, a local Ray) on a small protocol; the refusals before
any work."""

from __future__ import annotations

import json
import sqlite3

import pytest
from typer.testing import CliRunner

from services.cli.main import app
from services.settings import Settings


def invoke(*args: str):
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})


@pytest.mark.parametrize("command", ["reproduce", "ablate"])
def test_data_dir_is_refused_with_server_or_local_or_as_a_file(tmp_path, command):
    out = tmp_path / "out"
    with_server = invoke(
        command, "--data-dir", str(tmp_path / "data"), "--server", "http://127.0.0.1:9", "--out", str(out)
    )
    assert with_server.exit_code == 2 and "--data-dir is the embedded service's" in with_server.output
    with_local = invoke(command, "--data-dir", str(tmp_path / "data"), "--local", "--out", str(out))
    assert with_local.exit_code == 2 and "--data-dir is the embedded service's" in with_local.output
    (tmp_path / "file").write_text("x")
    a_file = invoke(command, "--data-dir", str(tmp_path / "file"), "--out", str(out))
    assert a_file.exit_code == 2 and "a file, not a folder" in a_file.output, a_file.output
    assert "Traceback" not in with_server.output + with_local.output + a_file.output
    assert not (out / "data").exists() and not (out / "serve.log").exists()


def test_reproduce_into_the_users_data_dir_is_listed_there(tmp_path, live_server):
    data, out = tmp_path / "data", tmp_path / "study"
    args = [
        "reproduce",
        "--runs",
        "2",
        "--protocols",
        "haea-convergence",
        "--set",
        "haea.generations=5",
        "--num-cpus",
        "1",
        "--out",
        str(out),
        "--data-dir",
        str(data),
    ]
    result = invoke(*args)
    assert result.exit_code == 0, result.output + (out / "serve.log").read_text()[-3000:]
    assert not (out / "data").exists()  # nothing in OUT/data: the study is in the user's folder
    doc = json.loads((out / "results.json").read_text())
    experiment_id = doc["protocols"]["haea-convergence"]["experiment_id"]
    assert f"--data-dir {data}" in doc["invocation"]["command"] and str(data) in doc["invocation"]["service"]
    with sqlite3.connect(data / "motionlearn.sqlite") as c:
        assert c.execute("SELECT id, status FROM experiments").fetchall() == [(experiment_id, "succeeded")]
    with live_server(Settings(data_dir=data)) as api:
        listed = invoke("list", "--json", "--server", api.url)
        assert listed.exit_code == 0, listed.output
        assert [i["id"] for i in json.loads(listed.stdout)["items"]] == [experiment_id]
        results = api.http.get(f"/experiments/{experiment_id}/results").json()
        assert [r["metrics"]["best_fitness"]["values"] for r in results["rows"]] == [
            r["metrics"]["best_fitness"]["values"] for r in doc["protocols"]["haea-convergence"]["rows"]
        ]
