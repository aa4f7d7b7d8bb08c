"""The OpenAPI document matches the server: its shape, schemathesis' checks, and a generated client.

- The document (services/api/openapi.py) as built for three configurations: security only where the
  token is checked, the status codes of the shared parts, one ``Status`` enum, a ``ProtocolName`` enum,
  short operation ids, no nullable parameter, CSV as an operation of its own.
- schemathesis (its CLI, every check, a bounded number of cases, fixed seed) against a live
  ``motionlearn api`` on a real SQLite file: without a token, and with a token and protected reads
  (tests/services/api/openapi/schemathesis.toml and the hook beside it). 0 failures.
- openapi-python-client generates a client from the live document of ``motionlearn serve``; the test
  drives submit -> poll -> results (JSON and CSV) through it.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from motionlearn.study.protocols.registry import PROTOCOLS
from services.api.app import create_app
from services.serve_process import free_port, serve_process
from services.settings import Settings

ROOT = Path(__file__).resolve().parents[3]
HERE = Path(__file__).resolve().parent / "openapi"
BIN = Path(sys.executable).parent
TOKEN = "openapi-test-token-5f2a"
STATUSES = ["queued", "running", "succeeded", "failed", "cancelled"]
OPERATIONS = {
    "create_experiment",
    "list_experiments",
    "get_experiment",
    "get_results",
    "get_results_csv",
    "list_runs",
    "cancel_experiment",
    "get_run",
    "get_weights",
    "get_artifact",
    "post_trajectory",
    "get_trajectory",
    "list_protocols",
    "get_schemas",
    "get_protocol",
    "healthz",
    "update_experiment",
    "estimate_experiment",
    "compare",
    "import_experiment",
    "export_experiment",
    "export_experiments",
    "get_across",
}
WRITES = {
    "create_experiment",
    "cancel_experiment",
    "update_experiment",
    "import_experiment",
}  # estimate writes nothing: a read


def document(**settings) -> dict:
    return create_app(Settings(data_dir="/nonexistent", **settings)).openapi()


def operations(doc: dict):
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            yield path, method, op


def walk(node, path=()):
    """Every (path, dict) in a JSON document."""
    if isinstance(node, dict):
        yield path, node
        for key, value in node.items():
            yield from walk(value, (*path, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from walk(value, (*path, i))


def test_security_is_stated_per_operation_and_only_where_the_token_is_checked():
    open_doc = document()
    assert "securitySchemes" not in open_doc["components"]
    assert "no API token configured" in open_doc["info"]["description"]
    for _, _, op in operations(open_doc):
        assert op["security"] == [] and "401" not in op["responses"], op["operationId"]

    writes_doc = document(api_token=TOKEN)
    for _, _, op in operations(writes_doc):
        protected = op["operationId"] in WRITES
        assert op["security"] == ([{"bearer": []}] if protected else []), op["operationId"]
        assert ("401" in op["responses"]) == protected, op["operationId"]
    assert writes_doc["components"]["securitySchemes"]["bearer"] == {
        "type": "http",
        "scheme": "bearer",
        "description": writes_doc["components"]["securitySchemes"]["bearer"]["description"],
    }

    reads_doc = document(api_token=TOKEN, protect_reads=True)
    for _, _, op in operations(reads_doc):
        protected = op["operationId"] != "healthz"
        assert bool(op["security"]) == protected and ("401" in op["responses"]) == protected, op["operationId"]


def test_status_codes_names_and_parameters():
    doc = document(api_token=TOKEN)
    ids = [op["operationId"] for _, _, op in operations(doc)]
    assert set(ids) == OPERATIONS and len(ids) == len(set(ids))
    assert all(len(i) <= 20 and i.isidentifier() for i in ids)
    schemas = doc["components"]["schemas"]
    error, problems = {"$ref": "#/components/schemas/ErrorOut"}, {"$ref": "#/components/schemas/ValidationProblems"}
    for path, method, op in operations(doc):
        responses, params = op["responses"], op.get("parameters", [])
        if any(p["in"] == "path" for p in params):
            assert responses["404"]["content"]["application/json"]["schema"] == error, path
        if "requestBody" in op:
            assert responses["413"]["content"]["application/json"]["schema"] == error, path
            assert responses["422"]["content"]["application/json"]["schema"] == problems, path
        for code, response in responses.items():
            if code not in ("304",):
                assert response.get("content"), (path, method, code)
        for param in params:  # an HTTP parameter is absent or a value: never null
            assert "null" not in json.dumps(param["schema"]), (path, param)
    # one status enum, referenced wherever a status is
    enums = [(p, n["enum"]) for p, n in walk(doc) if "enum" in n and sorted(n["enum"]) == sorted(STATUSES)]
    assert enums == [(("components", "schemas", "Status"), STATUSES)]
    for model in ("ExperimentOut", "RunOut", "ExperimentCreated", "ExperimentResults"):
        assert schemas[model]["properties"]["status"] == {"$ref": "#/components/schemas/Status"}, model
    assert schemas["ProtocolName"]["enum"] == sorted(PROTOCOLS)
    assert schemas["ExperimentSpec"]["properties"]["protocol"] == {"$ref": "#/components/schemas/ProtocolName"}
    assert not [k for k in schemas if k.endswith(("-Input", "-Output"))]
    # set / sweep say which paths exist; no anonymous free-form object stays in a model's properties
    assert schemas["FieldValues"]["additionalProperties"] is False
    assert schemas["FieldValues"]["properties"]["robot.joints"]["maximum"] == 8
    for name, schema in schemas.items():
        for prop, sub in schema.get("properties", {}).items():
            inner = [o for o in sub.get("anyOf", [sub]) if o != {"type": "null"}]
            for option in inner:
                option = option.get("items", option) if option.get("type") == "array" else option
                assert not (option.get("type") == "object" and "$ref" not in option), (name, prop)
    # bounds are JSON Schema's keywords: pydantic's own (ge, lt, ...) in a schema are bounds no client sees
    pydantic_words = {"ge", "gt", "le", "lt", "min_length", "max_length", "multiple_of", "allow_inf_nan"}
    leaked = [(p, sorted(pydantic_words & set(n))) for p, n in walk(doc) if "type" in n and pydantic_words & set(n)]
    assert not leaked, leaked
    # CSV is an operation of its own, JSON the other's only content
    results = doc["paths"]["/experiments/{experiment_id}/results"]["get"]["responses"]["200"]["content"]
    csv = doc["paths"]["/experiments/{experiment_id}/results.csv"]["get"]["responses"]["200"]["content"]
    assert list(results) == ["application/json"] and list(csv) == ["text/csv"]


def test_the_document_states_the_bounds_and_lists_the_rules_beyond_them():
    """Issue 28: the bounds schemathesis found unstated, and x-motionlearn-rules on each operation that has rules
    JSON Schema cannot state (named in its description too)."""
    doc = document()
    schemas = doc["components"]["schemas"]
    ops = {op["operationId"]: op for _, _, op in operations(doc)}
    [ids] = [p for p in ops["compare"]["parameters"] if p["name"] == "ids"]
    assert ids["schema"]["uniqueItems"] is True and ids["schema"]["minItems"] == 2
    assert (ids["style"], ids["explode"]) == ("form", False)
    assert all(axis["uniqueItems"] for axis in schemas["FieldSweep"]["properties"].values())
    lengths = schemas["FieldValues"]["properties"]["robot.link_lengths"]
    assert "minItems" in json.dumps(lengths) and '"maximum": 10000' in json.dumps(lengths)
    assert schemas["FieldValues"]["properties"]["controller.gain"]["maximum"] == 100
    request = schemas["TrajectoryRequest"]
    assert "not" in request and '"maximum": 1000000.0' in json.dumps(request["properties"]["target"])
    assert '"maxItems": 8' in json.dumps(request["properties"]["start_deg"])
    for op_id in ("create_experiment", "estimate_experiment", "post_trajectory", "get_trajectory"):
        rules = ops[op_id]["x-motionlearn-rules"]
        assert rules and all({"id", "fields", "rule"} <= set(r) for r in rules), op_id
        assert all(r["id"] in ops[op_id]["description"] for r in rules), op_id
    assert "x-motionlearn-rules" not in ops["compare"]
    for _, _, op in operations(doc):
        if "requestBody" in op:
            assert op["responses"]["415"]["content"]["application/json"]["schema"] == {
                "$ref": "#/components/schemas/ErrorOut"
            }, op["operationId"]


def test_allow_lists_every_method_of_a_path(tmp_path, migrated_db, live_server):
    shutil.copy(migrated_db, tmp_path / "motionlearn.sqlite")
    with live_server(Settings(data_dir=tmp_path)) as api:
        options = api.http.options("/runs/0123456789ab-c0-r0/trajectory")
        assert options.status_code == 204 and options.headers["allow"] == "GET, POST, OPTIONS"
        patch = api.http.patch("/runs/0123456789ab-c0-r0/trajectory")
        assert patch.status_code == 405 and patch.headers["allow"] == "GET, POST, OPTIONS"
        assert api.http.delete("/experiments").headers["allow"] == "GET, POST, OPTIONS"
        assert api.http.options("/healthz").headers["allow"] == "GET, OPTIONS"
        assert api.http.options("/experiments/0123456789ab").headers["allow"] == "GET, PATCH, OPTIONS"
        # /experiments/estimate is an operation, not an experiment's id: other methods are 405, never 404
        for method in ("GET", "PATCH", "DELETE"):
            r = api.http.request(method, "/experiments/estimate", json={"name": "x"})
            assert r.status_code == 405 and r.headers["allow"] == "POST, OPTIONS", (method, r.text)
        assert api.http.options("/experiments/estimate").headers["allow"] == "POST, OPTIONS"


# ------------------------------------------------------------------ schemathesis against a live server


def _api_process(folder: Path, env: dict[str, str]):
    from services.store.migrate import upgrade

    folder.mkdir(parents=True, exist_ok=True)
    upgrade(f"sqlite:///{folder / 'motionlearn.sqlite'}")
    port = free_port()
    log = (folder / "api.log").open("w")
    base = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONLEARN_")}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli.main",
            "api",
            "--data-dir",
            str(folder),
            "--port",
            str(port),
            "--log-level",
            "warning",
        ],
        env={**base, "PYTHONPATH": str(ROOT), **env},
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, (folder / "api.log").read_text()
        try:
            if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline
        time.sleep(0.2)


CASES = int(os.environ.get("MOTIONLEARN_SCHEMATHESIS_CASES", "5"))


@pytest.mark.slow
@pytest.mark.parametrize("secured", [False, True], ids=["no-token", "token-and-protected-reads"])
def test_schemathesis_finds_no_failure(tmp_path, secured):
    """Every schemathesis check (the custom one of tests/services/api/openapi included), CASES cases per operation and
    phase, seed 1: 0 failures, 0 errors."""
    env = {"MOTIONLEARN_MAX_WAIT_SECONDS": "1"}  # the document says so; long-polls stay short
    if secured:
        env.update(MOTIONLEARN_API_TOKEN=TOKEN, MOTIONLEARN_PROTECT_READS="true")
    proc, url = _api_process(tmp_path / "data", env)
    try:
        argv = [
            str(BIN / "st"),
            "--config-file",
            str(HERE / "schemathesis.toml"),
            "--no-color",
            "run",
            f"{url}/openapi.json",
            "--checks",
            "all",
            "-n",
            str(CASES),
            "--seed",
            "1",
            "--workers",
            "1",
            "--request-timeout",
            "20",
            "--no-shrink",
        ]
        if secured:
            argv += ["-H", f"Authorization: Bearer {TOKEN}"]
        done = subprocess.run(
            argv, env={**os.environ, "PYTHONPATH": str(HERE)}, capture_output=True, text=True, timeout=600, cwd=tmp_path
        )
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
    out = done.stdout + done.stderr
    assert done.returncode == 0, out[-6000:]
    assert "Test cases:" in out and " failed" not in out.split("Test cases:")[-1], out[-3000:]
    log = (tmp_path / "data" / "api.log").read_text()
    assert "Traceback" not in log, log[-3000:]


# ------------------------------------------------------------------ a generated client


GENERATOR = os.environ.get("MOTIONLEARN_OPENAPI_GENERATOR") or str(ROOT / ".venv/gen/bin/openapi-python-client")
"""openapi-python-client lives in a venv of its own (the Makefile's .venv/gen: it pins typer<0.28)."""


@pytest.mark.slow
def test_a_generated_client_submits_polls_and_reads_results(tmp_path):
    """openapi-python-client on the live document; submit -> poll -> results (JSON and CSV) through its code."""
    if not Path(GENERATOR).exists():
        pytest.skip(f"no {GENERATOR}: `make setup` installs openapi-python-client there")
    with serve_process(tmp_path / "serve", num_cpus=1) as served:
        (tmp_path / "openapi.json").write_text(httpx.get(f"{served.url}/openapi.json").text)
        (tmp_path / "config.yaml").write_text("package_name_override: mlclient\npost_hooks: []\n")
        generated = subprocess.run(
            [
                GENERATOR,
                "generate",
                "--path",
                "openapi.json",
                "--config",
                "config.yaml",
                "--meta",
                "none",
                "--output-path",
                "mlclient",
            ],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert generated.returncode == 0, generated.stdout + generated.stderr
        sys.path.insert(0, str(tmp_path))
        try:
            client_module = importlib.import_module("mlclient")
            from mlclient.api.experiments import create_experiment, get_experiment, get_results, get_results_csv
            from mlclient.models import ExperimentCreated, ExperimentOut, ExperimentResults, ExperimentSpec, Status

            client = client_module.Client(
                base_url=served.url, raise_on_unexpected_status=True, timeout=httpx.Timeout(60)
            )
            spec = ExperimentSpec.from_dict(
                {
                    "protocol": "haea-grid",
                    "runs": 1,
                    "seed": 4,
                    "set": {"haea.generations": 3},
                    "name": "generated client",
                }
            )
            created = create_experiment.sync(client=client, body=spec)
            assert isinstance(created, ExperimentCreated) and created.status == Status.QUEUED
            deadline = time.monotonic() + 240
            while True:
                info = get_experiment.sync(created.id, client=client, wait=1)  # no If-None-Match: no header sent
                assert isinstance(info, ExperimentOut)
                if info.status in (Status.SUCCEEDED, Status.FAILED, Status.CANCELLED):
                    break
                assert time.monotonic() < deadline, info
            assert info.status == Status.SUCCEEDED and info.name == "generated client"
            results = get_results.sync(created.id, client=client)
            assert isinstance(results, ExperimentResults) and results.complete and results.rows
            served_json = httpx.get(f"{served.url}/experiments/{created.id}/results").json()
            assert results.to_dict() == served_json
            csv = get_results_csv.sync(created.id, client=client)
            assert isinstance(csv, str) and csv.splitlines()[0] == "cell,label,group,metric,mean,std,n,values"
            assert len(csv.splitlines()) == 1 + sum(len(r["metrics"]) for r in served_json["rows"])
        finally:
            sys.path.remove(str(tmp_path))
            for name in [m for m in sys.modules if m == "mlclient" or m.startswith("mlclient.")]:
                del sys.modules[name]
