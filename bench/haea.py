"""Benchmark HAEA's own bookkeeping: batched ``run_haea`` against the per-individual reference loop.

Run: ``.venv/bin/python -m bench.haea``. The problem is OneMax (a row sum), so
evaluation is nearly free; the time spent inside ``evaluate`` is measured and
subtracted anyway, so "bookkeeping" is HAEA alone. Both implementations run in
the same process, on the same genome length, so their ratio is meaningful.
"""

from __future__ import annotations

import time

import numpy as np

from motionlearn.search.haea import run_haea_reference, run_haea
from motionlearn.core.spec import HaeaSpec

GENOME_LENGTH = 15  # 3 DOF x 5 bits, the haea-robots default


class TimedOneMax:
    """A trivially cheap problem that also accounts the time spent evaluating."""

    def __init__(self, length: int):
        self.genome_length = length
        self.seconds = 0.0

    def evaluate(self, genomes):
        start = time.perf_counter()
        out = genomes.sum(axis=1, dtype=np.int64).astype(np.float64)
        self.seconds += time.perf_counter() - start
        return out


def _measure(runner, population: int, generations: int, repeats: int) -> dict[str, float]:
    spec = HaeaSpec(population=population, generations=generations, bits=5, f_min=None)
    best_total = best_bookkeeping = float("inf")
    for seed in range(repeats):
        problem = TimedOneMax(GENOME_LENGTH)
        start = time.perf_counter()
        result = runner(problem, spec, np.random.default_rng(seed))
        total = time.perf_counter() - start
        assert result.generations == generations
        best_total = min(best_total, total)
        best_bookkeeping = min(best_bookkeeping, total - problem.seconds)
    return {
        "generations_per_second": generations / best_total,
        "bookkeeping_ms_per_generation": 1e3 * best_bookkeeping / generations,
    }


SIZES = ((12, 2000, 300), (100, 1000, 40))
"""(population, generations of the batched run, generations of the reference loop)."""
TINY_SIZES = ((12, 20, 3), (100, 10, 2))
"""``python -m bench --quick``: every path once, the figures meaningless."""


def main(repeats: int = 3, sizes: tuple[tuple[int, int, int], ...] = SIZES) -> dict[str, dict[str, float]]:
    """Figures per population size: batched, reference, and reference/batched bookkeeping ratio."""
    figures: dict[str, dict[str, float]] = {}
    for population, batched_gens, reference_gens in sizes:
        batched = _measure(run_haea, population, batched_gens, repeats)
        reference = _measure(run_haea_reference, population, reference_gens, repeats)
        figures[f"P={population}"] = {
            "batched_generations_per_second": batched["generations_per_second"],
            "batched_bookkeeping_ms_per_generation": batched["bookkeeping_ms_per_generation"],
            "reference_generations_per_second": reference["generations_per_second"],
            "reference_bookkeeping_ms_per_generation": reference["bookkeeping_ms_per_generation"],
            "speedup_bookkeeping": reference["bookkeeping_ms_per_generation"]
            / batched["bookkeeping_ms_per_generation"],
        }
    return figures


if __name__ == "__main__":
    for name, row in main().items():
        print(f"{name} (L = {GENOME_LENGTH})")
        for key, value in row.items():
            print(f"  {key:42s} {value:12.4f}")
