"""Every benchmark behind one entry point: ``python -m bench [--quick | --short] [--only NAME ...] [--json PATH]``.

Runs, in this order, each present module's ``main()`` (each prints its own figures). ``--quick`` runs each at
its tiniest sizes, every bench's code path once, its figures meaningless (the test suite's smoke test of the
benches, ``tests/test_bench.py``); ``--short`` runs shorter benches whose figures still mean something:

- ``sim``: fitness evaluations per second, batched simulator and exact table against the per-individual loop;
- ``haea``: HAEA's bookkeeping per generation, batched against the per-individual reference loop;
- ``trainer``: pattern updates per second, the compiled faithful trainer against the numpy loop;
- ``service``: the service against the library, 1 against 2 Ray CPUs, status polling under load;
- ``service_batch``: the service's worker with a Ray task per run against runs of a cell trained together
  (3-DOF nn-dependent; ``--short``: 6 runs at reduced sizes);
- ``nn_runs``: one run of nn-independent and nn-seeded on the 2-DOF robot at reduced sizes (a small
  selection: ``python -m bench.nn_runs`` measures any protocol and robot at source parameters).

Then it prints every figure that compares two things measured in the same run as a ratio (the speedups,
the service's overhead, the shares of a run's time), so figures from different machines or loads can be
compared without their absolute speeds. A bench that fails is reported and the others still run (exit 1).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
import traceback
from typing import Any, Callable

Ratio = tuple[str, float, str]
"""(what, ratio, how it reads)"""

NN_SELECTION = ["--protocols", "nn-independent", "nn-seeded", "--joints", "2"]
NN_SETS = {
    "full": ["training.size=20", "network.max_iterations=5000", "training.test_targets=200"],
    "short": ["training.size=8", "network.max_iterations=1000", "training.test_targets=50"],
    "quick": ["training.size=2", "network.max_iterations=10", "training.test_targets=5"],
}
NN_WARM_UP = ["--protocols", "nn-independent", "nn-seeded", "--joints", "2", "--json", "--set", *NN_SETS["quick"]]
SIZES = ("full", "short", "quick")
"""``--short``: shorter runs whose figures still mean something; ``--quick``: the tiniest sizes, every
bench's code path once (its figures mean nothing: the test suite's check that the benches still run
against the code they measure; most of its time is the four services' start-up)."""
SERVICE_QUICK_SETS = {"haea.generations": 10}
"""bench.service at ``--quick``: runs of 10 generations instead of 100."""


# ------------------------------------------------------------------ calling each bench


def _run_sim(module: Any, size: str) -> dict:
    return module.main(quick=size != "full", verbose=True, tiny=size == "quick")


def _run_haea(module: Any, size: str) -> dict:
    if size == "quick":
        figures = module.main(repeats=1, sizes=module.TINY_SIZES)
    else:
        figures = module.main(repeats=1 if size == "short" else 3)
    for name, row in figures.items():  # bench.haea prints only when run as a script
        print(f"{name} (L = {module.GENOME_LENGTH})")
        for key, value in row.items():
            print(f"  {key:42s} {value:12.4f}")
    return figures


def _run_trainer(module: Any, size: str) -> dict:
    return module.main(quick=size != "full", verbose=True, tiny=size == "quick")


def _run_service(module: Any, size: str) -> dict:
    if size == "quick":
        figures = module.main(runs=4, pollers=2, poll_interval=0.2, poll_seconds=0.6, sets=SERVICE_QUICK_SETS)
    elif size == "short":
        figures = module.main(runs=8, pollers=50, poll_interval=1.0, poll_seconds=3.0)
    else:
        figures = module.main()
    print(module.table(figures))
    return figures


def _run_service_batch(module: Any, size: str) -> dict:
    sets = {
        "short": {"training.size": 20, "network.max_iterations": 5000, "training.test_targets": 50},
        "quick": dict(module.WARM_UP),
    }.get(size, {})
    figures = module.main(runs={"short": 6, "quick": 2}.get(size, 30), sets=sets)
    print(module.table(figures))
    if not figures["identical_summaries"]:
        raise RuntimeError("the batched worker's summary differs from the one-run-a-task worker's")
    return figures


def _run_nn_runs(module: Any, size: str) -> dict:
    import contextlib
    import io

    if size != "quick":  # compile and cache first: the first run would pay for it
        with contextlib.redirect_stdout(io.StringIO()):
            module.main(NN_WARM_UP)
    return module.main([*NN_SELECTION, "--set", *NN_SETS[size]])


# ------------------------------------------------------------------ the ratios


def _sim_ratios(f: dict) -> list[Ratio]:
    loop = f["loop_evals_per_s"]
    out = [
        (f"sim: batched simulator P={p} / per-individual loop", f[f"batched_P{p}_speedup"], "x faster")
        for p in (12, 1000)
        if f"batched_P{p}_speedup" in f
    ]
    tables = sorted(
        (int(k[len("table_P") : -len("_evals_per_s")]), v)
        for k, v in f.items()
        if k.startswith("table_P") and k.endswith("_evals_per_s")
    )
    for p, rate in tables:
        out.append((f"sim: exact table P={p:,} / per-individual loop", rate / loop, "x faster"))
    if "batched_P1000_evals_per_s" in f and any(p == 1000 for p, _ in tables):
        out.append(
            (
                "sim: exact table / batched simulator, P=1000",
                dict(tables)[1000] / f["batched_P1000_evals_per_s"],
                "x faster",
            )
        )
    return out


def _haea_ratios(f: dict) -> list[Ratio]:
    return [
        (f"haea: reference / batched bookkeeping per generation, {name}", row["speedup_bookkeeping"], "x faster")
        for name, row in f.items()
    ]


def _trainer_ratios(f: dict) -> list[Ratio]:
    out = []
    for row in f["rows"]:
        h, simd = row["hidden"], row["variants"]["lanes"]
        out.append(
            (f"trainer: compiled (simd) / numpy per-pattern loop, hidden {h}", row["speedup_vs_numpy"], "x faster")
        )
        out.append(
            (f"trainer: simd / scalar kernel, {f['joints']} joints, hidden {h}", simd["speedup_vs_scalar"], "x faster")
        )
        out.append(
            (
                f"trainer: simd GFLOP/s (exp counted) / 1-thread matmul peak, hidden {h}",
                simd["fraction_of_peak_with_exp"],
                "of peak",
            )
        )
        for option in ("float32", "f32-fma"):
            out.append(
                (
                    f"trainer: {option} option / simd float64, hidden {h}",
                    simd["ns_per_update"] / row["variants"][option]["ns_per_update"],
                    "x faster",
                )
            )
    return out


def _service_ratios(f: dict) -> list[Ratio]:
    o, s = f["overhead"], f["scaling"]
    cpus = f.get("ray_cpus")
    return [
        (
            "service: service / library time, same experiment",
            o["service_seconds"] / o["library_seconds"],
            f"({o['overhead_percent']:+.1f} % overhead)",
        ),
        ("service: service time / ideal (runs x mean run / CPUs)", o["service_seconds"] / o["ideal_seconds"], ""),
        (f"service: 1 Ray CPU / {cpus} Ray CPUs", s["speedup"], "x faster"),
    ]


def _service_batch_ratios(f: dict) -> list[Ratio]:
    return [("service_batch: a Ray task per run / runs of a cell in one task (same numbers)", f["speedup"], "x faster")]


def _nn_ratios(f: dict) -> list[Ratio]:
    out = []
    for key, row in f.items():
        wall = row["wall_s"] or float("nan")
        out.append((f"nn_runs: training share of the run, {key}", row["train_s"] / wall, "of the wall time"))
        out.append((f"nn_runs: HAEA share of the run, {key}", row["haea_s"] / wall, "of the wall time"))
    by_cell: dict[int, dict[str, float]] = {}
    for row in f.values():
        by_cell.setdefault(row["joints"], {})[row["protocol"]] = row["wall_s"]
    for joints, walls in sorted(by_cell.items()):
        if "nn-independent" in walls and "nn-seeded" in walls:
            out.append(
                (
                    f"nn_runs: nn-seeded / nn-independent run time, {joints} DOF",
                    walls["nn-seeded"] / walls["nn-independent"],
                    "",
                )
            )
    return out


BENCHES: dict[str, tuple[Callable[[Any, str], dict], Callable[[dict], list[Ratio]]]] = {
    "sim": (_run_sim, _sim_ratios),
    "haea": (_run_haea, _haea_ratios),
    "trainer": (_run_trainer, _trainer_ratios),
    "service": (_run_service, _service_ratios),
    "service_batch": (_run_service_batch, _service_batch_ratios),
    "nn_runs": (_run_nn_runs, _nn_ratios),
}


def _present(name: str) -> Any | None:
    try:
        return importlib.import_module(f"bench.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"bench.{name}":
            return None
        raise


def _fmt(value: float) -> str:
    if value != value:  # NaN
        return "-"
    if abs(value) >= 100:
        return f"{value:,.0f}"
    if abs(value) >= 10:
        return f"{value:.1f}"
    return f"{value:.3f}" if abs(value) < 1 else f"{value:.2f}"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n\n")[0])
    sizes = parser.add_mutually_exclusive_group()
    sizes.add_argument(
        "--quick",
        action="store_true",
        help="the tiniest sizes: every bench runs once, its figures mean nothing (a test of the benches)",
    )
    sizes.add_argument("--short", action="store_true", help="shorter runs of every bench, figures still meaningful")
    parser.add_argument(
        "--only", nargs="+", choices=list(BENCHES), metavar="NAME", help=f"only these benches ({', '.join(BENCHES)})"
    )
    parser.add_argument("--json", metavar="PATH", help="also write every bench's figures and the ratios as JSON")
    args = parser.parse_args(argv)
    size = "quick" if args.quick else "short" if args.short else "full"

    figures: dict[str, Any] = {}
    ratios: list[Ratio] = []
    failed: dict[str, str] = {}
    seconds: dict[str, float] = {}
    for name in args.only or list(BENCHES):
        module = _present(name)
        if module is None:
            print(f"\n== bench.{name}: not present, skipped")
            continue
        run, extract = BENCHES[name]
        print(f"\n== bench.{name}" + (f" ({size})" if size != "full" else ""), flush=True)
        start = time.perf_counter()
        try:
            figures[name] = run(module, size)
            ratios.extend(extract(figures[name]))
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - report it, run the others
            failed[name] = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
        seconds[name] = time.perf_counter() - start

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\n== ratios (each measured within one run; load average {load:.2f} on {os.cpu_count()} cores)")
    width = max((len(what) for what, _, _ in ratios), default=10)
    for what, value, note in ratios:
        shown = f"{100 * value:.1f} %" if note.startswith("of ") else _fmt(value)
        print(f"{what:<{width}}  {shown:>9} {note}".rstrip())
    print("\n" + ", ".join(f"bench.{n} {s:.0f} s" for n, s in seconds.items()))
    for name, error in failed.items():
        print(f"bench.{name} FAILED: {error}")
    document = {
        "figures": figures,
        "ratios": [{"what": w, "ratio": v, "note": n} for w, v, n in ratios],
        "seconds": seconds,
        "failed": failed,
        "quick": args.quick,
        "size": size,
        "load_average_1min": load,
    }
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(document, fh, indent=1, default=str)
    if failed:
        raise SystemExit(1)
    return document


if __name__ == "__main__":
    main(sys.argv[1:])
