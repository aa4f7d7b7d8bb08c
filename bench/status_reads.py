"""What a status read costs the server: the project's GET /experiments/{id} against a bare FastAPI route
returning the same bytes, side by side in one uvicorn process; and (``--in-process``) idle long-polls.

Run: ``.venv/bin/python -m bench.status_reads [--gets 3000] [--http h11 httptools] [--loop asyncio uvloop]``.
Not a test.

**Served** (the default): a child process (``--child``) opens a temporary SQLite store, submits one
``nn-dependent`` 3-DOF experiment (no worker: its body does not change), and serves, in ONE event loop of
ONE process, two uvicorn servers on two loopback ports: the project's app (``create_app``, every middleware
and dependency) and a bare ``FastAPI()`` whose one route returns the project's body, byte for byte. This
process sends sequential keep-alive GETs (httpx) to each in alternating blocks, and reads the child's CPU
(utime + stime, ``/proc/<pid>/stat``) around every block: CPU ms per GET of each route, its median over the
blocks, and their ratio. The client's own CPU is not counted. A 304 (``If-None-Match`` of the current ETag,
what ``motionlearn status --follow`` and the dashboard send) is measured as a third route. Each
``--http`` x ``--loop`` pair is a child of its own (httptools and uvloop: ``uvicorn[standard]``).

**In-process** (``--in-process``): (a) N threads each long-poll an unchanging experiment for 5 s
(``store.wait_for_change``): the process's CPU share. (b) 2,000 GETs through Starlette's TestClient and
2,000 ``store.get_experiment`` calls: CPU ms per call, the client included.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from fastapi import Request, Response  # module level: the bare routes' annotations are resolved here

from motionlearn.study.experiment import plan
from motionlearn.core.spec import ExperimentSpec
from services.settings import Settings
from services.store import open_store

HOST = "127.0.0.1"
SPEC = {"protocol": "nn-dependent", "runs": 8, "seed": 3, "set": {"robot.joints": 3}}
GOAL_RATIO = 2.0
"""Issue 28: a cached status GET costs at most twice the server CPU of the bare route."""


# ------------------------------------------------------------------ served: the child


def _child(data: str, ports: list[int], http: str, loop: str) -> None:
    """Serve the project's app on ports[0] and the bare route on ports[1], in one loop; print the id."""
    import uvicorn
    from fastapi import FastAPI

    from services.api.app import create_app

    settings = Settings(data_dir=data)
    store = open_store(settings.db_url, upgrade=True)
    spec = ExperimentSpec.model_validate(SPEC)
    info, _ = store.create_experiment(spec, len(plan(spec)))
    bare = FastAPI()
    body = {"bytes": b""}

    @bare.get("/experiments/{experiment_id}")
    async def bare_get(experiment_id: str) -> Response:
        return Response(body["bytes"], media_type="application/json")

    @bare.put("/body")  # set-up only: the bytes the project's route answered
    async def bare_body(request: Request) -> Response:
        body["bytes"] = await request.body()
        return Response(status_code=204)

    configs = [
        uvicorn.Config(
            app,
            host=HOST,
            port=port,
            log_level="warning",
            http=http,
            loop=loop,  # type: ignore[arg-type]
            timeout_keep_alive=30,
        )
        for app, port in ((create_app(settings, store=store), ports[0]), (bare, ports[1]))
    ]
    servers = [uvicorn.Server(config) for config in configs]
    print(json.dumps({"id": info.id}), flush=True)

    async def both() -> None:
        await asyncio.gather(*(server.serve() for server in servers))

    with asyncio.Runner(loop_factory=configs[0].get_loop_factory()) as runner:
        runner.run(both())
    store.close()


# ------------------------------------------------------------------ served: this side


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _load() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def served(gets: int, blocks: int, http: str, loop: str) -> dict[str, Any]:
    """CPU ms per GET of the project's route, the bare route and a 304, under one uvicorn ``http`` x ``loop``."""
    import httpx

    from services.serve_process import ROOT, free_port

    folder = tempfile.mkdtemp(prefix="bench-status-")
    ports = [free_port(), free_port()]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT), os.environ.get("PYTHONPATH"))))}
    env = {k: v for k, v in env.items() if not k.startswith("MOTIONLEARN_")}
    child = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench.status_reads",
            "--child",
            folder,
            *map(str, ports),
            "--http",
            http,
            "--loop",
            loop,
        ],
        stdout=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        assert child.stdout is not None
        experiment_id = json.loads(child.stdout.readline())["id"]
        project, bare = (httpx.Client(base_url=f"http://{HOST}:{port}", timeout=30) for port in ports)
        deadline = time.monotonic() + 60
        while True:
            try:
                first = project.get(f"/experiments/{experiment_id}")
                bare.get("/experiments/x")
                break
            except httpx.TransportError:
                if time.monotonic() > deadline or child.poll() is not None:
                    raise RuntimeError("the bench's servers did not start") from None
                time.sleep(0.1)
        put = bare.put("/body", content=first.content)
        assert put.status_code == 204, put.text
        etag = first.headers["etag"]
        path = f"/experiments/{experiment_id}"
        routes = {"project": (project, {}), "bare": (bare, {}), "project_304": (project, {"If-None-Match": etag})}
        assert bare.get(path).content == first.content, "the bare route answers other bytes"
        per_block = max(1, gets // blocks)
        samples: dict[str, list[float]] = {name: [] for name in routes}
        load0 = _load()
        for client, headers in routes.values():  # warm-up
            for _ in range(200):
                client.get(path, headers=headers)
        for _ in range(blocks):
            for name, (client, headers) in routes.items():
                c0 = _cpu_seconds(child.pid)
                for _ in range(per_block):
                    client.get(path, headers=headers)
                samples[name].append(1e3 * (_cpu_seconds(child.pid) - c0) / per_block)
        project.close()
        bare.close()
    finally:
        child.terminate()
        try:
            child.wait(30)
        except subprocess.TimeoutExpired:
            child.kill()
        shutil.rmtree(folder, ignore_errors=True)
    figures: dict[str, Any] = {
        "http": http,
        "loop": loop,
        "gets_per_route": per_block * blocks,
        "bytes": len(first.content),
        "loadavg_before": load0,
        "loadavg_after": _load(),
    }
    for name, values in samples.items():
        figures[f"{name}_ms_cpu"] = statistics.median(values)
        figures[f"{name}_ms_cpu_range"] = [min(values), max(values)]
    figures["ratio"] = figures["project_ms_cpu"] / figures["bare_ms_cpu"]
    return figures


# ------------------------------------------------------------------ in-process


def in_process() -> dict:
    from fastapi.testclient import TestClient

    from services.api.app import create_app

    settings = Settings(data_dir=tempfile.mkdtemp(prefix="bench-status-"))
    store = open_store(settings.db_url, upgrade=True, poll_seconds=0.05)
    spec = ExperimentSpec(protocol="haea-grid", runs=30, seed=0)
    info, _ = store.create_experiment(spec, len(plan(spec)))
    figures: dict = {}
    for n in (10, 50):
        threads = [threading.Thread(target=store.wait_for_change, args=(info.id, info.version, 5.0)) for _ in range(n)]
        c0, w0 = time.process_time(), time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        figures[f"idle_waiters_{n}_core_share"] = (time.process_time() - c0) / (time.perf_counter() - w0)
        print(f"{n} idle long-polls for 5 s: {100 * figures[f'idle_waiters_{n}_core_share']:.1f} % of a core")
    with TestClient(create_app(settings, store=store)) as client:
        for _ in range(50):
            client.get(f"/experiments/{info.id}")
        c0 = time.process_time()
        for _ in range(2000):
            client.get(f"/experiments/{info.id}")
        figures["get_ms_cpu"] = (time.process_time() - c0) / 2
    c0 = time.process_time()
    for _ in range(2000):
        store.get_experiment(info.id)
    figures["store_get_experiment_ms_cpu"] = (time.process_time() - c0) / 2
    print(
        f"GET /experiments/{{id}}: {figures['get_ms_cpu']:.2f} ms CPU (TestClient, client included); "
        f"store.get_experiment: {figures['store_get_experiment_ms_cpu']:.3f} ms"
    )
    store.close()
    return figures


def table(results: list[dict[str, Any]]) -> str:
    lines = [
        f"{'http':9} {'loop':7} {'GETs':>5} {'project ms':>10} {'bare ms':>8} {'ratio':>5} {'304 ms':>7} {'load':>9}"
    ]
    for f in results:
        lines.append(
            f"{f['http']:9} {f['loop']:7} {f['gets_per_route']:5d} {f['project_ms_cpu']:10.3f} "
            f"{f['bare_ms_cpu']:8.3f} {f['ratio']:5.2f} {f['project_304_ms_cpu']:7.3f} "
            f"{f['loadavg_before']:4.2f}-{f['loadavg_after']:4.2f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> Any:
    parser = argparse.ArgumentParser(prog="python -m bench.status_reads", description=__doc__.splitlines()[0])
    parser.add_argument("--gets", type=int, default=3000, help="GETs per route (in --blocks alternating blocks)")
    parser.add_argument("--blocks", type=int, default=6)
    parser.add_argument("--http", nargs="+", default=["h11"], choices=["h11", "httptools"])
    parser.add_argument("--loop", nargs="+", default=["asyncio"], choices=["asyncio", "uvloop"])
    parser.add_argument("--in-process", action="store_true", help="the idle long-polls and TestClient figures")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    parser.add_argument("--child", nargs=3, metavar=("DATA", "PORT", "BARE_PORT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(args.child[0], [int(p) for p in args.child[1:]], args.http[0], args.loop[0])
        return None
    if args.in_process:
        return in_process()
    results = []
    for http in args.http:
        for loop in args.loop:
            results.append(served(args.gets, args.blocks, http, loop))
            print(table(results[-1:]).splitlines()[-1], flush=True)
    print(
        f"\n{table(results)}\n(CPU ms of the server process per GET, median of {args.blocks} blocks; goal: "
        f"project <= {GOAL_RATIO:g} x bare)"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
