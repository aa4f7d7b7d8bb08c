"""Bad input: property-based fuzzing of a live server (`motionlearn api` on a real SQLite file, no worker)
against its own OpenAPI schema, with Schemathesis.

Every operation of /openapi.json gets generated requests, valid ("positive") and schema-violating
("negative"), and every answer is checked: no server error (5xx), a documented status code, content
type, headers and a body matching the response schema, and (negative requests) a rejection. On top,
experiment specs are generated from the registry's protocols and the RunConfig field paths, with
mutations (unknown fields, values out of range, wrong types, huge sweeps, absurd budgets), to reach
the planning, limit and estimate code behind POST /experiments; and raw bodies (not JSON, not UTF-8,
NaN, deep nesting, wrong content type) go through httpx directly.

The server runs hardened (API token, reads protected); every request carries the right token, so
the fuzzing reaches the handlers. Generation is derandomized (the same cases each run);
MOTIONLEARN_FUZZ_EXAMPLES=N raises the examples per operation and mode (default 45).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter

import httpx
import pytest

import reliability_harness as rh

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.errors import FailureGroup  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

TOKEN = "fuzz-token-8b1c0e"
EXAMPLES = int(os.environ.get("MOTIONLEARN_FUZZ_EXAMPLES", "45"))
SPEC_EXAMPLES = 8 * EXAMPLES
RESPONSE_CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]


def _leaf_paths() -> list[str]:
    from motionlearn.core.spec import RunConfig

    out = []

    def walk(model, prefix: str) -> None:
        for name, info in model.model_fields.items():
            annotation = info.annotation
            if isinstance(annotation, type) and hasattr(annotation, "model_fields"):
                walk(annotation, f"{prefix}{name}.")
            else:
                out.append(f"{prefix}{name}")

    walk(RunConfig, "")
    return out


def spec_bodies():
    """Experiment specs near the valid ones: real protocols and field paths, mutated values and shapes."""
    from motionlearn.study.protocols.registry import PROTOCOLS

    paths = _leaf_paths() + ["robot", "haea.popsize", "robot.joints.x", "", "set"]
    value = st.one_of(
        st.integers(-3, 40),
        st.integers(-(2**70), 2**70),
        st.floats(-1e12, 1e12, allow_nan=False),
        st.sampled_from([0, 1, 2, 8, 9, 255, 256, 10_000, 100_000, 10_000_000, 0.5, 1e-300, 1e308]),
        st.text(max_size=12),
        st.none(),
        st.booleans(),
        st.lists(st.integers(-2, 300), max_size=4),
        st.dictionaries(st.sampled_from(["num", "a1", "a0", "x"]), st.floats(-10, 10, allow_nan=False), max_size=3),
    )
    body = st.fixed_dictionaries(
        {"protocol": st.sampled_from(sorted(PROTOCOLS) + ["no-such-protocol", ""])},
        optional={
            "runs": st.one_of(st.integers(-2, 40), st.sampled_from([1000, 1001, 2**63])),
            "seed": st.one_of(st.integers(0, 2**63 + 5), st.integers(-5, -1)),
            "set": st.dictionaries(st.sampled_from(paths), value, max_size=4),
            "sweep": st.dictionaries(st.sampled_from(paths), st.lists(value, min_size=0, max_size=7), max_size=3),
            "name": st.one_of(st.none(), st.text(max_size=250)),
            "extra": st.integers(),
        },
    )
    return body


RAW_BODIES = [
    (b"", "application/json"),
    (b"{", "application/json"),
    (b"\xfe\xff\x00{}", "application/json"),
    (b'{"protocol": "haea-grid", "runs": NaN}', "application/json"),
    (b'{"protocol": "haea-grid", "seed": Infinity}', "application/json"),
    (b"[" * 10_000 + b"]" * 10_000, "application/json"),
    (b'{"protocol": "haea-grid", "set": {"haea.population": 1e400}}', "application/json"),
    (b'{"protocol": "haea-grid", "runs": 1' + b"0" * 5000 + b"}", "application/json"),
    (b"protocol=haea-grid", "application/x-www-form-urlencoded"),
    (b"<xml/>", "text/xml"),
    (json.dumps({"protocol": "haea-grid", "name": "x" * 1_100_000}).encode(), "application/json"),
]


@pytest.mark.slow
def test_fuzz_the_live_api_against_its_openapi_schema(make_service):
    service = make_service("fuzz", api_token=TOKEN, protect_reads="true")
    service.start_api()
    auth = {"Authorization": f"Bearer {TOKEN}"}
    schema = schemathesis.openapi.from_url(f"{service.url}/openapi.json", headers=auth)
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 10
    started = time.monotonic()
    statuses: Counter = Counter()
    failures: list[str] = []
    server_errors = 0
    import requests

    session = requests.Session()

    def check(case, mode_checks) -> None:
        nonlocal server_errors
        response = case.call(base_url=service.url, session=session, headers=auth, timeout=60)
        statuses[response.status_code] += 1
        server_errors += response.status_code >= 500
        try:
            case.validate_response(response, checks=mode_checks, headers=auth)
        except FailureGroup as group:
            for failure in group.exceptions:
                failures.append(
                    f"{case.operation.label} {response.status_code} {failure.title}: "
                    f"{case.as_curl_command(headers=auth)[:300]} -> {response.text[:200]}"
                )

    fuzz = settings(
        max_examples=EXAMPLES,
        deadline=None,
        database=None,
        derandomize=True,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    for operation in operations:
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            mode_checks = RESPONSE_CHECKS + ([negative_data_rejection] if mode == GenerationMode.NEGATIVE else [])
            strategy = operation.as_strategy(generation_mode=mode, headers=auth)

            @fuzz
            @given(case=strategy)
            def run(case):
                check(case, mode_checks)

            try:
                run()
            except Exception as exc:  # an operation with nothing to negate (no parameters)
                if "Unsatisfiable" not in type(exc).__name__:
                    raise

    post = next(op for op in operations if op.method.upper() == "POST" and op.path == "/experiments")

    @settings(
        max_examples=SPEC_EXAMPLES,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=list(HealthCheck),
    )
    @given(body=spec_bodies())
    def run_specs(body):
        check(post.Case(body=body, media_type="application/json", headers=auth), RESPONSE_CHECKS)

    run_specs()
    schemathesis_requests = sum(statuses.values())

    raw = Counter()
    with httpx.Client(base_url=service.url, timeout=60, headers=auth) as http:
        for content, content_type in RAW_BODIES:
            response = http.post("/experiments", content=content, headers={"Content-Type": content_type})
            raw[response.status_code] += 1
            # a body not sent as JSON is a 415 saying what to send (issue 28); a JSON one too large a 413, else 422
            expected = (415,) if "json" not in content_type else (413, 422)
            assert response.status_code in expected, (content[:80], response.status_code, response.text[:200])
            assert "detail" in response.json()
    elapsed = time.monotonic() - started
    log = service.logs("api")
    rh.assert_consistent(service.db_path)
    rh.record(
        "fuzz",
        requests=schemathesis_requests + sum(raw.values()),
        operations=len(operations),
        server_errors=server_errors,
        schema_violations=len(failures),
        statuses=dict(sorted(statuses.items())),
        raw_bodies=dict(raw),
        seconds=round(elapsed, 1),
        tracebacks_in_log=log.count("Traceback"),
    )
    assert server_errors == 0 and "Traceback" not in log, failures[:5]
    assert not failures, "\n".join(failures[:10])
    assert schemathesis_requests >= 1000
