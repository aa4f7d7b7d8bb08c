"""What one float64 core can do without fused multiply-adds, and what the kernels' exponential costs.

The faithful float64 rule rounds every product and every sum (no FMA: its numbers are the reference's bit
for bit), so its arithmetic ceiling is a core's separate multiply and add throughput. Two measurements of it,
in the process that measures the kernel (``bench.trainer``), so that their ratio is of one moment's machine:

- ``nonfma_loop_gflops``: a numba loop of independent ``acc = acc * a + b`` chains on 4-lane vectors, plain
  IEEE arithmetic (LLVM contracts nothing without fast-math), as many chains as hide the adder's latency;
- half the FMA matmul peak (``bench.trainer.matmul_peak_gflops``; an FMA is two flops in one instruction).

``exp_ns``: the kernels' vector exponential (``nn.kernels.vector.vector_exp_nonpositive``: range reduction and
a degree-13 polynomial, bitwise equal to the scalar definition) per value, on data that stays in L1.

Run: ``python -m bench.ceiling`` (or through ``python -m bench.trainer``, which prints the kernel's share).
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from motionlearn.learning.nn.kernels.vector import SCRATCH, madd, vload, vsplat, vstore

CHAINS = 64
"""Independent chains: 16 four-lane vectors, enough to keep two multiply and two add pipes busy through a
multiply's and an add's latency (about 3 cycles each)."""


@njit(cache=True)
def _mul_add_chains(acc: np.ndarray, a: float, b: float, steps: int) -> None:
    """16 four-lane vectors in registers, each ``v * a + b`` a step through the kernels' own ``madd`` (unfused:
    the faithful rule's two roundings), so the loop is the kernels' arithmetic and nothing else."""
    va, vb = vsplat(a, acc, 4), vsplat(b, acc, 4)
    v0 = vload(acc, 0, 4, SCRATCH)
    v1 = vload(acc, 4, 4, SCRATCH)
    v2 = vload(acc, 8, 4, SCRATCH)
    v3 = vload(acc, 12, 4, SCRATCH)
    v4 = vload(acc, 16, 4, SCRATCH)
    v5 = vload(acc, 20, 4, SCRATCH)
    v6 = vload(acc, 24, 4, SCRATCH)
    v7 = vload(acc, 28, 4, SCRATCH)
    v8 = vload(acc, 32, 4, SCRATCH)
    v9 = vload(acc, 36, 4, SCRATCH)
    v10 = vload(acc, 40, 4, SCRATCH)
    v11 = vload(acc, 44, 4, SCRATCH)
    v12 = vload(acc, 48, 4, SCRATCH)
    v13 = vload(acc, 52, 4, SCRATCH)
    v14 = vload(acc, 56, 4, SCRATCH)
    v15 = vload(acc, 60, 4, SCRATCH)
    for _ in range(steps):
        v0 = madd(v0, va, vb, False)
        v1 = madd(v1, va, vb, False)
        v2 = madd(v2, va, vb, False)
        v3 = madd(v3, va, vb, False)
        v4 = madd(v4, va, vb, False)
        v5 = madd(v5, va, vb, False)
        v6 = madd(v6, va, vb, False)
        v7 = madd(v7, va, vb, False)
        v8 = madd(v8, va, vb, False)
        v9 = madd(v9, va, vb, False)
        v10 = madd(v10, va, vb, False)
        v11 = madd(v11, va, vb, False)
        v12 = madd(v12, va, vb, False)
        v13 = madd(v13, va, vb, False)
        v14 = madd(v14, va, vb, False)
        v15 = madd(v15, va, vb, False)
    vstore(acc, 0, v0, SCRATCH)
    vstore(acc, 4, v1, SCRATCH)
    vstore(acc, 8, v2, SCRATCH)
    vstore(acc, 12, v3, SCRATCH)
    vstore(acc, 16, v4, SCRATCH)
    vstore(acc, 20, v5, SCRATCH)
    vstore(acc, 24, v6, SCRATCH)
    vstore(acc, 28, v7, SCRATCH)
    vstore(acc, 32, v8, SCRATCH)
    vstore(acc, 36, v9, SCRATCH)
    vstore(acc, 40, v10, SCRATCH)
    vstore(acc, 44, v11, SCRATCH)
    vstore(acc, 48, v12, SCRATCH)
    vstore(acc, 52, v13, SCRATCH)
    vstore(acc, 56, v14, SCRATCH)
    vstore(acc, 60, v15, SCRATCH)


def nonfma_loop_gflops(steps: int = 2_000_000, repeats: int = 5) -> float:
    """Best-of GFLOP/s (CPU time) of the mul-add chains: 2 flops a chain a step, never fused."""
    acc = np.ones(CHAINS)
    _mul_add_chains(acc, 0.999999, 1e-6, 10)  # compile (cached)
    best = float("inf")
    for _ in range(repeats):
        acc[:] = 1.0
        start = time.process_time()
        _mul_add_chains(acc, 0.999999, 1e-6, steps)
        best = min(best, time.process_time() - start)
    if not np.all(np.isfinite(acc)):
        raise SystemExit("bench.ceiling: the mul-add chains overflowed")
    return 2 * CHAINS * steps / best / 1e9


def exp_ns(values: int = 4096, rounds: int = 500, repeats: int = 5) -> float:
    """Best-of CPU ns per value of the kernels' float64 vector exponential (values <= 0, in L1)."""
    from motionlearn.learning.nn.kernels.vector import vector_exp_nonpositive

    x = -np.random.default_rng(0).random(values) * 20.0
    vector_exp_nonpositive(x)  # compile (cached)
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(rounds):
            vector_exp_nonpositive(x)
        best = min(best, time.process_time() - start)
    return 1e9 * best / (values * rounds)


def main(quick: bool = False) -> dict:
    loop = nonfma_loop_gflops(200_000 if quick else 2_000_000)
    exp = exp_ns(rounds=50 if quick else 500)
    print(f"non-FMA float64 mul+add loop: {loop:.2f} GFLOP/s (1 core); kernels' exponential: {exp:.2f} ns a value")
    return {"nonfma_loop_gflops": loop, "exp_ns": exp}


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    main(parser.parse_args().quick)
