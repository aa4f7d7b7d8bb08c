"""The study's bound (issue 25 item 3): pattern updates x full-lane ns per update / cores, against the wall time.

Run: ``python -m bench.profile_study --study [--quick] [--runs N] [--protocols ...] [--set KEY=VALUE ...]
[--workers N] [--mode both|stream|cells] [--json PATH]``.

A study (``--quick``: the four nn protocols at 4 runs and reduced sizes; otherwise ``motionlearn reproduce``'s,
every protocol at 30 runs) is run on this machine's process pool in one or both ways, the same numbers either
way (the total pattern updates of both modes are compared, and must be equal):

- ``cells``: each experiment in turn, the runs of a cell in batches of ceil(runs / workers) trained together
  (``runner.run_experiment(batch=...)``: ``reproduce --local``'s default before ``run_study``);
- ``stream``: every run of the study in one queue (``runner.run_study``: one engine per network rule and
  process, refilled by every cell and protocol until the study's last runs).

Then, in the same process, the lane kernel's ns per pattern update with every lane busy for each hidden size
of the study, its jobs as wide as the study's engines pad them (``full_lane_ns``: a ``TrainingEngine`` of
``lanes`` calls of 3 joints that never stop early, CPU time, best of ``repeats``). The bound is the study's
pattern updates (counted by the engines, per protocol and hidden size) times that ns over the cores: the
time the study would take with every lane and core busy on the kernel alone. Reported per protocol and in
all: updates, bound, wall time, their ratio, lane use (engine updates / lane steps), core use (CPU /
(wall x cores)) and CPU / (updates x ns), the ratio that the machine's load does not change (what the
lanes, the padding and the rest of a run cost over the kernel with every lane busy). In ``stream`` the protocols share lanes and processes, so lane and core use are the
study's, and a protocol's wall time is its first run's start to its last run's end (they overlap).
The load average is printed beside every figure: only ratios measured in one run count.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from motionlearn.learning import nn
from motionlearn.study.batched import Job, network_widths
from motionlearn.study.experiment import plan
from motionlearn.core.spec import ExperimentSpec, MlpNetworkSpec

QUICK_PROTOCOLS = ("nn-independent", "nn-dependent", "nn-seeded", "nn-capacity")
QUICK_SETS = {"training.size": 30, "network.max_iterations": 20000, "training.test_targets": 10}
"""Sizes at which training is most of the quick study's time (at 10 patterns and 2,000 epochs the processes'
start-up was: 7.5 M updates, 0.3 s of bound against about a minute of wall)."""
QUICK_RUNS = 4


def full_lane_ns(
    hidden: tuple[int, int], width: int, epochs: int = 150, repeats: int = 3, lanes: int | None = None
) -> float:
    """CPU ns per pattern update of the lane kernel with every lane busy: ``lanes`` calls of 3 independent
    joints on 40 patterns that never stop early, jobs padded to ``width`` inputs (the study's engines')."""
    from bench.trainer import JOINTS, PATTERNS, _best_cpu_time, _data

    spec = MlpNetworkSpec(hidden=hidden, error_limit=1e-300, max_iterations=epochs)
    W = lanes or nn.TrainingEngine(spec, JOINTS).W
    sets = [_data(seed=s) for s in range(W)]

    def run(sp: Any = spec) -> None:
        states = [nn.NetworkState.init(np.random.default_rng(10 + s), JOINTS, sp) for s in range(W)]
        nn.TrainingEngine(sp, JOINTS, lanes=W, inputs=width).train_many(
            [(st, i, t, t) for st, (i, t) in zip(states, sets)]
        )

    run(spec.model_copy(update={"max_iterations": 1}))  # compile
    return 1e9 * _best_cpu_time(run, repeats) / (W * JOINTS * PATTERNS * epochs)


def study_specs(quick: bool, runs: int | None, protocols: list[str] | None, overrides: dict) -> list[ExperimentSpec]:
    from services.studies.reproduce import study_specs as reproduce_specs
    from motionlearn.study.protocols.registry import PROTOCOLS

    names = list(protocols or (QUICK_PROTOCOLS if quick else PROTOCOLS))
    sets = {**(QUICK_SETS if quick else {}), **overrides}
    return reproduce_specs(names, runs or (QUICK_RUNS if quick else 30), 0, sets)


def _load() -> float:
    return os.getloadavg()[0]


def _sum_updates(stats: list[dict]) -> dict[tuple[str, tuple[int, ...]], int]:
    out: dict[tuple[str, tuple[int, ...]], int] = {}
    for one in stats:
        for key, n in one.get("updates", {}).items():
            key = (key[0], tuple(key[1]))
            out[key] = out.get(key, 0) + int(n)
    return out


def run_mode(mode: str, specs: list[ExperimentSpec], workers: int) -> dict:
    """One way of running the study: wall, per protocol spans / walls, the tasks' stats."""
    from motionlearn.study.runner import run_experiment, run_study

    load0, t0 = _load(), time.perf_counter()
    per: dict[str, dict] = {}
    if mode == "stream":
        stats: list[dict] = []
        outcomes = run_study(specs, workers=workers, stats=stats)
        for spec, outcome in zip(specs, outcomes):
            per[spec.protocol] = {"wall_s": outcome.wall_seconds, "runs": len(outcome.results), "stats": None}
        tasks = stats
    else:
        tasks = []
        for spec in specs:
            mine: list[dict] = []
            w = time.perf_counter()
            outcome = run_experiment(spec, workers=workers, batch=max(2, -(-spec.runs // workers)), stats=mine)
            per[spec.protocol] = {"wall_s": time.perf_counter() - w, "runs": len(outcome.results), "stats": mine}
            tasks += mine
    wall = time.perf_counter() - t0
    return {"mode": mode, "wall_s": wall, "load_before": load0, "load_after": _load(), "per": per, "tasks": tasks}


def _uses(tasks: list[dict], wall: float, workers: int) -> tuple[float, float, float]:
    """(lane use, core use, CPU seconds) of these tasks."""
    updates = sum(int(t.get("engine_updates", 0)) for t in tasks)
    lane_steps = sum(int(t.get("engine_lane_steps", 0)) for t in tasks)
    cpu = sum(float(t.get("cpu_seconds", 0.0)) for t in tasks)
    return (updates / lane_steps if lane_steps else float("nan")), cpu / max(wall * workers, 1e-9), cpu


def report(result: dict, ns: dict[tuple[int, ...], float], workers: int) -> dict:
    """The bound and ratios of one mode (module doc), printed."""
    updates = _sum_updates(result["tasks"])
    bound = {p: sum(n * ns[h] * 1e-9 for (q, h), n in updates.items() if q == p) / workers for p in result["per"]}
    total_updates = sum(updates.values())
    total_bound = sum(bound.values())
    lane, core, cpu = _uses(result["tasks"], result["wall_s"], workers)
    cpu_ratio = cpu / max(total_bound * workers, 1e-9)
    mode = result["mode"]
    print(
        f"\n{mode}: wall {result['wall_s']:.1f} s, {total_updates:,} pattern updates, bound {total_bound:.1f} s "
        f"(updates x ns / {workers} cores), wall / bound {result['wall_s'] / max(total_bound, 1e-9):.2f}; "
        f"lane use {lane:.1%}, core use {core:.1%}, CPU {cpu:.1f} s = {cpu_ratio:.2f} x updates x ns; "
        f"load {result['load_before']:.2f} -> {result['load_after']:.2f}"
    )
    rows = []
    for protocol, info in result["per"].items():
        n = sum(v for (q, _), v in updates.items() if q == protocol)
        if info["stats"] is not None:
            p_lane, p_core, p_cpu = _uses(info["stats"], info["wall_s"], workers)
        else:
            p_lane, p_core, p_cpu = float("nan"), float("nan"), float("nan")
        ratio = info["wall_s"] / bound[protocol] if bound[protocol] else float("nan")
        rows.append(
            {
                "protocol": protocol,
                "runs": info["runs"],
                "updates": n,
                "bound_s": bound[protocol],
                "wall_s": info["wall_s"],
                "ratio": ratio,
                "lane_use": p_lane,
                "core_use": p_core,
                "cpu_ratio": p_cpu / max(bound[protocol] * workers, 1e-9),
            }
        )
        shared = " (lanes and cores shared)" if info["stats"] is None else ""
        print(
            f"  {protocol:<17}{info['runs']:>4} runs {n:>15,} updates  bound {bound[protocol]:8.1f} s  "
            f"wall {info['wall_s']:8.1f} s  ratio {ratio:5.2f}  lane use {p_lane:6.1%}  core use {p_core:6.1%}  "
            f"CPU / (updates x ns) {rows[-1]['cpu_ratio']:5.2f}{shared}"
        )
    return {
        "mode": mode,
        "wall_s": result["wall_s"],
        "updates": total_updates,
        "bound_s": total_bound,
        "ratio": result["wall_s"] / max(total_bound, 1e-9),
        "lane_use": lane,
        "core_use": core,
        "cpu_s": cpu,
        "cpu_ratio": cpu_ratio,
        "load_before": result["load_before"],
        "load_after": result["load_after"],
        "protocols": rows,
    }


def main(
    quick: bool,
    runs: int | None,
    protocols: list[str] | None,
    overrides: dict,
    workers: int | None,
    modes: list[str],
    repeats: int = 3,
) -> dict:
    from motionlearn.study.runner import default_workers

    workers = workers or default_workers()
    specs = study_specs(quick, runs, protocols, overrides)
    widths = network_widths(Job(s, c.index, 0, cells) for s in specs for cells in [plan(s)] for c in cells)
    print(
        f"study: {len(specs)} protocols, {sum(len(plan(s)) * s.runs for s in specs)} runs, {workers} processes; "
        f"engine widths {[(k[0], w) for k, w in widths.items()]}; load {_load():.2f}",
        flush=True,
    )
    results = [run_mode(mode, specs, workers) for mode in modes]
    load0 = _load()
    ns = {key[0]: full_lane_ns(key[0], width, repeats=repeats) for key, width in widths.items()}
    print(
        "full-lane ns per update (lanes busy, jobs padded to the engines' width), this process: "
        + ", ".join(f"{list(h)}: {v:.1f}" for h, v in ns.items())
        + f"; load {load0:.2f} -> {_load():.2f}"
    )
    reports = [report(r, ns, workers) for r in results]
    if len(reports) == 2:
        same = reports[0]["updates"] == reports[1]["updates"]
        print(
            f"\nsame pattern updates in both modes: {same}; wall cells / stream "
            f"{reports[0]['wall_s'] / reports[1]['wall_s']:.2f}x"
        )
    return {"ns_per_update": {str(list(h)): v for h, v in ns.items()}, "workers": workers, "reports": reports}
