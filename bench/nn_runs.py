"""Wall time of one run of each network protocol (MODEL.md section 5) at source parameters.

Run: ``.venv/bin/python -m bench.nn_runs [--joints 2 3 4] [--protocols nn-independent ...]
[--set training.size=20 ...] [--seed 0] [--run 0] [--json]``.

One run = ``execute_run`` of the protocol's cell for that robot (nn-capacity: its
3-DOF cells, one per hidden size, benchmarked only when 3 is among ``--joints``).
Source parameters take minutes per run at 3-4 DOF (I_NN = 25000 epochs for
every failing sample); ``--set`` reduces them (e.g. ``training.size=10``,
``network.max_iterations=2000``). The table splits the wall time into HAEA
(search, fitness included), network training (``nn.train``) and the
final test; ``main()`` returns the rows as a dict keyed "protocol/cell label".
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import contextmanager

from motionlearn.learning import nn, training
from motionlearn.study.experiment import execute_run, plan
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import parse_set_args

NN_NAMES = ("nn-capacity", "nn-independent", "nn-dependent", "nn-seeded")


class _Timers:
    def __init__(self) -> None:
        self.seconds = {"haea": 0.0, "train": 0.0, "test": 0.0}
        self.calls = {"haea": 0, "train": 0}

    def wrap(self, key: str, fn):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[key] += time.perf_counter() - start
                if key in self.calls:
                    self.calls[key] += 1

        return timed


@contextmanager
def _instrumented(timers: _Timers):
    """Time the three parts by wrapping the functions the training process calls."""
    saved = (training.run_haea, nn.train, training.evaluate_networks)
    training.run_haea = timers.wrap("haea", saved[0])
    nn.train = timers.wrap("train", saved[1])
    training.evaluate_networks = timers.wrap("test", saved[2])
    try:
        yield
    finally:
        training.run_haea, nn.train, training.evaluate_networks = saved


def _cells(name: str, joints: list[int], overrides: dict, seed: int):
    if name == "nn-capacity":
        if 3 not in joints:
            return []
        spec = ExperimentSpec(protocol=name, runs=1, seed=seed, set=overrides)
        cells = plan(spec)
        return [(spec, cells, cell) for cell in cells]
    out = []
    for n in joints:
        spec = ExperimentSpec(protocol=name, runs=1, seed=seed, set={**overrides, "robot.joints": n})
        cells = plan(spec)
        out.extend((spec, cells, cell) for cell in cells)
    return out


def bench_one(spec: ExperimentSpec, cells, cell, run_index: int = 0, progress: bool = False) -> dict:
    timers = _Timers()
    report = None
    if progress:

        def report(done, total, info):  # noqa: E306
            print(f"\r  {spec.protocol} {cell.label}: target {done}/{total} ts={info.get('ts')} "
                  f"queue={info.get('queue')}   ", end="", file=sys.stderr, flush=True)  # fmt: skip

    with _instrumented(timers):
        start = time.perf_counter()
        result = execute_run(spec, cell.index, run_index, cells=cells, progress=report)
        wall = time.perf_counter() - start
    if progress:
        print(file=sys.stderr)
    m = result.metrics
    return {
        "protocol": spec.protocol,
        "cell": cell.label,
        "joints": cell.config.robot.joints,
        "hidden": list(getattr(cell.config.network, "hidden", ())),
        "TS_size": cell.config.training.size,
        "wall_s": wall,
        "haea_s": timers.seconds["haea"],
        "train_s": timers.seconds["train"],
        "test_s": timers.seconds["test"],
        "haea_calls": timers.calls["haea"],
        "train_calls": timers.calls["train"],
        "targets_tried": m["targets_tried"],
        "TS_Total": m["TS_Total"],
        "queued_total": m["queued_total"],
        "dropped": m["dropped"],
        "epochs_total": m["epochs_total"],
        "generations_mean": m["generations_mean"],
        "DT_m": m["DT_m"],
        "f_m": m["f_m"],
        **{k: m[k] for k in ("seeded_fraction", "seeded_success") if k in m},
    }


def _table(rows: list[dict]) -> str:
    cols = [("protocol", "s", 15), ("cell", "s", 30), ("wall_s", ".1f", 8), ("haea_s", ".1f", 7),
            ("train_s", ".1f", 8), ("test_s", ".2f", 7), ("targets_tried", "d", 6), ("TS_Total", "d", 8),
            ("epochs_total", "d", 10), ("generations_mean", ".2f", 8), ("DT_m", ".2f", 7), ("f_m", ".4f", 8)]  # fmt: skip
    shown = {"targets_tried": "tried", "generations_mean": "gen_mean"}
    head = " ".join(f"{shown.get(name, name):>{w}}" if fmt != "s" else f"{name:<{w}}" for name, fmt, w in cols)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = []
        for name, fmt, w in cols:
            v = r[name]
            cells.append(f"{v:<{w}}" if fmt == "s" else f"{(int(v) if fmt == 'd' else v):>{w}{fmt}}")
        lines.append(" ".join(cells))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(prog="python -m bench.nn_runs", description=__doc__.split("\n\n")[0])
    parser.add_argument("--joints", type=int, nargs="+", default=[2, 3, 4])
    parser.add_argument("--protocols", nargs="+", default=list(NN_NAMES), choices=NN_NAMES)
    parser.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                        help="config overrides applied to every run, e.g. training.size=20")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run", type=int, default=0, help="run index (selects the run's random stream)")
    parser.add_argument("--progress", action="store_true", help="show per-target progress on stderr")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    args = parser.parse_args(argv)
    overrides = parse_set_args(args.overrides)
    rows = []
    for name in args.protocols:
        for spec, cells, cell in _cells(name, args.joints, overrides, args.seed):
            rows.append(bench_one(spec, cells, cell, args.run, progress=args.progress))
            if not args.json:
                print(_table(rows[-1:]).splitlines()[-1] if len(rows) > 1 else _table(rows), flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))
    return {f"{r['protocol']}/{r['cell']}": r for r in rows}


if __name__ == "__main__":
    main()
