"""Pattern updates per second: the compiled faithful trainer against the numpy per-pattern loop.

Run: ``python -m bench.trainer`` (``--quick`` for a shorter run). ``main()`` returns the figures.

One "pattern update" = one joint's net: forward pass, error, back-propagation
and weight update on one pattern (3 joints x n patterns per epoch). Times are
CPU seconds of this single-threaded process (``time.process_time``), best of
several repeats, so other load on the machine inflates them less.

Flop count of one update (textbook order, no momentum; exp counted apart),
n inputs, hidden [h1, h2], as ``backprop`` computes it::

    forward   2 n h1 + 2 h1 (exp argument) + 2 h1 h2 + 2 h2 + 2 h2 (output) + 4 (error)
    backward  1 + 6 h2 + 1 (output layer, delta_2) + h2 (4 h1 + 2) (hidden 2, fused delta_1 sums)
              + h1 (2 n + 5) (hidden 1)
    plus h1 + h2 exponentials (33 flops each as implemented: range reduction and a degree-13 polynomial)

[10, 10] with 2 inputs: 304 + 572 = 876 flops and 20 exponentials (1536 flops with them).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from motionlearn import backprop as bp
from motionlearn.spec import NetworkSpec

EXP_FLOPS = 33
JOINTS = 3
PATTERNS = 40  # a mid-size training set (sets grow from 1 to ~80 targets)


def update_flops(n_in: int, h1: int, h2: int) -> int:
    """Arithmetic of one online update, exponentials excluded (module doc)."""
    forward = 2 * n_in * h1 + 2 * h1 + 2 * h1 * h2 + 2 * h2 + 2 * h2 + 4
    backward = 1 + 6 * h2 + 1 + h2 * (4 * h1 + 2) + h1 * (2 * n_in + 5)
    return forward + backward


def _best_cpu_time(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        fn()
        best = min(best, time.process_time() - start)
    return best


_MATMUL = """
import time, numpy as np
n = {n}
a = np.random.default_rng(0).random((n, n)); b = np.random.default_rng(1).random((n, n))
a @ b
best = float("inf")
for _ in range({repeats}):
    t = time.process_time(); a @ b; best = min(best, time.process_time() - t)
print(2 * n**3 / best / 1e9)
"""


def matmul_peak_gflops(n: int = 2000, repeats: int = 5) -> float:
    """A rough single-thread float64 peak: numpy (OpenBLAS) matmul, CPU time, in a child limited to one thread."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", _MATMUL.format(n=n, repeats=repeats)],
        env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return float(out.stdout.strip())


def _data(seed: int = 0):
    rng = np.random.default_rng(seed)
    inputs = np.column_stack([rng.uniform(0.2, 1.0, PATTERNS), rng.uniform(-1.0, 1.0, PATTERNS)])
    targets = rng.uniform(-0.8, 0.8, (PATTERNS, JOINTS))  # hard to fit: no joint stops early
    return inputs, targets


def bench_hidden(hidden: tuple[int, int], epochs: int, reference_epochs: int, repeats: int) -> dict:
    # an unreachable limit, so every joint runs exactly `epochs` epochs
    spec = NetworkSpec(hidden=hidden, error_limit=1e-300, max_iterations=epochs)
    inputs, targets = _data()
    start = bp.NetworkState.init(np.random.default_rng(1), JOINTS, spec)
    bp.train(start.copy(), inputs[:2], None, targets[:2], spec.model_copy(update={"max_iterations": 1}))  # compile

    compiled_s = _best_cpu_time(lambda: bp.train(start.copy(), inputs, None, targets, spec), repeats)
    compiled_updates = JOINTS * PATTERNS * epochs

    short = spec.model_copy(update={"max_iterations": reference_epochs})
    fast, slow = start.copy(), start.copy()
    bp.train(fast, inputs, None, targets, short)
    t0 = time.process_time()
    bp.train_reference(slow, inputs, None, targets, short)
    reference_s = time.process_time() - t0
    reference_updates = JOINTS * PATTERNS * reference_epochs

    compiled_rate = compiled_updates / compiled_s
    reference_rate = reference_updates / reference_s
    flops = update_flops(2, *hidden)
    exps = hidden[0] + hidden[1]
    return {
        "hidden": list(hidden),
        "compiled_updates_per_s": compiled_rate,
        "compiled_ns_per_update": 1e9 / compiled_rate,
        "reference_updates_per_s": reference_rate,
        "speedup": compiled_rate / reference_rate,
        "max_abs_weight_diff": float(np.abs(fast.params - slow.params).max()),
        "flops_per_update": flops,
        "exps_per_update": exps,
        "gflops": compiled_rate * flops / 1e9,
        "gflops_with_exp": compiled_rate * (flops + EXP_FLOPS * exps) / 1e9,
    }


def call_overhead_us(calls: int) -> float:
    """CPU time of one train() call doing almost nothing (1 pattern, 1 epoch, [10, 10]): fixed cost per call."""
    spec = NetworkSpec(hidden=(10, 10), max_iterations=1)
    state = bp.NetworkState.init(np.random.default_rng(0), JOINTS, spec)
    inputs, targets = np.zeros((1, 2)), np.zeros((1, JOINTS))
    bp.train(state, inputs, None, targets, spec)
    start = time.process_time()
    for _ in range(calls):
        bp.train(state, inputs, None, targets, spec)
    return (time.process_time() - start) / calls * 1e6


def main(quick: bool = False, verbose: bool = True) -> dict:
    epochs = 300 if quick else 2000
    reference_epochs = 2 if quick else 5
    repeats = 3 if quick else 7
    rows = [bench_hidden(h, epochs, reference_epochs, repeats) for h in ((6, 6), (8, 8), (10, 10))]
    peak = matmul_peak_gflops(1000 if quick else 2000)
    for row in rows:
        row["fraction_of_matmul_peak"] = row["gflops"] / peak
    figures = {
        "joints": JOINTS,
        "patterns": PATTERNS,
        "epochs": epochs,
        "matmul_peak_gflops_1thread": peak,
        "rows": rows,
        "call_overhead_us": call_overhead_us(2000 if quick else 20000),
        "load_average_1min": os.getloadavg()[0],
        "goal_speedup_50x_met": all(r["speedup"] >= 50 for r in rows),
        "weights_equal": all(r["max_abs_weight_diff"] <= 1e-9 for r in rows),
    }
    if verbose:
        print(f"Faithful trainer, {JOINTS} joints x {PATTERNS} patterns, online BP (CPU time, best of {repeats})")
        print(
            f"{'hidden':<9}{'compiled/s':>13}{'ns/update':>11}{'numpy loop/s':>14}{'speedup':>9}"
            f"{'flops':>7}{'GFLOP/s':>9}{'+exp':>7}{'of peak':>9}{'max |dw|':>10}"
        )
        for r in rows:
            print(
                f"{str(r['hidden']):<9}{r['compiled_updates_per_s']:>13,.0f}{r['compiled_ns_per_update']:>11.0f}"
                f"{r['reference_updates_per_s']:>14,.0f}{r['speedup']:>8,.0f}x{r['flops_per_update']:>7}"
                f"{r['gflops']:>9.2f}{r['gflops_with_exp']:>7.2f}{r['fraction_of_matmul_peak']:>9.1%}"
                f"{r['max_abs_weight_diff']:>10.1e}"
            )
        print(f"single-thread float64 matmul (numpy/OpenBLAS): {peak:.1f} GFLOP/s")
        print(f"fixed cost of a train() call (1 pattern, 1 epoch, 3 joints): {figures['call_overhead_us']:.1f} us")
        print(f"load average (1 min) during the run: {figures['load_average_1min']:.2f} on {os.cpu_count()} cores")
        print(
            f"goals: speedup >= 50x: {figures['goal_speedup_50x_met']}; "
            f"weights equal to 1e-9: {figures['weights_equal']}"
        )
    if not figures["weights_equal"]:
        raise SystemExit("bench.trainer: the compiled trainer disagrees with the reference")
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer epochs and repeats")
    main(quick=parser.parse_args().quick)
