"""How well a running training run's progress predicts its finish: its share of targets against its share
of work (``motionlearn.training_progress``: pattern presentations, what the API's work_fraction and ETA
now read).

Run: ``.venv/bin/python -m bench.eta [--protocol nn-dependent] [--joints 2 3] [--runs 1] [--seed 0]
[--set network.precision=float32-fma ...] [--json]``.

One run per robot (``execute_run``, the service's own call) records, after every target, the elapsed
time and both shares. At each moment the ETA at that pace is ``elapsed / share``; its error is
``(ETA - finish) / finish``. The table gives that error when 25, 50, 75 and 90 % of the run's time had
passed (negative: too early), ``late``: how much of the run was still to go when an estimator
first said less than 5 % was, and ``after``: the share of the run after its last target (the test of
the networks and the diagnostics, which neither share sees). Both shares are read from the same run, so the comparison holds on a
loaded machine; the absolute times do not.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from motionlearn.experiment import execute_run, plan
from motionlearn.spec import ExperimentSpec, parse_set_args

MARKS = (0.25, 0.5, 0.75, 0.9)


def record(spec: ExperimentSpec, run_index: int) -> list[tuple[float, float, float]]:
    """(elapsed s, targets share, work share) after every target of one run of the spec's one cell."""
    points: list[tuple[float, float, float]] = []
    start = time.perf_counter()

    def progress(done: int, total: int, info: dict[str, Any]) -> None:
        work = info["work_done"] / info["work_total"] if info.get("work_total") else 0.0
        points.append((time.perf_counter() - start, done / total if total else 0.0, work))

    execute_run(spec, 0, run_index, progress=progress)
    points.append((time.perf_counter() - start, 1.0, 1.0))   # the test of the networks ends the run
    return points


def errors(points: list[tuple[float, float, float]], column: int) -> dict[str, float]:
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


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m bench.eta", description=__doc__.split("\n\n")[0])
    parser.add_argument("--protocol", default="nn-dependent")
    parser.add_argument("--joints", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--runs", type=int, default=1, help="runs per robot (run indices 0..runs-1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="*", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows: dict[str, Any] = {}
    for joints in args.joints:
        spec = ExperimentSpec(protocol=args.protocol, runs=args.runs, seed=args.seed,
                              set={**parse_set_args(args.overrides), "robot.joints": joints})
        if len(plan(spec)) != 1:
            raise SystemExit(f"{args.protocol} at {joints} DOF has {len(plan(spec))} cells; one is needed")
        for run in range(args.runs):
            points = record(spec, run)
            rows[f"{args.protocol} {joints} DOF run {run}"] = {
                "seconds": points[-1][0], "targets": len(points) - 1,
                "targets_share": errors(points, 1), "work_share": errors(points, 2)}
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
        return rows
    heads = [f"{m:.0%}" for m in MARKS] + ["late", "after"]
    print(f"ETA error, (ETA - finish) / finish, when this share of the run's time had passed; late: the "
          f"run's share still to go when the estimator first said 95 % done; after: its share after the last target "
          f"(the test of the networks, the diagnostics) ({', '.join(args.overrides) or 'defaults'})")
    print(f"{'run':32} {'s':>7} {'share':8} " + " ".join(f"{h:>7}" for h in heads))
    for name, row in rows.items():
        for key in ("targets_share", "work_share"):
            cells = " ".join(f"{row[key][h]:+7.0%}" for h in heads)
            print(f"{name:32} {row['seconds']:7.1f} {key.split('_')[0]:8} {cells}")
    return rows


if __name__ == "__main__":
    main()
