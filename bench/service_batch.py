"""The service's worker with a Ray task per run against runs of a cell trained together in one task.

Run: ``.venv/bin/python -m bench.service_batch [--runs 30] [--set key=value ...] [--json]``. Not a test: it
prints a table and ``main()`` returns the figures as a dict.

The experiment: ``nn-dependent`` at 3 DOF (the cell where a run's joints leave the SIMD lanes 35 % full),
source parameters unless ``--set`` says otherwise, ``runs`` repetitions, seed 0. Two embedded services
(``motionlearn serve`` in a subprocess, 2 Ray CPUs, SQLite in a temporary folder), one after the other so
that they never share the cores: ``MOTIONLEARN_BATCH_RUNS=1`` (a task per run, the default) and ``=0``
(ceil(runs / CPUs) runs a task). Each gets a small warm-up experiment first (Ray's workers import and load
the compiled kernels), then the timed one: from the POST to the long-poll that shows it finished. The two
summaries must be identical (every per-run value): batching changes the speed, never a number.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from bench.service import all_runs, submit, timed_experiment, wait_done
from motionlearn.core.paths import parse_set_args
from services.serve_process import serve_process

PROTOCOL = "nn-dependent"
CELL = {"robot.joints": 3}
WARM_UP = {"training.size": 2, "network.max_iterations": 10, "training.test_targets": 5}


def _rows(http: httpx.Client, experiment_id: str) -> Any:
    """The summary's rows (mean, std and every run's value of each metric per cell)."""
    return http.get(f"/experiments/{experiment_id}/results").json()["rows"]


def measure(batch_runs: int, document: dict[str, Any]) -> dict[str, Any]:
    folder = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    try:
        with (
            serve_process(
                folder, num_cpus=2, env={"MOTIONLEARN_BATCH_RUNS": str(batch_runs)}, start_timeout=180
            ) as server,
            httpx.Client(base_url=server.url, timeout=60) as http,
        ):
            warm = {**document, "runs": 2, "set": {**document["set"], **WARM_UP}}
            wait_done(http, submit(http, warm))
            load_before = os.getloadavg()[0]
            seconds, experiment_id = timed_experiment(http, document)
            runs = all_runs(http, experiment_id)
            return {
                "batch_runs": batch_runs,
                "seconds": round(seconds, 2),
                "rows": _rows(http, experiment_id),
                "tasks": len({r["started_at"] for r in runs}),  # a batch is leased in one transaction
                "runs": len(runs),
                "load_before": round(load_before, 2),
            }
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main(runs: int = 30, sets: dict[str, Any] | None = None) -> dict[str, Any]:
    document = {"protocol": PROTOCOL, "runs": runs, "seed": 0, "set": {**CELL, **(sets or {})}}
    alone = measure(1, document)
    together = measure(0, document)
    same = json.dumps(alone["rows"], sort_keys=True) == json.dumps(together["rows"], sort_keys=True)
    return {
        "experiment": document,
        "one_run_a_task": {k: v for k, v in alone.items() if k != "rows"},
        "batched": {k: v for k, v in together.items() if k != "rows"},
        "speedup": round(alone["seconds"] / together["seconds"], 3),
        "identical_summaries": same,
        "rows": alone["rows"],
    }


def table(figures: dict[str, Any]) -> str:
    a, b = figures["one_run_a_task"], figures["batched"]
    lines = [
        f"service, {figures['experiment']['protocol']} {figures['experiment']['set']}, "
        f"{figures['experiment']['runs']} runs, 2 Ray CPUs",
        f"  {'worker':28s} {'wall s':>9s} {'tasks':>6s} {'load before':>12s}",
        f"  {'a Ray task per run':28s} {a['seconds']:9.1f} {a['tasks']:6d} {a['load_before']:12.2f}",
        f"  {'batch_runs=0 (runs / CPUs)':28s} {b['seconds']:9.1f} {b['tasks']:6d} {b['load_before']:12.2f}",
        f"  speed-up {figures['speedup']:.2f}x; summaries identical: {figures['identical_summaries']}",
    ]
    return "\n".join(lines)


def _cli() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.service_batch", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--set", nargs="*", default=[], help="key=value overrides of the experiment")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    start = time.monotonic()
    figures = main(args.runs, parse_set_args(args.set))
    print(json.dumps(figures, indent=2) if args.json else table(figures))
    print(f"({time.monotonic() - start:.0f} s)")
    if not figures["identical_summaries"]:
        raise SystemExit("the batched worker's summary differs from the one-run-a-task worker's")


if __name__ == "__main__":
    _cli()
