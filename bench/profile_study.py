"""Where the time of the network protocols goes at source parameters, and how much work they do.

Run: ``.venv/bin/python -m bench.profile_study [--joints 2 3] [--protocols nn-independent ...]
[--set network.max_iterations=2000 ...] [--seed 0] [--run 0] [--cprofile] [--dump DIR] [--json]``.

One run of each protocol's robot cell (``execute_run``, as ``bench.nn_runs``) with
every part timed (wall ``perf_counter`` and CPU ``process_time``) by wrapping the
functions the training process calls:

- simulation: ``Simulator._run`` (the batched closed loop: response table build,
  test) and ``ResponseTable.final_positions`` (the lookups HAEA's fitness does);
- HAEA bookkeeping: ``run_haea`` minus the simulation inside it;
- network training: ``nn.train``;
- other: the rest of the run (fitness terms outside HAEA, set handling, records...).

Work counted per ``nn.train`` call (each call is logged): epochs per joint,
pattern updates (= epochs x set size, summed over joints), whether the call was
the one with the new sample ("add", failing when some joint ends at I_NN above
e_NN) or the retraining after a removal ("retrain"). Reported: joint-epochs and
pattern updates per run, the fraction of them in failing "add" calls and in
"retrain" calls, the CPU time per pattern update inside ``train``, and the lane
utilization a joints-in-lockstep trainer would have: updates / (joints x the
largest joint's updates, per call).

``--kernel scalar`` times the scalar kernel (the reference the others equal: same numbers);
``--batch R`` instead trains runs 0..R-1 of each cell together (``motionlearn.study.batched``, one
engine) and reports the engine's lane use and CPU per pattern update in those real runs;
``--precision`` runs an option. ``--study`` (``--quick``: a small one) runs a whole study and reports its
bound, pattern updates x full-lane ns per update / cores, against its wall time (``bench.study_bound``). ``--cprofile`` also runs each run under cProfile and prints the top functions
by own time (cProfile inflates many-call Python code such as HAEA's; the shares
above come from the timers, measured in a separate run). ``--dump DIR`` saves
each run's complete train-call log (state before and after, the set, the
report) as ``DIR/<protocol>-<joints>dof.npz`` for ``bench.trainer --replay``,
which replays the real calls on the current kernel and checks the results bit
for bit.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from motionlearn.learning import nn, training
from motionlearn.study.experiment import execute_run, plan
from motionlearn.arm.sim import ResponseTable, Simulator
from motionlearn.core.spec import ExperimentSpec
from motionlearn.core.paths import parse_set_args

NAMES = ("nn-independent", "nn-dependent", "nn-seeded")
CAPACITY = "nn-capacity"  # 3 DOF only; one row per hidden-size cell


class _Clock:
    """Wall and CPU seconds of a part; nested parts (simulation inside HAEA) are tracked apart."""

    def __init__(self) -> None:
        self.wall = 0.0
        self.cpu = 0.0
        self.calls = 0

    def add(self, wall: float, cpu: float) -> None:
        self.wall += wall
        self.cpu += cpu
        self.calls += 1


class Probe:
    def __init__(self, dump: bool = False) -> None:
        self.clocks = {k: _Clock() for k in ("haea", "sim_in_haea", "sim", "train")}
        self.in_haea = 0
        self.phase = "add"
        self.calls: list[dict] = []
        self.dump = dump
        self.log: dict[str, list[np.ndarray]] = {}

    def timed(self, key: str, fn):
        probe = self

        def wrapper(*args, **kwargs):
            w0, c0 = time.perf_counter(), time.process_time()
            if key == "haea":
                probe.in_haea += 1
            try:
                return fn(*args, **kwargs)
            finally:
                w, c = time.perf_counter() - w0, time.process_time() - c0
                if key == "haea":
                    probe.in_haea -= 1
                if key == "sim" and probe.in_haea:
                    probe.clocks["sim_in_haea"].add(w, c)
                probe.clocks[key].add(w, c)

        return wrapper

    def train(self, fn, precision: str = "float64", kernel: str = "auto"):
        probe = self

        def wrapper(state, inputs, upstream, targets, spec):
            if precision != "float64":  # the option, on a copy of the run's spec
                spec = spec.model_copy(update={"precision": precision})
            before = (state.params.copy(), state.velocity.copy()) if probe.dump else None
            w0, c0 = time.perf_counter(), time.process_time()
            report = fn(state, inputs, upstream, targets, spec, kernel=kernel)
            w, c = time.perf_counter() - w0, time.process_time() - c0
            probe.clocks["train"].add(w, c)
            n = int(np.asarray(inputs).shape[0])
            epochs = np.asarray(report.epochs, dtype=np.int64)
            probe.calls.append({
                "phase": probe.phase, "n": n, "epochs": epochs.tolist(),
                "converged": np.asarray(report.converged).tolist(), "cpu_s": c, "wall_s": w,
            })  # fmt: skip
            probe.phase = "retrain"  # the next call of this step, if any, is the retraining
            if probe.dump:
                i = len(probe.calls) - 1
                up = np.zeros_like(targets) if upstream is None else np.asarray(upstream, dtype=np.float64)
                for name, arr in (("params_before", before[0]), ("velocity_before", before[1]),
                                  ("params_after", state.params), ("velocity_after", state.velocity),
                                  ("inputs", inputs), ("upstream", up), ("targets", targets),
                                  ("epochs", epochs), ("error", report.error),
                                  ("converged", report.converged)):  # fmt: skip
                    probe.log.setdefault(name, []).append(np.array(arr, copy=True))
                probe.log.setdefault("call", []).append(np.array([i]))
            return report

        return wrapper

    def step(self, fn):
        probe = self

        def wrapper(proc, *args, **kwargs):
            probe.phase = "add"
            return fn(proc, *args, **kwargs)

        return wrapper


@contextmanager
def instrumented(probe: Probe, kernel: str = "auto", precision: str = "float64"):
    saved = {
        "run_haea": training.run_haea,
        "train": nn.train,
        "sim_run": Simulator._run,
        "table": ResponseTable.final_positions,
        "step": training.TrainingProcess.step,
    }
    training.run_haea = probe.timed("haea", saved["run_haea"])
    nn.train = probe.train(saved["train"], precision, kernel)
    Simulator._run = probe.timed("sim", saved["sim_run"])
    ResponseTable.final_positions = probe.timed("sim", saved["table"])
    training.TrainingProcess.step = probe.step(saved["step"])
    try:
        yield
    finally:
        training.run_haea = saved["run_haea"]
        nn.train = saved["train"]
        Simulator._run = saved["sim_run"]
        ResponseTable.final_positions = saved["table"]
        training.TrainingProcess.step = saved["step"]


def work_figures(calls: list[dict], joints: int) -> dict:
    """Epochs, pattern updates, where they go, lane utilization of a joints-in-lockstep trainer."""
    epochs = np.array([c["epochs"] for c in calls], dtype=np.int64).reshape(-1, joints)
    n = np.array([c["n"] for c in calls], dtype=np.int64)
    failing = np.array([c["phase"] == "add" and not all(c["converged"]) for c in calls])
    retrain = np.array([c["phase"] == "retrain" for c in calls])
    accepted = ~failing & ~retrain
    joint_epochs = epochs.sum(axis=1)
    updates = joint_epochs * n
    lockstep_updates = epochs.max(axis=1) * n * joints
    total_updates = int(updates.sum())
    at_limit = [
        int((np.array(c["epochs"]) == max(c["epochs"])).sum())
        for c in calls
        if c["phase"] == "add" and not all(c["converged"])
    ]
    fail_joints = [
        int((~np.array(c["converged"])).sum()) for c in calls if c["phase"] == "add" and not all(c["converged"])
    ]
    cpu = sum(c["cpu_s"] for c in calls)

    def frac(mask, of):
        return float(of[mask].sum() / of.sum()) if of.sum() else float("nan")

    return {
        "train_calls": len(calls),
        "failing_calls": int(failing.sum()),
        "joint_epochs": int(joint_epochs.sum()),
        "pattern_updates": total_updates,
        "epochs_fraction_failing": frac(failing, joint_epochs),
        "epochs_fraction_retrain": frac(retrain, joint_epochs),
        "epochs_fraction_accepted": frac(accepted, joint_epochs),
        "updates_fraction_failing": frac(failing, updates),
        "updates_fraction_retrain": frac(retrain, updates),
        "mean_set_size_per_update": float(updates.sum() / joint_epochs.sum()) if joint_epochs.sum() else float("nan"),
        "failing_calls_joints_not_converged_histogram": np.bincount(fail_joints, minlength=joints + 1).tolist(),
        "failing_calls_joints_at_max_epochs_histogram": np.bincount(at_limit, minlength=joints + 1).tolist(),
        "lockstep_lane_utilization": float(total_updates / lockstep_updates.sum())
        if lockstep_updates.sum()
        else float("nan"),
        "train_cpu_s": cpu,
        "train_ns_per_update": 1e9 * cpu / total_updates if total_updates else float("nan"),
    }


def _spec_cells(protocol: str, joints: int, overrides: dict, seed: int):
    extra = {} if protocol == CAPACITY else {"robot.joints": joints}
    spec = ExperimentSpec(protocol=protocol, runs=1, seed=seed, set={**overrides, **extra})
    return spec, plan(spec)


def profile_run(protocol: str, joints: int, overrides: dict, seed: int, run: int, dump: Path | None = None,
                cell_index: int = 0, kernel: str = "auto", precision: str = "float64") -> dict:  # fmt: skip
    spec, cells = _spec_cells(protocol, joints, overrides, seed)
    cell = cells[cell_index]
    probe = Probe(dump=dump is not None)
    with instrumented(probe, kernel, precision):
        w0, c0 = time.perf_counter(), time.process_time()
        result = execute_run(spec, cell.index, run, cells=cells)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    k = probe.clocks
    sim_cpu = k["sim"].cpu
    parts_cpu = {
        "simulation": sim_cpu,
        "haea_bookkeeping": k["haea"].cpu - k["sim_in_haea"].cpu,
        "network_training": k["train"].cpu,
    }
    parts_cpu["other"] = cpu - sum(parts_cpu.values())
    m = result.metrics
    joints = cell.config.robot.joints
    row = {
        "protocol": protocol,
        "cell": cell.label,
        "kernel": kernel,
        "precision": precision,
        "joints": joints,
        "hidden": list(getattr(cell.config.network, "hidden", ())),
        "TS_size": cell.config.training.size,
        "wall_s": wall,
        "cpu_s": cpu,
        "parts_cpu_s": parts_cpu,
        "shares_cpu": {name: v / cpu for name, v in parts_cpu.items()},
        "haea_calls": k["haea"].calls,
        "TS_Total": m["TS_Total"],
        "targets_tried": m["targets_tried"],
        "DT_m": m["DT_m"],
        "f_m": m["f_m"],
        "epochs_total": m["epochs_total"],
        **work_figures(probe.calls, joints),
        "load_average_1min": os.getloadavg()[0],
    }
    if dump is not None:
        dump.mkdir(parents=True, exist_ok=True)
        arrays = {}
        for name, items in probe.log.items():
            arrays[name] = np.concatenate([np.asarray(a).reshape(-1) for a in items]) if items else np.zeros(0)
        arrays["n"] = np.array([c["n"] for c in probe.calls], dtype=np.int64)
        header = {"protocol": protocol, "joints": joints, "network": cell.config.network.model_dump(mode="json"),
                  "metrics": {k: m[k] for k in ("DT_m", "f_m", "TS_Total", "epochs_total")}}  # fmt: skip
        arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        h = "x".join(map(str, getattr(cell.config.network, "hidden", ("rbf",))))
        path = dump / (f"{protocol}-{h}.npz" if protocol == CAPACITY else f"{protocol}-{joints}dof.npz")
        np.savez_compressed(path, **arrays)
        row["dump"] = str(path)
    return row


def cprofile_run(protocol: str, joints: int, overrides: dict, seed: int, run: int, top: int = 25,
                 cell_index: int = 0, kernel: str = "auto", precision: str = "float64") -> str:  # fmt: skip
    spec, cells = _spec_cells(protocol, joints, overrides, seed)
    prof = cProfile.Profile(time.process_time)
    with instrumented(Probe(), kernel, precision):
        prof.enable()
        execute_run(spec, cells[cell_index].index, run, cells=cells)
        prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats("tottime").print_stats(top)
    return out.getvalue()


def _print(row: dict) -> None:
    s = row["shares_cpu"]
    print(
        f"{row['protocol']:<15}{row['joints']:>2} DOF {str(row['hidden']):<9} wall {row['wall_s']:7.1f} s  cpu {row['cpu_s']:7.1f} s | "
        f"train {s['network_training']:6.1%}  sim {s['simulation']:6.2%}  haea {s['haea_bookkeeping']:6.2%}  other {s['other']:6.2%}"
    )
    print(
        f"    calls {row['train_calls']} (failing {row['failing_calls']}), joint-epochs {row['joint_epochs']:,}, "
        f"pattern updates {row['pattern_updates']:,} (mean set {row['mean_set_size_per_update']:.1f}); "
        f"epochs in failing calls {row['epochs_fraction_failing']:.1%}, in retrains {row['epochs_fraction_retrain']:.1%}"
    )
    print(
        f"    {row['train_ns_per_update']:.0f} ns CPU per update; failing calls by joints not converged "
        f"{row['failing_calls_joints_not_converged_histogram']}; lockstep lane utilization "
        f"{row['lockstep_lane_utilization']:.1%}; TS_Total {row['TS_Total']}, DT_m {row['DT_m']:.2f}; "
        f"load {row['load_average_1min']:.1f}",
        flush=True,
    )


def batch_run(
    protocol: str, joints: int, overrides: dict, seed: int, runs: int, cell_index: int = 0, precision: str = "float64"
) -> dict:
    """Runs 0 .. runs-1 of the cell trained together (``motionlearn.study.batched``, one engine): CPU and
    wall time, the engine's lane use and CPU per update (training is 93-99 % of an nn run, so
    CPU / updates is an upper bound of the kernel's cost per update), the runs' main metrics."""
    from motionlearn.study.batched import execute_runs

    extra = {} if precision == "float64" else {"network.precision": precision}
    spec, cells = _spec_cells(protocol, joints, {**overrides, **extra}, seed)
    spec = spec.model_copy(update={"runs": runs})
    stats: dict = {}
    w0, c0 = time.perf_counter(), time.process_time()
    results = execute_runs(spec, cell_index, range(runs), cells=cells, stats=stats)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    cell = cells[cell_index]
    row = {
        "protocol": protocol, "cell": cell.label, "joints": cell.config.robot.joints,
        "hidden": list(getattr(cell.config.network, "hidden", ())), "precision": precision, "runs": runs, "wall_s": wall, "cpu_s": cpu,
        **stats, "lane_use": stats["engine_updates"] / max(stats["engine_steps"] * stats["engine_lanes"], 1),
        "cpu_ns_per_update": 1e9 * cpu / max(stats["engine_updates"], 1),
        "DT_m": [results[r].metrics["DT_m"] for r in sorted(results)],
        "TS_Total": [results[r].metrics["TS_Total"] for r in sorted(results)],
        "load_average_1min": os.getloadavg()[0],
    }  # fmt: skip
    print(f"{protocol:<15}{row['joints']:>2} DOF {str(row['hidden']):<9} {runs} runs together: wall {wall:7.1f} s  "
          f"cpu {cpu:7.1f} s | {stats['engine_updates']:,} updates in {stats['engine_lanes']} lanes, lane use "
          f"{row['lane_use']:.1%}, {row['cpu_ns_per_update']:.0f} ns CPU per update; load {row['load_average_1min']:.1f}",
          flush=True)  # fmt: skip
    return row


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m bench.profile_study", description=__doc__.split("\n\n")[0])
    parser.add_argument("--joints", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--protocols", nargs="+", default=list(NAMES), choices=NAMES + (CAPACITY,),
                        help=f"{CAPACITY} runs its four 3-DOF cells whatever --joints says")  # fmt: skip
    parser.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run", type=int, default=0)
    parser.add_argument(
        "--kernel", default="auto", choices=nn.KERNELS, help="compiled path (same float64 numbers; scalar: one lane)"
    )
    parser.add_argument("--precision", default="float64", choices=nn.PRECISIONS)
    parser.add_argument("--cprofile", action="store_true", help="also run each under cProfile, print the top functions")
    parser.add_argument("--cprofile-only", action="store_true", help="only the cProfile run (no timed run)")
    parser.add_argument("--dump", type=Path, default=None, help="save every run's train-call log in this directory")
    parser.add_argument("--json", type=Path, default=None, help="write the rows to this JSON file")
    parser.add_argument(
        "--batch",
        type=int,
        default=0,
        metavar="R",
        help="instead: runs 0..R-1 of each cell trained together (one engine): lane use, ns/update",
    )
    parser.add_argument(
        "--study", action="store_true", help="instead: a whole study's bound against its wall time (bench.study_bound)"
    )
    parser.add_argument("--quick", action="store_true", help="--study: the small study (4 nn protocols, 4 runs)")
    parser.add_argument("--runs", type=int, default=None, help="--study: runs per protocol")
    parser.add_argument("--workers", type=int, default=None, help="--study: processes (default: the cores)")
    parser.add_argument(
        "--mode",
        default="both",
        choices=("both", "stream", "cells"),
        help="--study: the whole study in one queue, each experiment in turn by cells, or both",
    )
    args = parser.parse_args(argv)
    overrides = parse_set_args(args.overrides)
    if args.study:
        from bench import study_bound

        explicit = [a for a in (argv if argv is not None else __import__("sys").argv[1:]) if a == "--protocols"]
        out = study_bound.main(
            args.quick,
            args.runs,
            args.protocols if explicit else None,
            overrides,
            args.workers,
            ["cells", "stream"] if args.mode == "both" else [args.mode],
        )
        if args.json:
            args.json.write_text(json.dumps(out, indent=1, default=str))
        return [out]
    rows = []
    for name in args.protocols:
        todo = (
            [(3, c) for c in range(len(_spec_cells(name, 3, overrides, args.seed)[1]))]
            if name == CAPACITY
            else [(j, 0) for j in args.joints]
        )
        for joints, cell_index in todo:
            if args.batch:
                rows.append(batch_run(name, joints, overrides, args.seed, args.batch, cell_index, args.precision))
            elif not args.cprofile_only:
                row = profile_run(name, joints, overrides, args.seed, args.run, args.dump, cell_index, args.kernel,
                                  args.precision)  # fmt: skip
                rows.append(row)
                _print(row)
            if (args.cprofile or args.cprofile_only) and not args.batch:
                print(cprofile_run(name, joints, overrides, args.seed, args.run, cell_index=cell_index,
                                   kernel=args.kernel, precision=args.precision), flush=True)  # fmt: skip
            if args.json:
                args.json.write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
