"""The CLI's service commands and services.client against a real uvicorn server (tests/conftest.py: live_server).

Runs are completed (or cancelled) by the test through the store, as a worker would; the last test
runs the real ``motionlearn serve`` (API + queue worker + local Ray, 2 CPUs) in a subprocess.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import typer
from typer.testing import CliRunner

from services.api.schemas import finite
from services.cli.main import register
from services.client import ApiError, Client
from services.settings import Settings
from services.store import migrate
from tests.services.api.test_api import CELLS, METRICS, PROTOCOL, complete_all
from services.serve_process import serve_process

ROOT = Path(__file__).resolve().parents[3]


def make_app() -> typer.Typer:
    app = typer.Typer()
    register(app)
    return app


APP = make_app()


@pytest.fixture
def api(tmp_path, migrated_db, live_server):
    import shutil

    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path, max_attempts=1)) as server:
        yield server


def cli(api, *args: str, env: dict | None = None):
    """Invoke the CLI against the test server (--server unless MOTIONLEARN_URL is in env)."""
    argv = list(args) + ([] if env and "MOTIONLEARN_URL" in env else ["--server", api.url])
    return CliRunner().invoke(APP, argv, env={"COLUMNS": "200", **(env or {})})


def test_submit_status_list_cancel(api, tmp_path):
    result = cli(
        api, "submit", PROTOCOL, "--runs", "1", "--seed", "5", "--set", "haea.generations=3", "--name", "first"
    )
    assert result.exit_code == 0, result.output
    experiment_id = result.stdout.strip()
    info = api.store.get_experiment(experiment_id)
    assert info.spec.runs == 1 and info.spec.seed == 5 and info.spec.set == {"haea.generations": 3}
    assert info.spec.name == "first" and info.runs_total == CELLS

    status = cli(api, "status", experiment_id)
    assert status.exit_code == 0 and experiment_id in status.stdout and "queued: 0/6 runs" in status.stdout
    assert json.loads(cli(api, "status", experiment_id, "--json").stdout)["id"] == experiment_id

    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps({"protocol": PROTOCOL, "runs": 3, "set": {"haea.generations": 4}}))
    second = cli(
        api, "submit", str(spec_file), "--runs", "2", "--set", "robot.joints=2", env={"MOTIONLEARN_URL": api.url}
    )
    assert second.exit_code == 0, second.output
    spec = api.store.get_experiment(second.stdout.strip()).spec
    assert spec.runs == 2 and spec.set == {"haea.generations": 4, "robot.joints": 2}

    listing = cli(api, "list")
    assert listing.exit_code == 0 and experiment_id in listing.stdout and "of 2" in listing.stdout
    page = json.loads(cli(api, "list", "--status", "queued", "--limit", "1", "--json").stdout)
    assert page["total"] == 2 and len(page["items"]) == 1

    cancelled = cli(api, "cancel", experiment_id)
    assert cancelled.exit_code == 0 and "cancelled" in cancelled.stdout
    assert api.store.get_experiment(experiment_id).status == "cancelled"
    assert json.loads(cli(api, "list", "--status", "cancelled", "--json").stdout)["total"] == 1


def test_invalid_submissions_name_the_field(api):
    result = cli(api, "submit", PROTOCOL, "--set", "robot.joints=9")
    assert result.exit_code == 2
    assert "set.robot.joints" in result.stderr and "less than or equal to 8" in result.stderr
    unknown = cli(api, "submit", "no-such-protocol")
    assert unknown.exit_code == 2 and "protocol: " in unknown.stderr and "unknown protocol" in unknown.stderr
    assert cli(api, "submit", PROTOCOL, "--set", "novalue").exit_code == 2
    assert cli(api, "submit", "missing.json").exit_code == 2
    assert api.store.list_experiments()[1] == 0


def test_unknown_id_and_unreachable_server(api):
    missing = cli(api, "status", "0123456789ab")
    assert missing.exit_code == 1 and "experiment 0123456789ab not found" in missing.stderr
    down = CliRunner().invoke(APP, ["list", "--server", "http://127.0.0.1:9"])
    assert down.exit_code == 1 and "cannot reach the motionlearn API at http://127.0.0.1:9" in down.stderr


def test_results_formats(api):
    experiment_id = cli(api, "submit", PROTOCOL, "--runs", "2").stdout.strip()
    complete_all(api.store)
    table = cli(api, "results", experiment_id)
    assert table.exit_code == 0, table.output
    for metric in METRICS:
        assert metric in table.stdout
    assert "±" in table.stdout and "population=5 bits=8" in table.stdout
    as_json = json.loads(cli(api, "results", experiment_id, "--format", "json").stdout)
    assert as_json["complete"] and len(as_json["rows"]) == CELLS * 2
    as_csv = cli(api, "results", experiment_id, "--format", "csv").stdout
    assert as_csv.splitlines()[0] == "cell,label,group,metric,mean,std,n,values"
    assert len(as_csv.splitlines()) == 1 + CELLS * 2 * len(METRICS)
    assert cli(api, "results", experiment_id, "--format", "xml").exit_code == 2


def _in_background(api, action) -> threading.Thread:
    """Once the CLI has submitted, act on the experiment as a worker would."""

    before = {info.id for info in api.store.list_experiments(limit=1000)[0]}  # act on the CLI's new one only

    def run() -> None:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            items, _ = api.store.list_experiments(limit=1)
            if items and items[0].id not in before:
                time.sleep(0.3)  # let the CLI start following
                action(items[0].id)
                return
            time.sleep(0.05)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_follow_until_succeeded_prints_the_table(api):
    worker = _in_background(api, lambda _id: complete_all(api.store))
    start = time.monotonic()
    result = cli(api, "submit", PROTOCOL, "--runs", "1", "--follow")
    worker.join()
    assert result.exit_code == 0, result.output
    assert time.monotonic() - start < 15
    lines = result.stdout.splitlines()
    assert api.store.get_experiment(lines[0]).status == "succeeded"
    assert METRICS[0] in result.stdout and "population=15 bits=5" in result.stdout
    assert f"succeeded: {CELLS}/{CELLS} runs" in result.stderr  # progress lines when not a terminal


def test_follow_exits_nonzero_when_cancelled_or_failed(api):
    canceller = _in_background(api, lambda eid: api.store.cancel_experiment(eid))
    result = cli(api, "submit", PROTOCOL, "--runs", "1", "--follow")
    canceller.join()
    assert result.exit_code == 1 and "cancelled" in result.stderr

    def fail_all(_id: str) -> None:
        while (claim := api.store.claim_run("w", 30)) is not None:
            api.store.fail_run(claim, "boom: the test failed it")

    failer = _in_background(api, fail_all)
    failed = cli(api, "submit", PROTOCOL, "--runs", "1", "--follow", "--name", "to-fail")
    failer.join()
    assert failed.exit_code == 1 and "failed" in failed.stderr and "boom" in failed.stderr


def test_weights_download_is_verified(api, tmp_path):
    experiment_id = cli(api, "submit", PROTOCOL, "--runs", "1").stdout.strip()
    blob = os.urandom(50_000)
    complete_all(api.store, weights=blob)
    run_id = Client(api.url).runs(experiment_id)[0]["id"]
    out = tmp_path / "net.pt"
    result = cli(api, "weights", run_id, "--out", str(out))
    assert result.exit_code == 0, result.output
    assert out.read_bytes() == blob and hashlib.sha256(blob).hexdigest() in result.stdout
    missing = cli(api, "weights", f"{experiment_id}-c99-r0", "--out", str(tmp_path / "x"))
    assert missing.exit_code == 1 and not (tmp_path / "x").exists()
    malformed = cli(api, "weights", "nope", "--out", str(tmp_path / "x"))  # checked before any request
    assert malformed.exit_code == 2 and "RUN_ID 'nope': not a run id" in malformed.output


def test_client_rejects_a_corrupted_download(tmp_path):
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, content=b"tampered", headers={"X-Content-SHA256": hashlib.sha256(b"x").hexdigest()})

    client = Client("http://motionlearn.test", transport=httpx.MockTransport(handler))
    with pytest.raises(ValueError, match="sha256 mismatch"):
        client.download_weights("r1", tmp_path / "w.pt")
    assert list(tmp_path.iterdir()) == []  # neither the file nor its partial copy


def test_client_errors_carry_the_detail(api):
    client = Client(api.url)
    with pytest.raises(ApiError) as err:
        client.submit({"protocol": PROTOCOL, "runs": 0})
    assert err.value.status_code == 422 and "runs: Input should be greater than or equal to 1" in str(err.value)
    assert client.health()["status"] == "ok"
    created = client.submit({"protocol": PROTOCOL, "runs": 1}, idempotency_key="same")
    assert client.submit({"protocol": PROTOCOL, "runs": 1}, idempotency_key="same")["id"] == created["id"]
    body, etag = client.experiment(created["id"])
    assert body["id"] == created["id"]
    assert client.experiment(created["id"], etag=etag) == (None, etag)


def test_db_upgrade_and_backup(tmp_path):
    data = tmp_path / "data"
    upgraded = CliRunner().invoke(APP, ["db", "upgrade", "--data-dir", str(data)])
    assert upgraded.exit_code == 0, upgraded.output
    assert migrate.head_revision() in upgraded.stdout
    copy = tmp_path / "backup" / "copy.sqlite"
    backed = CliRunner().invoke(APP, ["db", "backup", str(copy), "--data-dir", str(data)])
    assert backed.exit_code == 0, backed.output
    assert migrate.current_revision(f"sqlite:///{copy}") == migrate.head_revision()
    nothing = CliRunner().invoke(APP, ["db", "backup", str(copy), "--data-dir", str(tmp_path / "none")])
    assert nothing.exit_code == 1


def test_api_command_refuses_an_old_database(tmp_path):
    result = CliRunner().invoke(APP, ["api", "--data-dir", str(tmp_path), "--port", "9"])
    assert result.exit_code == 1 and "motionlearn db upgrade" in result.stderr


# ------------------------------------------------------------------ end to end: `motionlearn serve`


@pytest.mark.slow
def test_serve_end_to_end_equals_a_local_run(tmp_path):
    """`motionlearn serve` (upgrade + local Ray with 2 CPUs + queue worker + API) runs a submitted experiment;
    the results equal a local run of the same spec; Ctrl-C stops it cleanly."""
    from motionlearn.study.runner import run_experiment
    from motionlearn.core.spec import ExperimentSpec

    env = {"MOTIONLEARN_HEARTBEAT_SECONDS": "0.5", "MOTIONLEARN_POLL_SECONDS": "0.1"}
    with serve_process(tmp_path, env=env, start_timeout=90) as server:
        url = server.url
        args = ["submit", "step-response", "--runs", "1", "--seed", "3", "--follow", "--server", url]
        result = CliRunner().invoke(APP, args, env={"COLUMNS": "200"})
        assert result.exit_code == 0, result.output
        experiment_id = result.stdout.splitlines()[0]
        assert "settling_time" in result.stdout

        served = Client(url).results(experiment_id)
        spec = ExperimentSpec(protocol="step-response", runs=1, seed=3)
        local = run_experiment(spec, workers=1).summary
        assert served["rows"] and len(served["rows"]) == len(local["rows"])
        for mine, theirs in zip(served["rows"], local["rows"]):
            assert mine["group"] == theirs["group"] and mine["label"] == theirs["label"]
            for metric, stat in theirs["metrics"].items():
                assert mine["metrics"][metric]["values"] == finite(stat["values"])  # JSON: inf and nan are null
        assert Client(url).health()["workers"] == 0  # nothing left running
    output = server.log_text()
    assert server.process.returncode == 0, output
    assert f"listening on {server.url}" in output and "binds 127.0.0.1 by default" in output


@pytest.mark.slow
def test_demo_runs_the_main_job_end_to_end(tmp_path):
    """The quickstart's main job, reduced: starts the embedded service, follows, prints the table, stops it."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}  # the product arranges Ray's
    cmd = [
        sys.executable,
        "-m",
        "services.cli.main",
        "demo",
        "--data-dir",
        str(tmp_path / "data"),
        "--runs",
        "1",
        "--set",
        "training.size=3",
        "--set",
        "network.max_iterations=50",
        "--set",
        "training.test_targets=5",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "nn-seeded: mean ± std over 1 runs" in proc.stdout
    assert "TS_Total" in proc.stdout and "succeeded: 1/1 runs" in proc.stderr
    assert "DT_m [mu]: median over the test targets" in proc.stdout  # the glossary under the table
    # not from a terminal: the service stops, the way back is printed, and the last line says it went well
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("demo finished: experiment ") and "succeeded: 1/1 runs succeeded" in lines[-1]
    assert f"to see it again in the dashboard: motionlearn serve --data-dir {tmp_path / 'data'}" in proc.stderr
    assert "stopping the worker (no run in flight)" in proc.stderr and "go back to the queue" not in proc.stderr
    # --keep (the default from a terminal): the dashboard stays up until Ctrl-C; a second demo reuses the
    # finished experiment (idempotency key), computing nothing new
    keep = subprocess.Popen(
        [*cmd, "--keep"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True
    )  # its own process group: nothing of it outlives the test
    try:
        said = []
        for line in keep.stderr:
            said.append(line)
            if "press Ctrl-C" in line:
                break
        link = re.search(r"(http://127\.0\.0\.1:\d+)/ui#/experiments/([0-9a-f]+)", said[-1])
        assert link, "".join(said)
        assert httpx.get(f"{link[1]}/experiments/{link[2]}", timeout=30).json()["status"] == "succeeded"
        keep.send_signal(signal.SIGINT)
        try:
            out, rest = keep.communicate(timeout=120)
        except subprocess.TimeoutExpired:  # seen once under a loaded 2-worker suite: say where it hung
            raise AssertionError(f"the demo did not stop within 120 s of Ctrl-C:\n{_stacks(keep.pid)}") from None
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(keep.pid, signal.SIGKILL)  # the demo and its embedded service, if still there
        keep.wait()
    assert keep.returncode == 0, "".join(said) + rest
    assert out == proc.stdout and rest.strip().splitlines()[-1].startswith("demo finished: ")


def _stacks(pid: int) -> str:
    """The Python stacks (py-spy, when installed) and states of ``pid`` and its descendants, for a hang's report."""
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    pids = [pid]
    for entry in Path("/proc").glob("[0-9]*"):
        with contextlib.suppress(OSError, ValueError):
            if int(entry.name) != pid and os.getpgid(int(entry.name)) == os.getpgid(pid):  # its process group
                pids.append(int(entry.name))
    lines = []
    for each in pids:
        with contextlib.suppress(OSError):
            stat = Path(f"/proc/{each}/stat").read_text().rsplit(")", 1)[1].split()
            cmd = Path(f"/proc/{each}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:200]
            lines.append(f"pid {each} state {stat[0]}: {cmd}")
        if Path(spy).exists():
            dump = subprocess.run([spy, "dump", "--pid", str(each)], capture_output=True, text=True, timeout=30)
            lines.append(dump.stdout[-4000:] or dump.stderr[-500:])
    return "\n".join(lines)
