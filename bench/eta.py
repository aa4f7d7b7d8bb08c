"""How well a running training run's progress predicts its finish: its share of targets against its share
of work (``motionlearn.learning.progress``: pattern presentations, what the API's work_fraction and ETA
now read).

Run: ``.venv/bin/python -m bench.eta [--protocol nn-dependent] [--joints 2 3] [--runs 1] [--seed 0]
[--set network.precision=float32-fma ...] [--json]``.

One run per robot (``execute_run``, the service's own call) records, after every target, the elapsed
time and both shares. At each moment the ETA at that pace is ``elapsed / share``; its error is
``(ETA - finish) / finish``. The table gives that error when 25, 50, 75 and 90 % of the run's time had
passed (negative: too early), ``late``: how much of the run was still to go when an estimator
first said less than 5 % was, and ``after``: the share of the run after its last target (the test of
the networks and the diagnostics, which neither share sees). Both shares are read from the same run,
so the comparison holds on a loaded machine; the absolute times do not.

``--service``: the same question for a whole experiment through a real ``motionlearn serve`` (2 Ray
CPUs, a Ray task per run): one experiment over the ``--joints`` robots (a sweep, ``--runs`` runs each),
``GET /experiments/{id}`` every ``--poll`` seconds. ``work`` is the API's ``work_fraction``; ``runs
alike`` is what it was before: (runs done + the running runs' summed targets done / targets) / runs;
``alike work`` counts runs alike but running ones by their work (the in-run half of ``work`` alone).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import parse_set_args

MARKS = (0.25, 0.5, 0.75, 0.9)


def record(spec: ExperimentSpec, run_index: int) -> list[tuple[float, float, float]]:
    """(elapsed s, targets share, work share) after every target of one run of the spec's one cell."""
    points: list[tuple[float, float, float]] = []
    start = time.perf_counter()

    def progress(done: int, total: int, info: dict[str, Any]) -> None:
        work = info["work_done"] / info["work_total"] if info.get("work_total") else 0.0
        points.append((time.perf_counter() - start, done / total if total else 0.0, work))

    execute_run(spec, 0, run_index, progress=progress)
    points.append((time.perf_counter() - start, 1.0, 1.0))  # the test of the networks ends the run
    return points


def errors(points: list[tuple[float, ...]], column: int) -> dict[str, float]:
    finish = points[-1][0]
    out: dict[str, float] = {}
    for mark in MARKS:
        t, *shares = max((p for p in points if p[0] <= mark * finish), key=lambda p: p[0], default=points[0])
        share = shares[column - 1]
        out[f"{mark:.0%}"] = (t / share - finish) / finish if share > 0 else float("inf")
    first = next((p for p in points if p[column] >= 0.95), points[-1])
    out["late"] = (finish - first[0]) / finish
    out["after"] = (finish - points[-2][0]) / finish if len(points) > 1 else 0.0
    return out


def runs_alike(progress: dict[str, Any], done: str = "done", total: str = "total") -> float:
    """Every run alike, running runs by their summed ``done / total`` of the running dict: targets (the API's
    work_fraction before session 11) or, with ``work_done`` / ``work_total``, work (the in-run half of today's
    figure alone)."""
    running = progress.get("running") or {}
    share = 0.0
    if progress.get("runs_running") and running.get(total):
        share = progress["runs_running"] * min(1.0, float(running.get(done, 0)) / float(running[total]))
    return (progress["runs_done"] + share) / progress["runs_total"] if progress["runs_total"] else 1.0


def record_service(document: dict[str, Any], poll: float, trace: list | None = None) -> list[tuple[float, ...]]:
    """(elapsed s since the first claim, runs-alike share, the API's work_fraction, runs alike by work) at every
    poll."""
    import tempfile

    from services.serve_process import serve_process

    with (
        tempfile.TemporaryDirectory(prefix="bench-eta-") as folder,
        serve_process(Path(folder), num_cpus=2, start_timeout=180) as server,
        httpx.Client(base_url=server.url, timeout=60) as http,
    ):
        response = http.post("/experiments", json=document)
        response.raise_for_status()
        experiment = response.json()["id"]
        points: list[tuple[float, float, float]] = []
        start = None
        while True:
            info = http.get(f"/experiments/{experiment}").json()
            p = info["progress"]
            if start is None and p.get("started_at"):
                start = time.perf_counter()
            if start is not None:
                points.append(
                    (
                        time.perf_counter() - start,
                        runs_alike(p),
                        float(p["work_fraction"]),
                        runs_alike(p, "work_done", "work_total"),
                    )
                )
                if trace is not None:
                    trace.append({"t": points[-1][0], "progress": p})
            if info["status"] in ("succeeded", "failed", "cancelled"):
                if info["status"] != "succeeded":
                    raise SystemExit(f"experiment {experiment} {info['status']}: {info.get('error')}")
                points.append((points[-1][0], 1.0, 1.0, 1.0))
                return points
            time.sleep(poll)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m bench.eta", description=__doc__.split("\n\n")[0])
    parser.add_argument("--protocol", default="nn-dependent")
    parser.add_argument("--joints", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--runs", type=int, default=1, help="runs per robot (run indices 0..runs-1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="*", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--service", action="store_true", help="one experiment over the robots, through serve")
    parser.add_argument("--poll", type=float, default=2.0, help="--service: seconds between GETs")
    parser.add_argument("--trace", type=Path, help="--service: write every poll's progress to this JSON file")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows: dict[str, Any] = {}
    if args.service:
        document = {
            "protocol": args.protocol,
            "runs": args.runs,
            "seed": args.seed,
            "set": parse_set_args(args.overrides),
            "sweep": {"robot.joints": list(args.joints)},
        }
        trace: list | None = [] if args.trace else None
        points = record_service(document, args.poll, trace)
        if args.trace:
            args.trace.write_text(json.dumps(trace, indent=1))
        rows[f"{args.protocol} {'+'.join(map(str, args.joints))} DOF x {args.runs} runs (service)"] = {
            "seconds": points[-1][0],
            "polls": len(points) - 1,
            "runs_alike": errors(points, 1),
            "work": errors(points, 2),
            "alike_work": errors(points, 3),
        }
        return _show(rows, args)
    for joints in args.joints:
        spec = ExperimentSpec(
            protocol=args.protocol,
            runs=args.runs,
            seed=args.seed,
            set={**parse_set_args(args.overrides), "robot.joints": joints},
        )
        if len(plan(spec)) != 1:
            raise SystemExit(f"{args.protocol} at {joints} DOF has {len(plan(spec))} cells; one is needed")
        for run in range(args.runs):
            points = record(spec, run)
            rows[f"{args.protocol} {joints} DOF run {run}"] = {
                "seconds": points[-1][0],
                "targets": len(points) - 1,
                "targets_share": errors(points, 1),
                "work_share": errors(points, 2),
            }
    return _show(rows, args)


def _show(rows: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
        return rows
    heads = [f"{m:.0%}" for m in MARKS] + ["late", "after"]
    print(
        f"ETA error, (ETA - finish) / finish, when this share of the run's time had passed; late: the "
        f"run's share still to go when the estimator first said 95 % done; after: its share after the last target "
        f"(the test of the networks, the diagnostics) ({', '.join(args.overrides) or 'defaults'})"
    )
    print(f"{'run':32} {'s':>7} {'share':10} " + " ".join(f"{h:>7}" for h in heads))
    for name, row in rows.items():
        for key in [k for k in row if isinstance(row[k], dict)]:
            cells = " ".join(f"{row[key][h]:+7.0%}" for h in heads)
            print(f"{name:32} {row['seconds']:7.1f} {key.removesuffix('_share'):10} {cells}")
    return rows


if __name__ == "__main__":
    main()
