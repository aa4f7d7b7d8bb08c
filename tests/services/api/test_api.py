"""The API through a real uvicorn server on a free loopback port, a real SQLite file and the real store.

Experiments use the registered ``haea-grid`` protocol (6 cells: population x bits, per-target groups);
runs are completed by the test itself through the store's queue calls (claim_run / complete_run), so
results exist without a worker.
"""

from __future__ import annotations

import asyncio
import csv
import hashlib
import io
import json
import shutil
import threading
import time
from collections.abc import Iterator
from types import SimpleNamespace

import httpx
import pytest

from motionlearn.study.protocols.registry import PROTOCOLS
from motionlearn.core.results import RunResult
from services.api.app import create_app
from services.settings import Settings
from services.store import migrate

PROTOCOL = "haea-grid"
CELLS = len(PROTOCOLS[PROTOCOL].cells)
METRICS = PROTOCOLS[PROTOCOL].metrics


@pytest.fixture
def settings(tmp_path, migrated_db) -> Settings:
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    return Settings(data_dir=tmp_path, poll_seconds=0.05)


@pytest.fixture
def api(settings, live_server) -> Iterator[SimpleNamespace]:
    """The app building its own store from settings.db_url (lifespan)."""
    with live_server(settings) as server:
        yield server


@pytest.fixture(scope="module")
def empty_api(tmp_path_factory, migrated_db, live_server) -> Iterator[SimpleNamespace]:
    """One server for the tests that write nothing (rejected requests, reads of unknown ids, protocols)."""
    folder = tmp_path_factory.mktemp("empty")
    shutil.copy(migrated_db, folder / "motionlearn.sqlite")
    with live_server(Settings(data_dir=folder)) as server:
        yield server


def spec(**fields) -> dict:
    return {"protocol": PROTOCOL, "runs": 2, "seed": 7, **fields}


def submit(api, body: dict | None = None, **headers) -> httpx.Response:
    return api.http.post("/experiments", json=body if body is not None else spec(), headers=headers)


def fake_result(cell: int, run: int, weights: bytes | None = None) -> RunResult:
    """Per-target groups with known numbers: metric m of target t = 10 * cell + t + run / 10."""
    groups = [
        {"key": {"target": t}, "metrics": {m: 10.0 * cell + t + run / 10 + i for i, m in enumerate(METRICS)}}
        for t in range(2)
    ]
    return RunResult(
        metrics={m: float(cell + run) for m in METRICS},
        groups=groups,
        histories={"best_fitness": [-1.0, -0.5, float("nan")]},
        records={"targets": [{"target": 0, "x": 1.5}]},
        artifacts={"weights": weights} if weights is not None else {},
    )


def complete_all(store, owner: str = "test-worker", weights: bytes | None = None) -> list[str]:
    """Claim and complete every queued run (as a worker would); returns the run ids."""
    done = []
    while (claim := store.claim_run(owner, 30.0)) is not None:
        store.complete_run(claim, fake_result(claim.cell_index, claim.run_index, weights), 0.01)
        done.append(claim.run_id)
    return done


# ------------------------------------------------------------------ submit


def test_submit_valid_returns_202_with_location(api):
    response = submit(api)
    assert response.status_code == 202, response.text
    body = response.json()
    assert set(body) == {"id", "url", "status"} and body["status"] == "queued"
    assert response.headers["location"] == body["url"] == f"{api.url}/experiments/{body['id']}"
    got = api.http.get(response.headers["location"]).json()
    assert got["spec"]["protocol"] == PROTOCOL and got["progress"]["runs_total"] == CELLS * 2
    assert got["progress"]["runs_queued"] == CELLS * 2 and got["progress"]["fraction"] == 0


@pytest.mark.parametrize(
    "body, field, needle",
    [
        (spec(set={"robot.joints": 9}), "set.robot.joints", "8"),
        (spec(set={"haea.bits": 0}), "set.haea.bits", "greater than or equal to 1"),
        (spec(set={"fitness.alpha": 1.5}), "set.fitness.alpha", "less than 1"),
        (spec(bogus=1), "bogus", "Extra inputs are not permitted"),
        (spec(protocol="no-such-protocol"), "protocol", "unknown protocol 'no-such-protocol'"),
        (spec(sweep={"haea.popsize": [5, 10]}), "sweep.haea.popsize", "unknown field"),
        (spec(sweep={"robot.joints": [2, 99]}), "sweep.robot.joints", "less than or equal to 8"),
        # a bad set value beside a sweep of the same group is the set's, not the sweep's (issue 27)
        (spec(sweep={"haea.generations": [1, 2]}, set={"haea.population": 1}), "set.haea.population", "equal to 2"),
        (spec(sweep={"haea.generations": [1, 0]}), "sweep.haea.generations", "(in the cell haea.generations=0)"),
        (spec(protocol="pareto-front", set={"haea.bits": 8}), "haea.bits", "exceeds the limit"),  # Protocol.check
        (spec(set={"robot.joints.x": 1}), "set.robot.joints.x", "unknown field"),
        (spec(runs=0), "runs", "greater than or equal to 1"),
        (spec(runs=1001), "runs", "less than or equal to 1000"),
        (
            spec(
                sweep={
                    "haea.population": list(range(2, 200)),
                    "haea.bits": list(range(1, 17)),
                    "haea.generations": list(range(1, 10)),
                }
            ),
            "sweep",
            "limit 10000",
        ),
    ],
)
def test_invalid_spec_is_422_naming_the_field_and_writes_nothing(empty_api, body, field, needle):
    response = submit(empty_api, body, **{"Idempotency-Key": "k-invalid"})
    assert response.status_code == 422, response.text
    errors = response.json()["detail"]
    assert any(e["field"] == field and needle in e["msg"] for e in errors), errors
    assert all(e["loc"][0] == "body" for e in errors)
    assert empty_api.store.list_experiments()[1] == 0
    assert empty_api.http.get("/experiments").json()["total"] == 0


def test_spec_error_loc_splits_the_set_key(empty_api):
    err = submit(empty_api, spec(set={"robot.joints": 9})).json()["detail"][0]
    assert err["loc"] == ["body", "set", "robot.joints"]
    assert err["msg"].startswith("set.robot.joints: ") and err["type"] == "spec_error"


def test_malformed_json_is_422(empty_api):
    response = empty_api.http.post("/experiments", content=b"{not json", headers={"Content-Type": "application/json"})
    assert response.status_code == 422 and isinstance(response.json()["detail"], list)


def test_idempotency_key_returns_the_same_experiment(api):
    first = submit(api, **{"Idempotency-Key": "abc-123"})
    again = submit(api, **{"Idempotency-Key": "abc-123"})
    assert first.status_code == 202 and again.status_code == 200
    assert first.json()["id"] == again.json()["id"] and again.headers["location"] == first.headers["location"]
    assert api.store.list_experiments()[1] == 1
    conflict = submit(api, spec(runs=3), **{"Idempotency-Key": "abc-123"})
    assert conflict.status_code == 409 and "abc-123" in conflict.json()["detail"]
    other = submit(api, **{"Idempotency-Key": "another"})
    assert other.status_code == 202 and other.json()["id"] != first.json()["id"]


# ------------------------------------------------------------------ reading


E404, R404 = "0123456789ab", "0123456789ab-c0-r0"  # well-formed ids of nothing (tests/core/test_free_text.py: others)


@pytest.mark.parametrize(
    "method, path",
    [
        ("GET", f"/experiments/{E404}"),
        ("GET", f"/experiments/{E404}/results"),
        ("GET", f"/experiments/{E404}/runs"),
        ("POST", f"/experiments/{E404}/cancel"),
        ("GET", f"/runs/{R404}"),
        ("GET", f"/runs/{R404}/weights"),
        ("GET", "/protocols/nope"),
    ],
)
def test_unknown_ids_are_404_json(empty_api, method, path):
    response = empty_api.http.request(method, path)
    assert response.status_code == 404
    assert path.split("/")[2] in response.json()["detail"]


def test_etag_and_if_none_match(api):
    experiment_id = submit(api).json()["id"]
    first = api.http.get(f"/experiments/{experiment_id}")
    etag = first.headers["etag"]
    assert etag == f'"v{first.json()["version"]}"'
    cached = api.http.get(f"/experiments/{experiment_id}", headers={"If-None-Match": etag})
    assert cached.status_code == 304 and cached.headers["etag"] == etag and cached.content == b""
    assert api.http.get(f"/experiments/{experiment_id}", headers={"If-None-Match": f"W/{etag}"}).status_code == 304
    api.store.cancel_experiment(experiment_id)
    changed = api.http.get(f"/experiments/{experiment_id}", headers={"If-None-Match": etag})
    assert changed.status_code == 200 and changed.headers["etag"] != etag
    assert changed.json()["status"] == "cancelled"


def test_long_poll_returns_on_change(api):
    experiment_id = submit(api).json()["id"]
    etag = api.http.get(f"/experiments/{experiment_id}").headers["etag"]
    timer = threading.Timer(0.5, api.store.cancel_experiment, args=(experiment_id,))
    start = time.monotonic()
    timer.start()
    response = api.http.get(f"/experiments/{experiment_id}", params={"wait": 10}, headers={"If-None-Match": etag})
    elapsed = time.monotonic() - start
    timer.join()
    assert response.status_code == 200 and response.json()["status"] == "cancelled"
    assert 0.4 <= elapsed < 5, elapsed


def test_long_poll_times_out_without_blocking_the_server(api):
    experiment_id = submit(api).json()["id"]
    etag = api.http.get(f"/experiments/{experiment_id}").headers["etag"]
    outcome = {}

    def poll() -> None:
        start = time.monotonic()
        with httpx.Client(base_url=api.url, timeout=30) as http:
            outcome["response"] = http.get(
                f"/experiments/{experiment_id}", params={"wait": 1.5}, headers={"If-None-Match": etag}
            )
        outcome["elapsed"] = time.monotonic() - start

    poller = threading.Thread(target=poll)
    poller.start()
    time.sleep(0.3)
    start = time.monotonic()
    assert api.http.get("/healthz").status_code == 200  # the event loop is free meanwhile
    assert time.monotonic() - start < 1.0
    poller.join()
    assert outcome["response"].status_code == 304
    assert 1.4 <= outcome["elapsed"] < 4, outcome["elapsed"]


def test_wait_is_bounded(api):
    experiment_id = submit(api).json()["id"]
    response = api.http.get(f"/experiments/{experiment_id}", params={"wait": 61})
    assert response.status_code == 422 and response.json()["detail"][0]["field"] == "wait"


def test_cancel_a_queued_experiment(api):
    experiment_id = submit(api).json()["id"]
    response = api.http.post(f"/experiments/{experiment_id}/cancel")
    assert response.status_code == 200
    body = response.json()
    assert body["status"] == "cancelled" and body["finished_at"] is not None
    assert body["progress"]["runs_cancelled"] == body["progress"]["runs_done"] == CELLS * 2
    runs = api.http.get(f"/experiments/{experiment_id}/runs").json()["items"]
    assert len(runs) == CELLS * 2 and {r["status"] for r in runs} == {"cancelled"}
    assert api.store.claim_run("w", 30) is None  # nothing left to run
    assert api.http.post(f"/experiments/{experiment_id}/cancel").status_code == 200  # idempotent


def test_list_filter_and_pagination(api):
    ids = [submit(api, spec(name=f"e{i}")).json()["id"] for i in range(5)]
    for experiment_id in ids[:2]:
        api.http.post(f"/experiments/{experiment_id}/cancel")
    page = api.http.get("/experiments", params={"limit": 2}).json()
    assert page["total"] == 5 and page["limit"] == 2 and [i["id"] for i in page["items"]] == ids[::-1][:2]
    last = api.http.get("/experiments", params={"limit": 2, "offset": 4}).json()
    assert [i["id"] for i in last["items"]] == [ids[0]]
    cancelled = api.http.get("/experiments", params={"status": "cancelled"}).json()
    assert cancelled["total"] == 2 and {i["id"] for i in cancelled["items"]} == set(ids[:2])
    queued = api.http.get("/experiments", params={"status": "queued"}).json()
    assert queued["total"] == 3 and queued["items"][0]["name"] == "e4"
    assert api.http.get("/experiments", params={"status": "bogus"}).status_code == 422
    assert api.http.get("/experiments", params={"limit": 0}).status_code == 422


# ------------------------------------------------------------------ results, runs, weights


def test_results_json_and_csv(api):
    experiment_id = submit(api).json()["id"]
    assert api.http.get(f"/experiments/{experiment_id}/results").json()["complete"] is False
    complete_all(api.store)
    info = api.http.get(f"/experiments/{experiment_id}").json()
    assert info["status"] == "succeeded" and info["progress"]["runs_succeeded"] == CELLS * 2

    summary = api.http.get(f"/experiments/{experiment_id}/results").json()
    assert summary["complete"] is True and summary["metrics"] == list(METRICS)
    assert len(summary["rows"]) == CELLS * 2  # one row per cell and target
    row = next(r for r in summary["rows"] if r["cell"] == 1 and r["group"] == {"target": 1})
    stat = row["metrics"][METRICS[0]]
    assert stat["values"] == [11.0, 11.1] and stat["n"] == 2
    assert stat["mean"] == pytest.approx(11.05) and stat["std"] == pytest.approx(0.0707107, rel=1e-5)
    assert row["params"] == PROTOCOLS[PROTOCOL].cells[1] and row["runs"] == 2

    response = api.http.get(f"/experiments/{experiment_id}/results", params={"format": "csv"})
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/csv")
    lines = list(csv.DictReader(io.StringIO(response.text)))
    assert list(lines[0]) == ["cell", "label", "group", "metric", "mean", "std", "n", "values"]
    assert len(lines) == CELLS * 2 * len(METRICS)
    cell1 = [x for x in lines if x["cell"] == "1" and x["metric"] == METRICS[0]]
    assert [float(x["mean"]) for x in cell1] == pytest.approx([10.05, 11.05])  # targets 0 and 1
    assert cell1[1]["n"] == "2" and cell1[1]["label"] == row["label"] and "1" in cell1[1]["group"]
    assert json.loads(cell1[1]["values"]) == [11.0, 11.1]
    assert api.http.get(f"/experiments/{experiment_id}/results", params={"format": "xml"}).status_code == 422

    # cancelling a finished experiment is refused
    assert api.http.post(f"/experiments/{experiment_id}/cancel").status_code == 409


def test_runs_and_weights(api):
    experiment_id = submit(api, spec(runs=1)).json()["id"]
    runs = api.http.get(f"/experiments/{experiment_id}/runs").json()["items"]
    assert [(r["cell_index"], r["run_index"]) for r in runs] == [(c, 0) for c in range(CELLS)]
    first = runs[0]["id"]
    assert api.http.get(f"/runs/{first}").json()["status"] == "queued"
    no_weights = api.http.get(f"/runs/{first}/weights")
    assert no_weights.status_code == 404 and "weights" in no_weights.json()["detail"]

    blob = bytes(range(256)) * 100
    complete_all(api.store, weights=blob)
    detail = api.http.get(f"/runs/{first}").json()
    assert detail["status"] == "succeeded" and detail["metrics"] == {m: 0.0 for m in METRICS}
    assert detail["histories"]["best_fitness"] == [-1.0, -0.5, None]  # NaN is null in JSON
    assert detail["records"]["targets"] == [{"target": 0, "x": 1.5}]
    digest = hashlib.sha256(blob).hexdigest()
    assert detail["artifacts"]["weights"]["sha256"] == digest
    assert detail["artifacts"]["weights"]["format"] == "torch-state-dict"

    response = api.http.get(detail["artifacts"]["weights"]["url"])
    assert response.status_code == 200 and response.content == blob
    assert response.headers["content-type"] == "application/octet-stream"
    assert response.headers["x-content-sha256"] == digest and response.headers["etag"] == f'"{digest}"'
    assert api.http.get(f"/runs/{first}/weights", headers={"If-None-Match": f'"{digest}"'}).status_code == 304
    assert api.http.get(f"/runs/{first}/artifacts/other").status_code == 404

    only_cancelled = api.http.get(f"/experiments/{experiment_id}/runs", params={"status": "cancelled"}).json()["items"]
    assert only_cancelled == []


# ------------------------------------------------------------------ protocols, health, start-up, auth


def test_protocols_with_schemas(empty_api):
    body = empty_api.http.get("/protocols").json()
    by_name = {p["name"]: p for p in body["protocols"]}
    assert set(by_name) == set(PROTOCOLS)
    grid = by_name[PROTOCOL]
    assert grid["metrics"] == list(METRICS) and len(grid["cells"]) == CELLS and grid["group_label"] == "target"
    assert grid["axes"] == ["haea.population", "haea.bits"]
    assert grid["config"]["haea"]["generations"] == 20 and grid["defaults"]["haea.generations"] == 20
    assert grid["description"]
    assert "protocol" in body["schemas"]["experiment_spec"]["properties"]
    assert "haea" in body["schemas"]["run_config"]["properties"]
    schemas = empty_api.http.get("/protocols/schema").json()
    assert schemas == body["schemas"]
    assert empty_api.http.get(f"/protocols/{PROTOCOL}").json() == grid


def test_openapi_documents_the_endpoints(empty_api):
    doc = empty_api.http.get("/openapi.json").json()
    paths = doc["paths"]
    for path in (
        "/experiments",
        "/experiments/{experiment_id}",
        "/experiments/{experiment_id}/results",
        "/experiments/{experiment_id}/runs",
        "/experiments/{experiment_id}/cancel",
        "/runs/{run_id}",
        "/runs/{run_id}/weights",
        "/protocols",
        "/protocols/schema",
        "/healthz",
    ):
        assert path in paths, path
    post = paths["/experiments"]["post"]
    assert {"202", "200", "409", "422"} <= set(post["responses"])
    assert post["requestBody"]["content"]["application/json"]["schema"]["$ref"].endswith("/ExperimentSpec")


def test_healthz(api):
    submit(api)
    body = api.http.get("/healthz").json()
    assert body["status"] == "ok" and body["database"] == {
        "ok": True,
        "revision": migrate.head_revision(),
        "detail": None,
    }
    assert body["queue"] == {"queued": CELLS * 2, "running": 0} and body["workers"] == 0
    api.store.claim_run("worker-a", 30)
    api.store.claim_run("worker-b", 30)
    body = api.http.get("/healthz").json()
    assert body["queue"] == {"queued": CELLS * 2 - 2, "running": 2} and body["workers"] == 2


def test_start_up_refuses_an_unmigrated_database(tmp_path):
    app = create_app(Settings(data_dir=tmp_path / "empty"))

    async def start() -> None:
        async with app.router.lifespan_context(app):
            pass

    with pytest.raises(migrate.SchemaMismatch, match="motionlearn db upgrade"):
        asyncio.run(start())


def test_write_endpoints_need_the_token_when_set(tmp_path, migrated_db, live_server):
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path, api_token="s3cret")) as api:
        refused = submit(api)
        assert refused.status_code == 401 and refused.headers["www-authenticate"] == "Bearer"
        assert submit(api, **{"Authorization": "Bearer wrong"}).status_code == 401
        created = submit(api, **{"Authorization": "Bearer s3cret"})
        assert created.status_code == 202
        assert api.http.get(f"/experiments/{created.json()['id']}").status_code == 200  # reads stay open
        assert api.http.post(f"/experiments/{created.json()['id']}/cancel").status_code == 401


def test_oversized_body_is_413_json(empty_api):
    body = json.dumps(spec(name="x", set={"pad": "y" * (2 << 20)})).encode()
    declared = empty_api.http.post("/experiments", content=body, headers={"Content-Type": "application/json"})
    assert declared.status_code == 413 and "limit" in declared.json()["detail"]
    chunked = empty_api.http.post(
        "/experiments", content=iter([body[:1000], body[1000:]]), headers={"Content-Type": "application/json"}
    )
    assert chunked.status_code == 413 and "limit" in chunked.json()["detail"]


def test_a_locked_database_is_a_503_to_try_again(tmp_path, migrated_db, live_server):
    """A write the database cannot take now (SQLite's lock held past the busy timeout) is a 503 with
    Retry-After, not a 500; nothing was written, and the same request succeeds once the lock is gone."""
    import sqlite3

    from services.store.sqlalchemy_store import SqlAlchemyStore

    path = tmp_path / "motionlearn.sqlite"
    shutil.copy(migrated_db, path)
    store = SqlAlchemyStore(f"sqlite:///{path}", busy_timeout=0.2)
    with live_server(Settings(data_dir=tmp_path), store) as server:
        holder = sqlite3.connect(path, isolation_level=None)
        try:
            holder.execute("BEGIN EXCLUSIVE")
            r = submit(server)
            assert r.status_code == 503 and r.headers["retry-after"] == "1", r.text
            assert "try again" in r.json()["detail"]
            holder.execute("ROLLBACK")
        finally:
            holder.close()
        assert server.http.get("/experiments").json()["total"] == 0
        assert submit(server).status_code == 202


def test_the_api_docs_page_needs_no_network(empty_api):
    """/docs is Swagger UI from the fastapi-offline package's own files (FastAPI's default page loads it from
    a CDN, blank on a machine with no network): the page names only this server's assets, and they are here."""
    page = empty_api.http.get("/docs")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "/docs-assets/swagger-ui-bundle.js" in page.text and "/docs-assets/swagger-ui.css" in page.text
    assert "cdn." not in page.text and "https://" not in page.text.split("<body>")[0]
    for asset in ("swagger-ui-bundle.js", "swagger-ui.css"):
        got = empty_api.http.get(f"/docs-assets/{asset}")
        assert got.status_code == 200 and len(got.content) > 100_000, asset
    assert "/openapi.json" in page.text and empty_api.http.get("/openapi.json").status_code == 200
    redoc = empty_api.http.get("/redoc")
    assert redoc.status_code == 200 and "/docs-assets/redoc.standalone.js" in redoc.text
    assert "https://" not in redoc.text and empty_api.http.get("/docs-assets/redoc.standalone.js").status_code == 200
