"""The service against the library, 1 against 2 Ray CPUs, and status polling under load.

Run: ``.venv/bin/python -m bench.service [--runs 30] [--pollers 200] [--poll-interval 1] [--poll-seconds 10]
[--repeats 1] [--json]``. Not a test: it prints a table and ``main()`` returns the figures as a dict.

The experiment: ``haea-convergence`` with ``haea.evaluation = simulate`` (one cell; every candidate is
simulated, so a run takes about 0.5-1 s here), ``runs`` repetitions, seed 1. The service is the embedded
``motionlearn serve`` (API + queue worker + local Ray + SQLite in a temporary folder) in a subprocess
on a free loopback port, with its default queue settings; its time for an experiment is from the POST
to the long-poll (``?wait=`` + ETag) that shows it finished, on a warm service (a short warm-up
experiment first: Ray's worker processes have imported the science).

(a) overhead: the same spec through the service (``--num-cpus C``) and as ``run_experiment(spec,
    workers=C)`` in this process (C = the machine's cores, 2 here; the pool's start-up is part of a
    library call). Goal: at most 10 %. The served summary is checked to equal the library's.
(b) scaling: the same experiment on a service started with ``--num-cpus 1``. Goal: at least 1.8x.
    Both services are up for the whole benchmark (idle in turn) and the three timings are taken in
    turns, ``repeats`` times, so that each sees the load of the same minutes; the best of each counts.
(c) polling: ``pollers`` clients (each an httpx.AsyncClient with one keep-alive connection, all in one
    event loop of this process) each GET /experiments/{id} every ``poll_interval`` seconds (staggered
    starts) for ``poll_seconds``, while the runs of another experiment execute; per-request latency
    p50 / p90 / p99 / max, errors (non-200 or transport errors), and the CPU time the client and the
    server process spent per request. Goal: p99 < 20 ms, no errors. Measured twice: on the service
    with C Ray CPUs (every core busy with runs: the API, its queue worker thread and the pollers share
    the cores with them) and (c') on the 1-CPU service (one core left to the API and the pollers).
    The remaining runs of the polled experiment are cancelled afterwards.

On 2 cores the benchmark competes with itself (the pollers, the server, Ray's workers) and with
whatever else runs on the machine: the load average is recorded with the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import os
import random
import shutil
import statistics
import tempfile
import time
import uuid
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, Iterator

import httpx

from motionlearn.study.runner import run_experiment
from motionlearn.core.spec import ExperimentSpec
from services.api.schemas import finite
from services.serve_process import serve_process

TERMINAL = ("succeeded", "failed", "cancelled")
SET = {"haea.evaluation": "simulate"}
PROTOCOL = "haea-convergence"
GOALS = {"overhead_percent_max": 10.0, "speedup_min": 1.8, "p99_ms_max": 20.0}


def spec_document(runs: int, seed: int = 1, sets: dict[str, Any] | None = None) -> dict[str, Any]:
    """The benchmark's experiment; ``sets`` on top of ``SET`` (``python -m bench --quick``: fewer generations)."""
    return {"protocol": PROTOCOL, "runs": runs, "seed": seed, "set": {**SET, **(sets or {})}}


def _load() -> float:
    return round(os.getloadavg()[0], 2)


@contextmanager
def served(num_cpus: int) -> Iterator[tuple[str, int]]:
    """``motionlearn serve --num-cpus N`` in a subprocess on a free loopback port; yields (URL, pid)."""
    folder = Path(tempfile.mkdtemp(prefix="bench-service-"))
    try:
        with serve_process(folder, num_cpus=num_cpus, start_timeout=180) as server:
            yield server.url, server.process.pid
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def submit(http: httpx.Client, document: dict[str, Any]) -> str:
    response = http.post("/experiments", json=document, headers={"Idempotency-Key": uuid.uuid4().hex})
    response.raise_for_status()
    return response.json()["id"]


def wait_done(http: httpx.Client, experiment_id: str, timeout: float = 1800) -> dict[str, Any]:
    """Long-poll until finished (as `motionlearn submit --follow` does); returns the last state."""
    response = http.get(f"/experiments/{experiment_id}")
    info, etag = response.json(), response.headers["ETag"]
    deadline = time.monotonic() + timeout
    while info["status"] not in TERMINAL:
        if time.monotonic() > deadline:
            raise TimeoutError(f"{experiment_id} still {info['status']}")
        response = http.get(
            f"/experiments/{experiment_id}", params={"wait": 30}, headers={"If-None-Match": etag}, timeout=60
        )
        if response.status_code == 200:
            info, etag = response.json(), response.headers["ETag"]
    if info["status"] != "succeeded":
        raise RuntimeError(f"experiment {experiment_id} {info['status']}: {info.get('error')}")
    return info


def timed_experiment(http: httpx.Client, document: dict[str, Any]) -> tuple[float, str]:
    start = time.perf_counter()
    experiment_id = submit(http, document)
    wait_done(http, experiment_id)
    return time.perf_counter() - start, experiment_id


def all_runs(http: httpx.Client, experiment_id: str, limit: int | None = None) -> list[dict[str, Any]]:
    """Every run of the experiment: ``/experiments/{id}/runs`` is paged (``limit`` runs a page, the API's
    default if None), its ``next`` followed to the end."""
    runs: list[dict[str, Any]] = []
    url: str | None = f"/experiments/{experiment_id}/runs"
    params = {"limit": limit} if limit else None
    while url:
        reply = http.get(url, params=params)
        params = None  # the next URL carries the limit
        reply.raise_for_status()
        page = reply.json()
        runs.extend(page["items"])
        url = page["next"]
    return runs


def run_seconds(http: httpx.Client, experiment_id: str) -> float:
    """Mean wall time of one run inside its Ray task."""
    runs = all_runs(http, experiment_id)
    return statistics.fmean(r["wall_seconds"] for r in runs)


# ------------------------------------------------------------------ (c) pollers


def _cpu_seconds(pid: int | None = None) -> float:
    """User + system CPU seconds of a process (this one by default)."""
    if pid is None:
        times = os.times()
        return times.user + times.system
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _poll(
    url: str, server_pid: int, experiment_id: str, pollers: int, interval: float, seconds: float, pause_gc: bool = True
) -> dict[str, Any]:
    """Each poller is its own AsyncClient with one keep-alive connection (one shared client's pool of 200
    connections costs the client more than the server spends answering).

    ``pause_gc``: this process' garbage collector is off while it polls (collected first, as ``timeit`` does). With
    it on, a collection of the oldest generation (every object of this process: its imports, the 200 clients) stops
    this loop for 170-440 ms now and then at 200 pollers (measured, ``client_gc_over_5ms``, 2 cores under load);
    every poller due meanwhile is late by as much, then they all send at once, and the p99 measures the client."""
    latencies: list[float] = []
    slow: list[tuple[float, float]] = []  # (sent, perf_counter: CLOCK_MONOTONIC, the server's clock too; ms)
    errors: dict[str, int] = {}
    clients = [
        httpx.AsyncClient(base_url=url, timeout=10.0, limits=httpx.Limits(max_connections=1)) for _ in range(pollers)
    ]
    if pause_gc:
        gc.collect()
        gc.disable()
    cpu = (_cpu_seconds(), _cpu_seconds(server_pid))  # after the clients' set-up (an SSL context each)
    start = time.perf_counter()
    stop = start + seconds
    # the client's own stops: a poller can only be as punctual as this loop
    client_lags: list[tuple[float, float]] = []  # (since, ms) of the wake-ups of a 5 ms sleep over 20 ms late
    client_gc: list[tuple[float, int, float]] = []  # (start, generation, ms) of collections over 5 ms
    gc_started = [0.0]

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        now = time.perf_counter()
        if phase == "start":
            gc_started[0] = now
        elif now - gc_started[0] > 0.005:
            client_gc.append((round(gc_started[0], 4), info["generation"], round(1e3 * (now - gc_started[0]), 1)))

    async def ticker() -> None:
        while time.perf_counter() < stop:
            before = time.perf_counter()
            await asyncio.sleep(0.005)
            lag = time.perf_counter() - before - 0.005
            if lag > 0.02:
                client_lags.append((round(before, 4), round(1e3 * lag, 1)))

    async def poller(client: httpx.AsyncClient, offset: float) -> None:
        next_at = start + offset
        while True:
            pause = next_at - time.perf_counter()
            if pause > 0:
                await asyncio.sleep(pause)
            if time.perf_counter() >= stop:
                return
            sent = time.perf_counter()
            try:
                response = await client.get(f"/experiments/{experiment_id}")
                if response.status_code == 200:
                    latencies.append(time.perf_counter() - sent)
                    if latencies[-1] > 0.05 and len(slow) < 500:
                        slow.append((round(sent, 4), round(1e3 * latencies[-1], 1)))
                else:
                    errors[str(response.status_code)] = errors.get(str(response.status_code), 0) + 1
            except httpx.HTTPError as exc:
                errors[type(exc).__name__] = errors.get(type(exc).__name__, 0) + 1
            next_at += interval

    gc.callbacks.append(on_gc)
    try:
        await asyncio.gather(ticker(), *(poller(c, random.uniform(0, interval)) for c in clients))
    finally:
        gc.callbacks.remove(on_gc)
        if pause_gc:
            gc.enable()
        elapsed = time.perf_counter() - start
        client_cpu, server_cpu = _cpu_seconds() - cpu[0], _cpu_seconds(server_pid) - cpu[1]
        for client in clients:
            await client.aclose()
    ms = sorted(1e3 * v for v in latencies)

    def pct(q: float) -> float:
        return ms[min(len(ms) - 1, int(round(q * (len(ms) - 1))))] if ms else float("nan")

    per_request = 1e3 / max(1, len(ms) + sum(errors.values()))
    return {
        "requests": len(ms) + sum(errors.values()),
        "ok": len(ms),
        "errors": sum(errors.values()),
        "client_cpu_ms_per_request": client_cpu * per_request,
        "server_cpu_ms_per_request": server_cpu * per_request,
        "error_kinds": errors,
        "requests_per_second": len(ms) / elapsed,
        "p50_ms": pct(0.50),
        "p90_ms": pct(0.90),
        "p99_ms": pct(0.99),
        "max_ms": ms[-1] if ms else float("nan"),
        "slow_over_50ms": slow,
        "client_loop_lags": client_lags,
        "client_gc_over_5ms": client_gc,
        "client_loop_lag_max_ms": max((lag for _, lag in client_lags), default=0.0),
    }


def polling(
    url: str,
    server_pid: int,
    http: httpx.Client,
    runs: int,
    pollers: int,
    interval: float,
    seconds: float,
    sets: dict[str, Any] | None = None,
) -> dict[str, Any]:
    experiment_id = submit(http, spec_document(runs, seed=2, sets=sets))
    # the poll starts once runs execute (or, with runs shorter than a look, once the experiment has finished)
    deadline = time.monotonic() + 60
    while True:
        info = http.get(f"/experiments/{experiment_id}").json()
        if info["progress"]["runs_running"] > 0 or info["status"] in TERMINAL:
            break
        if time.monotonic() > deadline:
            raise RuntimeError("no run started")
        time.sleep(0.05)
    load = _load()
    figures = asyncio.run(_poll(url, server_pid, experiment_id, pollers, interval, seconds))
    during = http.get(f"/experiments/{experiment_id}").json()["progress"]
    cancelled = http.post(f"/experiments/{experiment_id}/cancel")  # its remaining runs are not needed
    if cancelled.status_code != 409:  # 409: it finished already
        cancelled.raise_for_status()
    figures.update(
        pollers=pollers,
        interval_seconds=interval,
        duration_seconds=seconds,
        loadavg_1min=load,
        runs_done_while_polling=during["runs_done"],
        runs_total=during["runs_total"],
        runs_running_at_end=during["runs_running"],
    )
    return figures


# ------------------------------------------------------------------ the benchmark


def main(
    runs: int = 30,
    pollers: int = 200,
    poll_interval: float = 1.0,
    poll_seconds: float = 10.0,
    repeats: int = 1,
    cpus: int | None = None,
    sets: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The figures of (a), (b) and (c); ``sets``: overrides of the experiment (every one of its experiments)."""
    cpus = cpus or os.cpu_count() or 2
    document = spec_document(runs, sets=sets)
    spec = ExperimentSpec(**document)
    out: dict[str, Any] = {
        "experiment": {**document, "runs_total": runs},
        "machine_cpus": os.cpu_count(),
        "ray_cpus": cpus,
        "goals": GOALS,
    }

    # Both services are up at once (an idle one costs little), and the three timings are taken in turns,
    # `repeats` times: each sees the machine's load of the same minutes; the best of each counts.
    library, service, one = [], [], []
    loads: dict[str, list[float]] = {"library": [], "service": [], "service_1cpu": []}
    with ExitStack() as stack:
        (url, pid), (url_one, pid_one) = stack.enter_context(served(cpus)), stack.enter_context(served(1))
        http = stack.enter_context(httpx.Client(base_url=url, timeout=60))
        http_one = stack.enter_context(httpx.Client(base_url=url_one, timeout=60))
        wait_done(http, submit(http, spec_document(2 * cpus, seed=99, sets=sets)))  # warm-up: Ray's workers import
        wait_done(http_one, submit(http_one, spec_document(2, seed=99, sets=sets)))
        for _ in range(repeats):
            # (a) the library: run_experiment with as many processes as the service has Ray CPUs
            loads["library"].append(_load())
            start = time.perf_counter()
            outcome = run_experiment(spec, workers=cpus)
            library.append(time.perf_counter() - start)
            # (a) and (b): the service with `cpus` Ray CPUs
            loads["service"].append(_load())
            seconds, experiment_id = timed_experiment(http, document)
            service.append(seconds)
            # (b) the service with 1 Ray CPU
            loads["service_1cpu"].append(_load())
            one.append(timed_experiment(http_one, document)[0])
        expected = json.loads(json.dumps(finite(outcome.summary)))
        body = http.get(f"/experiments/{experiment_id}/results").json()
        same = {k: v for k, v in body.items() if k not in ("experiment_id", "status", "complete")} == expected
        mean_run = run_seconds(http, experiment_id)
        # (c) pollers while another experiment's runs execute: every core busy, then one core free
        poll = polling(url, pid, http, runs, pollers, poll_interval, poll_seconds, sets)
        poll_one = (
            polling(url_one, pid_one, http_one, runs, pollers, poll_interval, poll_seconds, sets) if cpus > 1 else None
        )

    lib, svc, single = min(library), min(service), min(one)
    out["overhead"] = {
        "library_seconds": lib,
        "service_seconds": svc,
        "overhead_percent": 100.0 * (svc - lib) / lib,
        "mean_run_seconds": mean_run,
        "ideal_seconds": runs * mean_run / cpus,
        "same_summary": same,
        "library_all": library,
        "service_all": service,
        "loadavg_library": loads["library"],
        "loadavg_service": loads["service"],
    }
    out["scaling"] = {
        "service_1cpu_seconds": single,
        f"service_{cpus}cpu_seconds": svc,
        "speedup": single / svc,
        "service_1cpu_all": one,
        "loadavg_1cpu": loads["service_1cpu"],
    }
    out["polling"] = poll
    out["polling_1cpu"] = poll_one
    out["met"] = {
        "overhead": out["overhead"]["overhead_percent"] <= GOALS["overhead_percent_max"],
        "speedup": out["scaling"]["speedup"] >= GOALS["speedup_min"],
        "p99": poll["p99_ms"] < GOALS["p99_ms_max"] and poll["errors"] == 0,
    }
    return out


def table(figures: dict[str, Any]) -> str:
    o, s, p, m = figures["overhead"], figures["scaling"], figures["polling"], figures["met"]
    cpus = figures["ray_cpus"]
    exp = figures["experiment"]
    yes = {True: "met", False: "NOT met"}
    rows = [
        (
            "experiment",
            f"{exp['protocol']} set {exp['set']} runs={exp['runs']} seed={exp['seed']} "
            f"(one cell; mean run {o['mean_run_seconds']:.2f} s in its Ray task)",
        ),
        (f"library run_experiment(workers={cpus})", f"{o['library_seconds']:.2f} s"),
        (
            f"service, {cpus} Ray CPUs (POST -> finished)",
            f"{o['service_seconds']:.2f} s (ideal runs x mean / CPUs: {o['ideal_seconds']:.2f} s)",
        ),
        (
            "(a) service overhead",
            f"{o['overhead_percent']:+.1f} %  (goal <= {GOALS['overhead_percent_max']:g} %: "
            f"{yes[m['overhead']]}); same summary: {o['same_summary']}",
        ),
        ("service, 1 Ray CPU", f"{s['service_1cpu_seconds']:.2f} s"),
        (
            f"(b) speedup 1 -> {cpus} CPUs",
            f"{s['speedup']:.2f}x  (goal >= {GOALS['speedup_min']:g}x: {yes[m['speedup']]})",
        ),
    ]
    for label, q in ((f"(c) {cpus} Ray CPUs busy", p), ("(c') 1 Ray CPU busy", figures["polling_1cpu"])):
        if q is None:
            continue
        met = q["p99_ms"] < GOALS["p99_ms_max"] and q["errors"] == 0
        rows += [
            (
                f"{label}: GET /experiments/{{id}}",
                f"{q['pollers']} pollers every {q['interval_seconds']:g} s for "
                f"{q['duration_seconds']:g} s: {q['ok']} ok, {q['errors']} errors, "
                f"{q['requests_per_second']:.0f} req/s",
            ),
            (
                "    latency p50 / p90 / p99 / max",
                f"{q['p50_ms']:.1f} / {q['p90_ms']:.1f} / {q['p99_ms']:.1f} / "
                f"{q['max_ms']:.1f} ms  (goal p99 < {GOALS['p99_ms_max']:g} ms, "
                f"0 errors: {yes[met]})",
            ),
            (
                "    CPU per request",
                f"client {q['client_cpu_ms_per_request']:.2f} ms, server process "
                f"{q['server_cpu_ms_per_request']:.2f} ms (its queue worker thread included)",
            ),
            (
                "    runs meanwhile",
                f"{q['runs_done_while_polling']} done while polling, {q['runs_running_at_end']} "
                f"running at the end; load average {q['loadavg_1min']}",
            ),
        ]
    rows.append(
        (
            "load average (1 min)",
            f"library {o['loadavg_library']}, service {o['loadavg_service']}, 1 CPU {s['loadavg_1cpu']}",
        )
    )
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _cli() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.service", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--pollers", type=int, default=200)
    parser.add_argument("--poll-interval", type=float, default=1.0)
    parser.add_argument("--poll-seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=1, help="repeat (a) and (b); the best time counts")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args()
    figures = main(args.runs, args.pollers, args.poll_interval, args.poll_seconds, args.repeats)
    print(table(figures))
    if args.json:
        print(json.dumps(figures, indent=1))


if __name__ == "__main__":
    _cli()
