"""The study driver's lookahead (services/studies/driver.py: ``next_ahead``, ``follow_study``).

While an experiment runs its tail (none of its runs queued), the experiments after it are submitted ahead, one
more each time every one submitted so far leaves nothing queued: the decision alone first, then four small
experiments on a real service (``motionlearn serve`` in a subprocess: uvicorn, the queue worker, a local Ray on
2 CPUs, SQLite in a temporary folder), where the first runs until the test has seen the fourth submitted.
"""

from __future__ import annotations

import re
import threading
from datetime import datetime

import httpx
import pytest

import tests.worker_protocols as wp  # registers the _test-* protocols here (planned_runs reads them)
from motionlearn.core.spec import ExperimentSpec
from services.client import Client
from services.serve_process import serve_process
from services.studies.driver import follow_study, next_ahead

# ------------------------------------------------------------------ the decision


def body(status: str = "running", queued: int = 0) -> dict:
    """An experiment's GET body, as much of it as the decision reads."""
    return {"status": status, "progress": {"runs_queued": queued}}


RUNNING_TAIL = body("running", queued=0)  # every run claimed, some still running
QUEUED = body("queued", queued=3)
FINISHED = body("succeeded")


def test_nothing_ahead_yet_the_next_one_once_the_current_one_drains():
    assert next_ahead(0, [RUNNING_TAIL], 5) == 1
    assert next_ahead(0, [body("running", queued=1)], 5) is None


def test_the_next_finished_while_the_current_runs_one_more():
    assert next_ahead(2, [RUNNING_TAIL, FINISHED], 5) == 4


def test_the_next_with_runs_queued_nothing_more():
    assert next_ahead(2, [RUNNING_TAIL, QUEUED], 5) is None
    assert next_ahead(0, [RUNNING_TAIL, FINISHED, QUEUED], 5) is None
    assert next_ahead(0, [RUNNING_TAIL, QUEUED, FINISHED], 5) is None  # one queued anywhere holds it back


def test_several_ahead_all_drained_one_more():
    ahead = [FINISHED, RUNNING_TAIL, body("failed"), body("cancelled", queued=2)]  # an ended one queues nothing
    assert next_ahead(1, [RUNNING_TAIL, *ahead], 9) == 6


def test_nothing_beyond_the_last():
    assert next_ahead(4, [RUNNING_TAIL], 5) is None  # the last one followed
    assert next_ahead(2, [RUNNING_TAIL, FINISHED, FINISHED], 5) is None  # the last one already submitted
    assert next_ahead(2, [RUNNING_TAIL, FINISHED], 5) == 4  # the last one, not more


# ------------------------------------------------------------------ on a real service

GATE_SECONDS = 40.0
"""At most this long the first experiment's run waits for its gate: with a lookahead of one experiment (the
third submitted only once the first has ended) the test fails after it."""


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lookahead-serve")
    touch = folder / "touch"
    touch.mkdir()
    env = {
        "MOTIONLEARN_EXTRA_PROTOCOLS": "tests.worker_protocols",
        wp.TOUCH_DIR_ENV: str(touch),
        "MOTIONLEARN_HEARTBEAT_SECONDS": "0.5",
        "MOTIONLEARN_POLL_SECONDS": "0.1",
    }
    with serve_process(folder, num_cpus=2, env=env) as server:
        yield server, touch


def when(stamp: str) -> datetime:
    return datetime.fromisoformat(stamp.replace("Z", "+00:00"))


def test_the_third_and_fourth_are_submitted_before_the_first_ends(service):
    """The first experiment's one run holds a core until its gate opens (the test opens it when it sees the fourth
    experiment on the service). The second's run takes the other core: nothing of it queued, so the third is
    submitted; its run waits for a free core (the service runs 2 at a time), and with it queued nothing more is
    submitted until the second has ended and the third's run is claimed; then the fourth. All while the first
    still runs: with a lookahead of one experiment, the third would wait for the first's end. Run again, the
    study finds the same four experiments."""
    server, touch = service
    specs = [
        ExperimentSpec(protocol="_test-gate", runs=1, seed=1, set={"sim.t": GATE_SECONDS, "sim.dt": 0.1}),
        *(ExperimentSpec(protocol="_test-sleep", runs=1, seed=s, set={"sim.t": 0.5, "sim.dt": 0.1}) for s in (2, 3, 4)),
    ]
    all_seen, stop = threading.Event(), threading.Event()

    def open_the_gate_once_all_are_submitted() -> None:
        with httpx.Client(base_url=server.url, timeout=30) as http:
            while not stop.wait(0.1):
                if http.get("/experiments", params={"limit": 1}).json()["total"] >= len(specs):
                    all_seen.set()
                    (touch / "gate-1").touch()
                    return

    watcher = threading.Thread(target=open_the_gate_once_all_are_submitted, daemon=True)
    watcher.start()
    lines: list[str] = []
    try:
        with Client(server.url, timeout=60.0) as client:
            finished = follow_study(client, specs, out=lines.append)
    finally:
        stop.set()
        watcher.join(30)
    log = "\n".join(lines) + "\n" + server.log_text()[-3000:]

    assert [spec for spec, _, _ in finished] == specs
    assert [info["status"] for _, info, _ in finished] == ["succeeded"] * 4, log
    assert [reused for _, _, reused in finished] == [False] * 4
    bodies = [info for _, info, _ in finished]
    first, second, third, fourth = bodies
    assert all_seen.is_set(), log
    with Client(server.url) as client:
        (run,) = client.runs(first["id"])
        assert client.run(run["id"])["metrics"]["opened"] == 1.0, log  # the gate opened: not its time running out
    assert when(third["created_at"]) < when(fourth["created_at"]) < when(first["finished_at"]), log
    assert when(second["finished_at"]) < when(fourth["created_at"]), log  # not while the third had a run queued
    heads = [f"[{i + 1}/4] {spec.protocol}" for i, spec in enumerate(specs)]
    submitted = [line for line in lines if ": experiment " in line]  # as the submission found each one
    assert len(submitted) == 4, log
    for line, head, info in zip(submitted, heads, bodies):
        assert re.fullmatch(rf"{re.escape(head)}: experiment {info['id']} \((queued|running), 1 runs\)", line), line
        assert any(re.fullmatch(rf"{re.escape(head)}: succeeded, 1/1 runs succeeded, wall [0-9.]+ s", x) for x in lines)

    again: list[str] = []
    with Client(server.url, timeout=60.0) as client:
        refound = follow_study(client, specs, out=again.append)
    assert [info["id"] for _, info, _ in refound] == [info["id"] for info in bodies]
    assert [reused for _, _, reused in refound] == [True] * 4
    assert [line for line in again if ": experiment " in line] == [
        f"{head}: experiment {info['id']} (reused, succeeded, 1 runs)" for head, info in zip(heads, bodies)
    ]
