"""End to end through the real service: ``motionlearn serve`` in a subprocess (uvicorn, the queue worker,
a local Ray with 2 CPUs, a SQLite file in a temporary folder), one server for the whole module.

For one small experiment of each protocol family (level 0, HAEA, the neural networks) the test submits
the spec over HTTP, follows it by long-polling ``GET /experiments/{id}?wait=`` with its ETag, and checks
that the served summary is exactly ``run_experiment(spec).summary`` of the same spec on this machine
(after the API's NaN/inf -> null mapping), that the CSV is ``summary_csv`` of it, and, for the nn runs,
that every downloaded ``weights`` artifact has the sha256 of the local run's bytes.
"""

from __future__ import annotations

import hashlib
import json
import time
from types import SimpleNamespace
from typing import Any

import httpx
import pytest

from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.study.runner import run_experiment
from motionlearn.core.spec import ExperimentSpec
from motionlearn.report.tables import summary_csv
from services.api.schemas import finite
from services.serve_process import serve_process

TOKEN = "e2e-token"
TERMINAL = ("succeeded", "failed", "cancelled")
NN_SMALL = {"robot.joints": 2, "training.size": 4, "network.max_iterations": 200, "training.test_targets": 10}

CASES = {
    "level0-pareto-front": {"protocol": "pareto-front", "runs": 1, "seed": 3},
    "haea-grid": {"protocol": "haea-grid", "runs": 2, "seed": 5},
    "nn-independent": {"protocol": "nn-independent", "runs": 2, "seed": 7, "set": NN_SMALL},
    "nn-seeded": {"protocol": "nn-seeded", "runs": 2, "seed": 7, "set": NN_SMALL},
    # beyond the source (MODEL.md section 7): its 2-DOF pair of cells, a loose rule so that the adaptive one stops
    "nn-adaptive": {
        "protocol": "nn-adaptive",
        "runs": 2,
        "seed": 7,
        "set": {**NN_SMALL, "training.size": 8, "training.stop_window": 2, "training.stop_tolerance": 0.5},
    },
    # growing hidden layers: its 2-DOF pair (the source's [6,6], and [2,2] growing after 1 failure)
    "nn-growing": {"protocol": "nn-growing", "runs": 2, "seed": 7, "set": {**NN_SMALL, "training.grow_after": 1}},
    # another learner: its 2-DOF pair (the Gaussian MLP, the rbf network)
    "nn-learners": {"protocol": "nn-learners", "runs": 2, "seed": 7, "set": NN_SMALL},
    # noisy sensors: its 2-DOF cells (exact, low, high noise)
    "nn-noisy": {"protocol": "nn-noisy", "runs": 2, "seed": 7, "set": NN_SMALL},
    # the controller's gain and speed scale as HAEA genes: its 12 cells, 3 targets each
    "haea-controller": {"protocol": "haea-controller", "runs": 2, "seed": 5, "set": {"targets.count": 3}},
    # level 2: its line and circle at 2 and 3 DOF, 3 waypoints each
    "level2-sequence": {"protocol": "level2-sequence", "runs": 2, "seed": 5, "set": {"sequence.waypoints": 3}},
    # level 1b from a pose: from home, from random poses without and with the pose as inputs
    "nn-pose": {"protocol": "nn-pose", "runs": 2, "seed": 7, "set": NN_SMALL},
    # level 2 by the networks trained from random poses, 3 waypoints
    "level2-learned": {
        "protocol": "level2-learned",
        "runs": 2,
        "seed": 7,
        "set": {**NN_SMALL, "sequence.waypoints": 3},
    },
}


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    folder = tmp_path_factory.mktemp("e2e-serve")
    env = {"MOTIONLEARN_HEARTBEAT_SECONDS": "0.5", "MOTIONLEARN_POLL_SECONDS": "0.1"}
    with serve_process(folder, token=TOKEN, env=env) as server:
        with httpx.Client(base_url=server.url, timeout=60, headers={"Authorization": f"Bearer {TOKEN}"}) as http:
            yield SimpleNamespace(url=server.url, http=http, log=server.log, data=server.data)
    assert server.process.returncode == 0, server.log_text()[-4000:]


def submit(service, spec: dict[str, Any], key: str) -> str:
    created = service.http.post("/experiments", json=spec, headers={"Idempotency-Key": key})
    assert created.status_code == 202, created.text
    body = created.json()
    assert created.headers["Location"] == body["url"] == f"{service.url}/experiments/{body['id']}"
    assert body["status"] == "queued"
    again = service.http.post("/experiments", json=spec, headers={"Idempotency-Key": key})
    assert again.status_code == 200 and again.json()["id"] == body["id"]  # a retry: the same experiment
    return body["id"]


def follow(service, experiment_id: str, timeout: float = 240) -> dict[str, Any]:
    """Long-poll with ?wait= and If-None-Match until the experiment is finished; versions only grow."""
    response = service.http.get(f"/experiments/{experiment_id}")
    assert response.status_code == 200 and response.headers["Cache-Control"] == "no-cache"
    info, etag = response.json(), response.headers["ETag"]
    assert etag == f'"v{info["version"]}"'
    deadline = time.monotonic() + timeout
    while info["status"] not in TERMINAL:
        assert time.monotonic() < deadline, f"{experiment_id} still {info['status']}:\n{service.log.read_text()}"
        response = service.http.get(
            f"/experiments/{experiment_id}", params={"wait": 10}, headers={"If-None-Match": etag}, timeout=30
        )
        assert response.status_code in (200, 304), response.text
        assert response.headers["ETag"]
        if response.status_code == 200:
            body = response.json()
            assert body["version"] > info["version"]
            info, etag = body, response.headers["ETag"]
    # a finished experiment changes no more: waiting on its current version answers 304 at once
    start = time.monotonic()
    again = service.http.get(f"/experiments/{experiment_id}", params={"wait": 10}, headers={"If-None-Match": etag})
    assert again.status_code == 304 and time.monotonic() - start < 5
    return info


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_served_results_equal_a_local_run(service, case):
    document = CASES[case]
    if document["protocol"] not in PROTOCOLS:
        pytest.skip(f"{document['protocol']} is not registered in motionlearn.study.protocols.PROTOCOLS yet")
    spec = ExperimentSpec(**document)

    experiment_id = submit(service, document, key=f"e2e-{case}")
    info = follow(service, experiment_id)
    assert info["status"] == "succeeded", json.dumps(info)[:2000] + service.log.read_text()[-3000:]
    progress = info["progress"]
    assert progress["runs_succeeded"] == progress["runs_total"] == progress["runs_done"]

    local = run_experiment(spec)  # the local process pool, as `motionlearn run`
    assert progress["runs_total"] == len(local.results)

    served = service.http.get(f"/experiments/{experiment_id}/results")
    assert served.status_code == 200
    body = served.json()
    assert (body["experiment_id"], body["status"], body["complete"]) == (experiment_id, "succeeded", True)
    summary = {k: v for k, v in body.items() if k not in ("experiment_id", "status", "complete")}
    assert summary == json.loads(json.dumps(finite(local.summary)))  # exact, numbers included
    if case == "nn-adaptive":  # the case means something: the adaptive cell stopped, the fixed one did not
        stopped = {row["label"]: row["metrics"].get("stopped_early", {}).get("mean") for row in body["rows"]}
        assert sorted(stopped.values(), key=str) == [1.0, None], stopped
    if case == "nn-noisy":  # the noise reached the numbers: the noisy cells differ from the exact one
        dt = {row["cell"]: row["metrics"]["DT_m"]["mean"] for row in body["rows"]}
        assert len(dt) == 3 and len(set(dt.values())) == 3, dt
    if case == "haea-controller":  # the evolved cells chose other gains than the fixed one's 0.175
        fixed = {row["cell"] for row in body["rows"] if abs(row["metrics"]["gain_mean"]["mean"] - 0.175) < 1e-12}
        assert len({row["cell"] for row in body["rows"]}) == 12 and len(fixed) == 3, fixed

    csv = service.http.get(f"/experiments/{experiment_id}/results", params={"format": "csv"})
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    assert csv.text == summary_csv(local.summary)  # CSV keeps inf and nan

    runs = service.http.get(f"/experiments/{experiment_id}/runs").json()["items"]
    assert sorted((r["cell_index"], r["run_index"]) for r in runs) == sorted(local.results)
    assert all(r["status"] == "succeeded" and r["attempt"] == 1 for r in runs)
    for run in runs:
        local_weights = local.results[(run["cell_index"], run["run_index"])].artifacts.get("weights")
        detail = service.http.get(f"/runs/{run['id']}").json()
        if local_weights is None:
            assert "weights" not in detail["artifacts"]
            assert service.http.get(f"/runs/{run['id']}/weights").status_code == 404
            continue
        digest = hashlib.sha256(local_weights).hexdigest()
        assert detail["artifacts"]["weights"]["sha256"] == digest
        weights = service.http.get(f"/runs/{run['id']}/weights")
        assert weights.status_code == 200, weights.text
        assert weights.headers["X-Content-SHA256"] == hashlib.sha256(weights.content).hexdigest() == digest
        assert weights.headers["ETag"] == f'"{digest}"'
        assert weights.headers["X-Artifact-Format"] == "torch-state-dict"
        cached = service.http.get(f"/runs/{run['id']}/weights", headers={"If-None-Match": f'"{digest}"'})
        assert cached.status_code == 304 and not cached.content
    if document["protocol"].startswith("nn-"):
        assert all(r.artifacts.get("weights") for r in local.results.values())


def test_writes_need_the_token_and_reads_do_not(service):
    spec = CASES["level0-pareto-front"]
    for headers in ({"Authorization": ""}, {"Authorization": "Bearer wrong"}):
        denied = httpx.post(f"{service.url}/experiments", json=spec, headers=headers)
        assert denied.status_code == 401 and denied.headers["WWW-Authenticate"] == "Bearer"
    assert httpx.get(f"{service.url}/experiments").status_code == 200
    assert httpx.get(f"{service.url}/healthz").json()["status"] == "ok"
    # the same Idempotency-Key with another spec is a conflict, not a new experiment
    first = service.http.post("/experiments", json=spec, headers={"Idempotency-Key": "e2e-conflict"})
    assert first.status_code == 202
    other = service.http.post("/experiments", json={**spec, "seed": 4}, headers={"Idempotency-Key": "e2e-conflict"})
    assert other.status_code == 409
    follow(service, first.json()["id"])
