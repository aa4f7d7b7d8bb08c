"""Per cell: each run's own metrics (for a protocol with groups, a run's mean over its targets), mean ± std over
runs, as a markdown table: the figures docs/spec.md quotes for the protocols beyond the source.

``python -m bench.cell_means PROTOCOL [--runs 10] [--seed 0] [--set key=value ...]`` runs the experiment on this
machine's process pool (``motionlearn.study.runner.run_experiment``, the numbers of any other way of running it) and
prints one row per cell. The report of the same spec (``motionlearn reproduce -p PROTOCOL``) tabulates per
target; this is the per-run view of the same runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from motionlearn.study.figures import cell_name
from motionlearn.study.protocols.registry import get_protocol
from motionlearn.study.runner import run_experiment
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import parse_set_args


def table(protocol: str, runs: int, seed: int, sets: dict) -> list[str]:
    spec = ExperimentSpec(protocol=protocol, runs=runs, seed=seed, set=sets)
    start = time.perf_counter()
    result = run_experiment(spec)
    metrics = get_protocol(protocol).metrics
    lines = ["| cell | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
    for cell in result.cells:
        done = [r for (c, _), r in sorted(result.results.items()) if c == cell.index]
        cols = []
        for m in metrics:
            values = np.array([r.metrics[m] for r in done if m in r.metrics], dtype=float)
            spread = f" ± {np.std(values, ddof=1):.2g}" if values.size > 1 else ""
            cols.append(f"{np.mean(values):.4g}{spread}" if values.size else "–")
        lines.append(f"| {cell_name(cell.overrides)} | " + " | ".join(cols) + " |")
    lines.append(f"\n{runs} runs per cell, seed {seed}, {time.perf_counter() - start:.1f} s on this machine")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("protocol")
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", nargs="*", default=[], help="key=value overrides of every cell")
    args = parser.parse_args()
    print("\n".join(table(args.protocol, args.runs, args.seed, parse_set_args(args.set))))


if __name__ == "__main__":
    main()
