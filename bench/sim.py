"""Fitness evaluations per second: batched simulator and exact table against the per-individual loop.

Run: ``python -m bench.sim`` (``--quick`` for a shorter run). ``main()`` returns the figures.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from motionlearn.search.fitness import ReachProblem
from motionlearn.arm.sim import _TABLE_CACHE, ResponseTable, Simulator
from motionlearn.core.spec import RunConfig


def _best_time(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main(quick: bool = False, verbose: bool = True, tiny: bool = False) -> dict:
    """``quick``: shorter runs; ``tiny``: the tiniest sizes, every path once, figures meaningless (``python -m bench
    --quick``, the test suite's smoke test of the benches)."""
    quick = quick or tiny
    cfg = RunConfig()  # 3 DOF, B = 5, default plants and controller, 400 RK4 steps
    target = np.array([120.0, 90.0])
    rng = np.random.default_rng(0)
    simulate = ReachProblem(cfg, target, evaluation="simulate")
    L = simulate.genome_length
    rows: list[tuple[str, float, str]] = []
    figures: dict = {"joints": cfg.robot.joints, "bits": cfg.haea.bits, "steps": cfg.sim.steps}

    # The straightforward loop: one individual at a time, pure Python floats.
    n_loop = 4 if tiny else 20 if quick else 100
    loop_genomes = rng.integers(0, 2, (n_loop, L)).astype(np.uint8)
    start = time.perf_counter()
    loop_fitness = simulate.evaluate_reference(loop_genomes)
    loop_rate = n_loop / (time.perf_counter() - start)
    figures["loop_evals_per_s"] = loop_rate
    rows.append(("per-individual Python loop", loop_rate, f"{n_loop} individuals"))

    worst_diff = float(np.abs(simulate.evaluate(loop_genomes) - loop_fitness).max())
    for population in (12, 1000):
        genomes = rng.integers(0, 2, (population, L)).astype(np.uint8)
        seconds = _best_time(lambda g=genomes: simulate.evaluate(g), 1 if quick else 3)
        rate = population / seconds
        check = genomes[: min(population, n_loop)]
        worst_diff = max(worst_diff, float(np.abs(simulate.evaluate(check) - simulate.evaluate_reference(check)).max()))
        figures[f"batched_P{population}_evals_per_s"] = rate
        figures[f"batched_P{population}_speedup"] = rate / loop_rate
        rows.append((f"batched simulator, P = {population}", rate, f"{rate / loop_rate:,.0f}x the loop"))
    figures["max_abs_diff_batched_vs_loop"] = worst_diff

    # The exact table: build once (timed from an empty cache), then look up.
    _TABLE_CACHE.clear()
    start = time.perf_counter()
    ResponseTable.build(Simulator.from_config(cfg), cfg.haea.bits)
    figures["table_build_s"] = time.perf_counter() - start
    table = ReachProblem(cfg, target, evaluation="table")
    for population in (12, 1000) if tiny else (12, 1000, 200_000 if quick else 1_000_000):
        genomes = rng.integers(0, 2, (population, L)).astype(np.uint8)
        table.evaluate(genomes)  # warm up
        seconds = _best_time(lambda g=genomes: table.evaluate(g), 3 if quick else 5)
        rate = population / seconds
        figures[f"table_P{population}_evals_per_s"] = rate
        rows.append((f"exact table, P = {population:,}", rate, f"{rate / loop_rate:,.0f}x the loop"))
    check = rng.integers(0, 2, (200 if tiny else 2000, L)).astype(np.uint8)
    figures["table_equals_simulate"] = bool(np.array_equal(table.evaluate(check), simulate.evaluate(check)))

    figures["goal_speedup_100x_met"] = figures["batched_P1000_speedup"] >= 100
    figures["goal_table_1M_per_s_met"] = max(v for k, v in figures.items() if k.startswith("table_P")) >= 1e6
    if verbose:
        print(f"Fitness evaluations, {cfg.robot.joints} DOF, B = {cfg.haea.bits}, {cfg.sim.steps} RK4 steps each")
        print(f"{'method':<34}{'evals/s':>14}  note")
        for name, rate, note in rows:
            print(f"{name:<34}{rate:>14,.0f}  {note}")
        print(f"table build (2^{cfg.haea.bits} codes x distinct plants): {figures['table_build_s'] * 1e3:.1f} ms")
        print(f"batched vs loop: max |difference| = {worst_diff:.1e} (must be <= 1e-12)")
        print(f"table vs simulate on 2000 genomes: identical = {figures['table_equals_simulate']}")
        print(
            f"goals: batched P=1000 >= 100x loop: {figures['goal_speedup_100x_met']}; "
            f"table >= 1,000,000 evals/s: {figures['goal_table_1M_per_s_met']}"
        )
    if worst_diff > 1e-12 or not figures["table_equals_simulate"]:
        raise SystemExit("bench.sim: the fast paths disagree with the reference")
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repetitions and a smaller table batch")
    main(quick=parser.parse_args().quick)
