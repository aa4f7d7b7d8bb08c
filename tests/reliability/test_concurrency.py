"""200 concurrent pollers against one `motionlearn api` while a `motionlearn worker` writes results to the
same SQLite file: no "database is locked" (in answers or in either server's log), no failed request;
the latency of the plain status reads is recorded (p50 / p99).

150 clients poll GET /experiments/{id} once a second (a dashboard: request, answer, 1 s pause); 50 long-poll
it (?wait=2 with the last ETag, 200 or 304, again at once). Without the pause the clients only measure the
server's saturation: one status read costs the API ~6 ms of CPU, so 200 clients in a closed loop on two
shared cores queue for seconds (latency = clients / throughput); docs/reliability.md has both figures.
"""

from __future__ import annotations

import asyncio
import os
import random
import time

import httpx

import reliability_harness as rh

POLLERS, LONG_POLLERS = 150, 50
SECONDS = 10.0
THINK = 1.0  # seconds a dashboard poller waits between two reads


async def _poll(url: str, ids: list[str], seconds: float) -> dict:
    latencies: list[float] = []
    long_latencies: list[float] = []
    answered: set[int] = set()
    failures: list[str] = []
    statuses: dict[int, int] = {}
    deadline = time.monotonic() + seconds
    # keep-alive shorter than uvicorn's 5 s: a connection the server is closing is never reused (that race is
    # the client's to avoid; with httpx's default 5 s expiry a few requests here failed with "Server disconnected")
    limits = httpx.Limits(
        max_connections=POLLERS + LONG_POLLERS + 10,
        max_keepalive_connections=POLLERS + LONG_POLLERS,
        keepalive_expiry=2.0,
    )
    async with httpx.AsyncClient(base_url=url, timeout=httpx.Timeout(60.0), limits=limits) as http:

        async def plain(n: int) -> None:
            rng = random.Random(n)
            reads = 0
            # until the deadline, and at least twice each: "served repeatedly" is then a property of the server
            # (liveness), not of how fast this machine's other load lets it answer (a throughput figure: recorded)
            while time.monotonic() < deadline or reads < 2:
                t0 = time.monotonic()
                try:
                    response = await http.get(f"/experiments/{rng.choice(ids)}")
                except httpx.HTTPError as exc:
                    failures.append(f"plain: {type(exc).__name__}: {exc}")
                    if time.monotonic() >= deadline:
                        break  # a failure is asserted on; past the deadline, do not retry it forever
                    continue
                latencies.append(time.monotonic() - t0)
                reads += 1
                answered.add(n)
                statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
                if response.status_code != 200 or "locked" in response.text:
                    failures.append(f"plain: {response.status_code} {response.text[:200]}")
                await asyncio.sleep(THINK * rng.uniform(0.8, 1.2))

        async def long(n: int) -> None:
            experiment_id = ids[n % len(ids)]
            etag = None
            while time.monotonic() < deadline:
                t0 = time.monotonic()
                headers = {"If-None-Match": etag} if etag else {}
                try:
                    response = await http.get(f"/experiments/{experiment_id}", params={"wait": 2}, headers=headers)
                except httpx.HTTPError as exc:
                    failures.append(f"long: {type(exc).__name__}: {exc}")
                    continue
                long_latencies.append(time.monotonic() - t0)
                answered.add(POLLERS + n)
                statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
                if response.status_code not in (200, 304):
                    failures.append(f"long: {response.status_code} {response.text[:200]}")
                etag = response.headers.get("etag", etag)

        await asyncio.gather(*[plain(n) for n in range(POLLERS)], *[long(n) for n in range(LONG_POLLERS)])
    return {
        "latencies": latencies,
        "long_latencies": long_latencies,
        "failures": failures,
        "statuses": statuses,
        "answered": len(answered),
    }


def _cpu_seconds(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_200_pollers_and_a_writing_worker_on_one_sqlite_file(make_service, ray_head):
    # the worker writes as fast as it can: _test-compute runs take microseconds (claim, result, commit)
    service = make_service("pollers", ray_address=ray_head.address, extra_protocols="tests.worker_protocols")
    service.start_api()
    ids = [service.submit({"protocol": "_test-compute", "runs": 400, "seed": s}) for s in range(3)]  # 2400 runs
    worker = service.start_worker()
    rh.wait_until(
        lambda: service.sql("SELECT count(*) FROM runs WHERE status = 'succeeded'")[0][0] > 0,
        120,
        what="the worker to write its first result",
    )
    done_before = service.sql("SELECT count(*) FROM runs WHERE status = 'succeeded'")[0][0]
    api_cpu = _cpu_seconds(service.procs[0].pid)
    load = os.getloadavg()[0]
    started = time.monotonic()
    outcome = asyncio.run(_poll(service.url, ids, SECONDS))
    elapsed = time.monotonic() - started
    api_cpu = _cpu_seconds(service.procs[0].pid) - api_cpu
    done_after = service.sql("SELECT count(*) FROM runs WHERE status = 'succeeded'")[0][0]
    writes = service.sql("SELECT count(*) FROM runs WHERE status != 'queued'")[0][0]
    worker.stop()
    logs = service.logs()
    lat = outcome["latencies"]
    figures = dict(
        pollers=POLLERS + LONG_POLLERS,
        long_pollers=LONG_POLLERS,
        think_seconds=THINK,
        seconds=round(elapsed, 1),
        requests=len(lat) + len(outcome["long_latencies"]),
        failed=len(outcome["failures"]),
        statuses=outcome["statuses"],
        p50_ms=round(rh.percentile(lat, 0.5) * 1000, 1),
        p99_ms=round(rh.percentile(lat, 0.99) * 1000, 1),
        max_ms=round(max(lat) * 1000, 1),
        long_poll_p50_ms=round(rh.percentile(outcome["long_latencies"], 0.5) * 1000),
        runs_completed_meanwhile=done_after - done_before,
        runs_touched=writes,
        api_cpu_ms_per_request=round(api_cpu * 1000 / max(1, len(lat) + len(outcome["long_latencies"])), 1),
        api_cpu_share=round(api_cpu / elapsed, 2),
        load_average=round(load, 1),
        database_locked_in_logs=logs.count("database is locked"),
        tracebacks_in_logs=logs.count("Traceback"),
    )
    rh.record("pollers", **figures)
    assert not outcome["failures"], outcome["failures"][:5]
    assert figures["database_locked_in_logs"] == 0 and figures["tracebacks_in_logs"] == 0
    assert figures["runs_completed_meanwhile"] > 0  # the worker kept writing under the load
    assert outcome["answered"] == POLLERS + LONG_POLLERS  # every client was served, repeatedly
    assert len(lat) >= 2 * POLLERS
    rh.assert_consistent(service.db_path)
