"""Authentication of a real `motionlearn api` process (tests/services/api/test_api.py covers the token on writes in-process):

- with MOTIONLEARN_API_TOKEN and MOTIONLEARN_PROTECT_READS, every documented operation but /healthz answers
  401 without the right token, before it looks anything up (so ids cannot be probed), and works with it;
- the comparison is constant-time (``hmac.compare_digest``), and odd tokens (other lengths, other
  schemes, bytes that are not ASCII) are a 401, never a 500;
- the token never appears in the logs, even at debug level, whatever the requests carried;
- by default the API binds 127.0.0.1 (checked on the socket itself) and says so at start-up.
"""

from __future__ import annotations

import hmac
import inspect
import os
import secrets

import httpx

import reliability_harness as rh

DOCUMENTED_OPEN = {"/healthz"}


def _fill(path: str) -> str:
    return (
        path.replace("{experiment_id}", "0123456789ab")
        .replace("{run_id}", "0123456789ab-c0-r0")
        .replace("{name}", "haea-grid")
    )


def test_token_required_everywhere_constant_time_and_never_logged(make_service):
    token = secrets.token_urlsafe(24)
    service = make_service("auth", api_token=token, protect_reads="true")
    api = service.start_api("--log-level", "debug")
    good = {"Authorization": f"Bearer {token}"}
    wrong = [
        {},
        {"Authorization": "Bearer"},
        {"Authorization": f"Bearer {token[:-1]}"},
        {"Authorization": f"Bearer {token}x"},
        {"Authorization": f"Basic {token}"},
        {"Authorization": token},
        {"Authorization": b"Bearer \xc3\xbc\xff"},
    ]
    refused = allowed = 0
    with httpx.Client(base_url=service.url, timeout=30) as http:
        operations = [
            (method.upper(), path)
            for path, item in http.get("/openapi.json").json()["paths"].items()
            for method in item
        ]
        assert len(operations) >= 10
        for method, path in operations:
            if path in DOCUMENTED_OPEN:
                assert http.request(method, path).status_code == 200
                continue
            for headers in wrong:
                response = http.request(
                    method,
                    _fill(path),
                    headers=headers,
                    json={"protocol": "haea-grid", "runs": 1} if method == "POST" else None,
                )
                assert response.status_code == 401, (method, path, headers, response.text)
                assert response.headers["www-authenticate"] == "Bearer"
                assert token not in response.text
                refused += 1
            response = http.request(
                method,
                _fill(path),
                headers=good,
                json={"protocol": "haea-grid", "runs": 1} if method == "POST" else None,
            )
            assert response.status_code != 401, (method, path)
            allowed += 1
        created = http.post("/experiments", json={"protocol": "haea-grid", "runs": 1}, headers=good)
        assert created.status_code == 202
        assert http.get(f"/experiments/{created.json()['id']}", headers=good).status_code == 200
        assert http.get(f"/experiments/{created.json()['id']}").status_code == 401
        bad = http.post("/experiments", json={"protocol": "haea-grid", "runs": 0, "name": "x"}, headers=good)
        assert bad.status_code == 422
    api.stop()

    from services.api import deps

    assert "compare_digest" in inspect.getsource(deps._check_token)
    assert secrets.compare_digest is hmac.compare_digest  # the same C function: time independent of the content
    log = service.logs("api")
    assert log.count(" 401 ") >= refused  # the access log recorded every refused request (at debug level)
    assert token not in log
    from services.settings import Settings

    assert token not in repr(Settings(api_token=token)) and token not in str(Settings(api_token=token))
    rh.record("auth", operations=len(operations), refused_401=refused, allowed=allowed, token_in_logs=log.count(token))


def test_the_api_binds_loopback_by_default_and_says_so(make_service):
    service = make_service("bind")
    api = service.start_api()
    port_hex = f"{service.port:04X}"
    listening = [
        line.split()[1]
        for line in open("/proc/net/tcp").read().splitlines()[1:]
        if line.split()[1].endswith(f":{port_hex}") and line.split()[3] == "0A"
    ]
    assert listening == [f"0100007F:{port_hex}"], listening  # 127.0.0.1 only, not 0.0.0.0
    if os.path.exists("/proc/net/tcp6"):  # and nothing on IPv6 either
        assert not [
            line
            for line in open("/proc/net/tcp6").read().splitlines()[1:]
            if line.split()[1].endswith(f":{port_hex}") and line.split()[3] == "0A"
        ]
    log = api.log()
    assert f"listening on http://127.0.0.1:{service.port}" in log
    assert "binds 127.0.0.1 by default: only this machine can connect" in log
