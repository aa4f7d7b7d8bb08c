"""Status reads while training saturates the machine: p50 / p99 of GET /experiments/{id} at 50, 200 and 400
pollers (1 Hz each) while two 3-DOF runs train, for ``motionlearn serve`` and for ``motionlearn api`` +
``motionlearn worker``, with the training processes in a session of their own at the lowest autogroup priority and
worker_nice 15 (the defaults), and, for the mechanism's effect, in the service's session (``-samesession``:
MOTIONLEARN_WORKER_SESSION=false) and at the API's own nice (``-nice0``). ``--only`` defaults to ``serve`` and
``serve-samesession``.

Run: ``.venv/bin/python -m bench.poll [--seconds 10] [--pollers 50 200 400] [--only serve ...] [--json PATH]
[--client-gc paused|on|both] [--probe PATH]``: ``--probe`` runs the services under bench.loop_probe (what holds
the server's event loop, as JSON lines); the client's collector is paused while it polls unless ``--client-gc on``
(``both``: each level twice on the same service, the second, ``N-gc``, with it on). The ``cli lag`` column: the
client's own loop's longest late wake-up (bench.service._poll): a poller is only as punctual as that loop.
Not a test. The pollers are bench.service's (one keep-alive httpx.AsyncClient each, all in this process'
event loop, staggered starts); they poll the training experiment itself, whose version changes with its
runs' progress. The training: ``nn-dependent`` with ``robot.joints=3``, 8 runs on 2 Ray CPUs (two train at any
time), started before the first poll and cancelled after the last; each level records how many ran. The load average of the minute
before each poll level is recorded: on a shared machine it says what else competed for the cores.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx

from bench.service import _load, _poll, submit
from services.serve_process import ROOT, free_port

TRAINING = {"protocol": "nn-dependent", "runs": 8, "seed": 3, "set": {"robot.joints": 3}}
GOAL_P99_MS = 20.0
SETUPS = {
    "serve": ("serve", 15, True),
    "serve-samesession": ("serve", 15, False),
    "serve-nice0": ("serve", 0, False),
    "api+worker": ("split", 15, True),
    "api+worker-samesession": ("split", 15, False),
    "api+worker-nice0": ("split", 0, False),
}
"""name -> (processes, nice value of the training processes, each in a session of its own at autogroup nice 19:
services/worker/session.py). ``-samesession``: the training in the service's session (autogroup), as before
issue 28; ``-nice0``: that, and at the service's own nice."""


def _env(nice: int, own_session: bool = True) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOTIONLEARN_") and k != "RAY_ADDRESS"}
    env.update(
        PYTHONPATH=os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH")))),
        MOTIONLEARN_WORKER_NICE=str(nice),
        MOTIONLEARN_WORKER_SESSION=str(own_session).lower(),
    )
    return env


def _wait_health(url: str, procs: list[subprocess.Popen], timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while True:
        for proc in procs:
            if proc.poll() is not None:
                raise RuntimeError(f"a service process exited with {proc.returncode}")
        try:
            if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"{url} did not answer within {timeout:.0f} s")
        time.sleep(0.3)


@contextmanager
def service(
    kind: str, nice: int, folder: Path, own_session: bool = True, probe: Path | None = None
) -> Iterator[tuple[str, int, list[subprocess.Popen]]]:
    """(URL, pid of the process that serves HTTP, every process) of ``serve`` or ``api`` + ``worker``;
    ``probe``: the processes run under bench.loop_probe, which writes there."""
    cli = [sys.executable, "-m", "bench.loop_probe" if probe else "services.cli.main"]
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    data = folder / "data"
    env = _env(nice, own_session)
    if probe:  # the probe's own settings (bench.loop_probe) pass through
        env.update(
            {k: v for k, v in os.environ.items() if k.startswith("MOTIONLEARN_LOOP_PROBE_")},
            MOTIONLEARN_LOOP_PROBE=str(probe),
        )
    logs = []
    if kind == "serve":
        commands = [
            [*cli, "serve", "--port", str(port), "--data-dir", str(data), "--num-cpus", "2", "--log-level", "warning"]
        ]
    else:
        subprocess.run([*cli, "db", "upgrade", "--data-dir", str(data)], env=env, check=True, capture_output=True)
        commands = [
            [*cli, "api", "--port", str(port), "--data-dir", str(data), "--log-level", "warning"],
            [*cli, "worker", "--data-dir", str(data), "--num-cpus", "2", "--log-level", "warning"],
        ]
    procs = []
    for i, argv in enumerate(commands):
        logs.append((folder / f"p{i}.log").open("w"))
        procs.append(
            subprocess.Popen(
                argv, env=env, cwd=folder, stdout=logs[-1], stderr=subprocess.STDOUT, start_new_session=True
            )
        )
    try:
        _wait_health(url, procs)
        yield url, procs[0].pid, procs
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT if kind == "serve" else signal.SIGTERM)
        for proc in reversed(procs):
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # what it started (its session), by its id
            except (ProcessLookupError, PermissionError):
                pass
        for log in logs:
            log.close()


def measure(
    name: str,
    pollers: list[int],
    seconds: float,
    probe: Path | None = None,
    client_gc_paused: tuple[bool, ...] = (True,),
) -> dict[str, Any]:
    kind, nice, own_session = SETUPS[name]
    folder = Path(tempfile.mkdtemp(prefix="bench-poll-"))
    try:
        with (
            service(kind, nice, folder, own_session, probe) as (url, server_pid, _procs),
            httpx.Client(base_url=url, timeout=60) as http,
        ):
            experiment_id = submit(http, TRAINING)
            deadline = time.monotonic() + 300
            while http.get(f"/experiments/{experiment_id}").json()["progress"]["runs_running"] < 2:
                if time.monotonic() > deadline:
                    raise RuntimeError("the two training runs did not start")
                time.sleep(0.2)
            time.sleep(3.0)  # both runs past their start-up, into training
            levels = {}
            for n in pollers:
                for paused in client_gc_paused:
                    load = _load()
                    figures = asyncio.run(_poll(url, server_pid, experiment_id, n, 1.0, seconds, paused))
                    progress = http.get(f"/experiments/{experiment_id}").json()["progress"]
                    figures.update(
                        loadavg_1min=load,
                        runs_running=progress["runs_running"],
                        runs_done=progress["runs_done"],
                        runs_failed=progress["runs_failed"],
                        client_gc_paused=paused,
                    )
                    levels[f"{n}{'' if paused else '-gc'}"] = figures
            http.post(f"/experiments/{experiment_id}/cancel")
        return {"setup": name, "processes": kind, "worker_nice": nice, "worker_session": own_session, "levels": levels}
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def table(results: list[dict[str, Any]]) -> str:
    lines = [
        f"{'setup':18} {'pollers':>12} {'req/s':>7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'errors':>6} "
        f"{'srv ms/req':>10} {'cli lag':>7} {'load':>5} {'training':>8} {'done':>4} {'fail':>4}"
    ]
    for result in results:
        for n, f in result["levels"].items():
            lines.append(
                f"{result['setup']:18} {n:>12} {f['requests_per_second']:7.1f} {f['p50_ms']:8.1f} "
                f"{f['p99_ms']:8.1f} {f['max_ms']:8.1f} {f['errors']:6d} {f['server_cpu_ms_per_request']:10.2f} "
                f"{f['client_loop_lag_max_ms']:7.0f} "
                f"{f['loadavg_1min']:5.1f} {f['runs_running']:8d} {f['runs_done']:4d} {f['runs_failed']:4d}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(prog="python -m bench.poll", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="polling time per level")
    parser.add_argument("--pollers", type=int, nargs="+", default=[50, 200, 400])
    parser.add_argument("--only", nargs="+", choices=list(SETUPS), default=["serve", "serve-samesession"])
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    parser.add_argument(
        "--client-gc",
        choices=["paused", "on", "both"],
        default="paused",
        help="the bench client's garbage collector while it polls (bench.service._poll: paused); "
        "both: each level twice, paused then on (level '200-gc'), on the same service",
    )
    parser.add_argument(
        "--probe",
        metavar="PATH",
        type=Path,
        help="run the services under bench.loop_probe, its JSON lines appended to PATH",
    )
    args = parser.parse_args(argv)
    results = []
    for name in args.only:
        paused = {"paused": (True,), "on": (False,), "both": (True, False)}[args.client_gc]
        results.append(measure(name, args.pollers, args.seconds, args.probe and args.probe.resolve(), paused))
        print(table(results[-1:]), flush=True)
    print(
        f"\n{table(results)}\n(goal: p99 < {GOAL_P99_MS:g} ms at 200 pollers; {os.cpu_count()} cores; "
        f"load average now {_load()})"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
