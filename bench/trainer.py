"""Pattern updates per second of the faithful trainer: its kernels and precision options, against
the numpy per-pattern loop; and a replay of real training calls.

Run: ``python -m bench.trainer`` (``--quick`` for a shorter run). ``main()`` returns the figures.
``python -m bench.trainer --replay DUMP.npz ... [--precision P] [--stride K] [--kernel scalar]``
replays the train calls logged by ``bench.profile_study --dump`` (the real calls of a run at
source parameters, each from its logged starting state) and reports the CPU time per update and
how the results compare with the logged ones (bit for bit for float64). ``--engine R`` replays
them through a ``nn.TrainingEngine`` as R concurrent runs (each copy phase-shifted).

One "pattern update" = one joint's net: forward pass, error, back-propagation
and weight update on one pattern (3 joints x n patterns per epoch). Times are
CPU seconds of this single-threaded process (``time.process_time``), best of
several repeats, so other load on the machine inflates them less.

Kernels (the ``kernel`` argument of ``nn.train``, same numbers bit for bit): "scalar", the
one-lane kernel (one joint at a time); "lanes" ("auto": the x86 path here, 4 float64 lanes),
a call's joints in the lanes of a vector; "generic" (the path of non-x86 CPUs, 2 lanes).
Precision options (``MlpNetworkSpec.precision``, not defaults): float64-fma, float32,
float32-fma.

Flop count of one update (textbook order, no momentum; exp counted apart),
n inputs, hidden [h1, h2], as ``nn.kernels.rule`` computes it::

    forward   2 n h1 + 2 h1 (exp argument) + 2 h1 h2 + 2 h2 + 2 h2 (output) + 4 (error)
    backward  1 + 6 h2 + 1 (output layer, delta_2) + h2 (4 h1 + 2) (hidden 2, fused delta_1 sums)
              + h1 (2 n + 5) (hidden 1)
    plus h1 + h2 exponentials (33 flops each as implemented: range reduction and a degree-13 polynomial)

[10, 10] with 2 inputs: 304 + 572 = 876 flops and 20 exponentials (1536 flops with them).
Peak: a float64
matmul (fused multiply-adds); the faithful float64 rule cannot fuse, so its
ceiling is half of that.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from bench.ceiling import exp_ns, nonfma_loop_gflops
from motionlearn.learning import nn as bp
from motionlearn.core.spec import MlpNetworkSpec

EXP_FLOPS = 33
JOINTS = 3
PATTERNS = 40  # a mid-size training set (sets grow from 1 to ~80 targets)
VARIANTS = (  # (label, kernel, precision)
    ("scalar", "scalar", "float64"),
    ("lanes", "auto", "float64"),
    ("generic", "generic", "float64"),
    ("f64-fma", "auto", "float64-fma"),
    ("float32", "auto", "float32"),
    ("f32-fma", "auto", "float32-fma"),
)


def update_flops(n_in: int, h1: int, h2: int) -> int:
    """Arithmetic of one online update, exponentials excluded (module doc)."""
    forward = 2 * n_in * h1 + 2 * h1 + 2 * h1 * h2 + 2 * h2 + 2 * h2 + 4
    backward = 1 + 6 * h2 + 1 + h2 * (4 * h1 + 2) + h1 * (2 * n_in + 5)
    return forward + backward


def with_precision(spec: MlpNetworkSpec, precision: str) -> MlpNetworkSpec:
    """The spec with ``precision`` (a MlpNetworkSpec field, or set on the copy before the field exists)."""
    return spec if precision == "float64" else spec.model_copy(update={"precision": precision})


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


def _data(seed: int = 0, joints: int = JOINTS):
    rng = np.random.default_rng(seed)
    inputs = np.column_stack([rng.uniform(0.2, 1.0, PATTERNS), rng.uniform(-1.0, 1.0, PATTERNS)])
    targets = rng.uniform(-0.8, 0.8, (PATTERNS, joints))  # hard to fit: no joint stops early
    return inputs, targets


def _train_with(kernel: str, state, inputs, targets, spec, upstream=None) -> bp.TrainReport:
    return bp.train(state, inputs, upstream, targets, spec, kernel=kernel)


def bench_hidden(hidden: tuple[int, int], epochs: int, reference_epochs: int, repeats: int, joints: int = JOINTS,
                 with_reference: bool = True) -> dict:  # fmt: skip
    # an unreachable limit, so every joint runs exactly `epochs` epochs
    spec = MlpNetworkSpec(hidden=hidden, error_limit=1e-300, max_iterations=epochs)
    inputs, targets = _data(joints=joints)
    start = bp.NetworkState.init(np.random.default_rng(1), joints, spec)
    updates = joints * PATTERNS * epochs
    flops = update_flops(2, *hidden)
    exps = hidden[0] + hidden[1]
    row = {"hidden": list(hidden), "joints": joints, "flops_per_update": flops, "exps_per_update": exps, "variants": {}}
    finals = {}
    for label, kernel, precision in VARIANTS:
        vspec = with_precision(spec, precision)
        _train_with(kernel, start.copy(), inputs[:2], targets[:2], vspec.model_copy(update={"max_iterations": 1}))
        seconds = _best_cpu_time(lambda: _train_with(kernel, start.copy(), inputs, targets, vspec), repeats)
        final = start.copy()
        _train_with(kernel, final, inputs, targets, vspec)
        finals[label] = final.params
        rate = updates / seconds
        row["variants"][label] = {
            "updates_per_s": rate,
            "ns_per_update": 1e9 / rate,
            "gflops": rate * flops / 1e9,
            "gflops_with_exp": rate * (flops + EXP_FLOPS * exps) / 1e9,
            "max_abs_weight_diff_vs_float64": float(np.abs(final.params - finals.get("lanes", final.params)).max()),
        }
    base = row["variants"]["scalar"]["updates_per_s"]
    for v in row["variants"].values():
        v["speedup_vs_scalar"] = v["updates_per_s"] / base
    row["simd_equals_scalar_bitwise"] = bool(
        np.array_equal(finals["lanes"], finals["scalar"]) and np.array_equal(finals["generic"], finals["scalar"])
    )
    if with_reference:
        short = spec.model_copy(update={"max_iterations": reference_epochs})
        fast, slow = start.copy(), start.copy()
        bp.train(fast, inputs, None, targets, short)
        t0 = time.process_time()
        bp.train_reference(slow, inputs, None, targets, short)
        reference_rate = joints * PATTERNS * reference_epochs / (time.process_time() - t0)
        row["reference_updates_per_s"] = reference_rate
        row["speedup_vs_numpy"] = row["variants"]["lanes"]["updates_per_s"] / reference_rate
        row["max_abs_weight_diff"] = float(np.abs(fast.params - slow.params).max())
    return row


def full_lanes(hidden: tuple[int, int], epochs: int, repeats: int, lanes: int = 4) -> dict:
    """Every lane busy: ``lanes`` calls of 3 independent joints, through the lane kernel (a
    TrainingEngine) and through the plain-numba lane-loop kernel (``bench.plain_lanes``), against
    the scalar kernel's numbers. ns per update, and whether both equal the scalar kernel bit for bit."""
    from bench.plain_lanes import train_plain

    spec = MlpNetworkSpec(hidden=hidden, error_limit=1e-300, max_iterations=epochs)
    sets = [_data(seed=s) for s in range(lanes)]

    def states():
        return [bp.NetworkState.init(np.random.default_rng(10 + s), JOINTS, spec) for s in range(lanes)]

    def engine(sts, sp=spec):
        bp.TrainingEngine(sp, JOINTS, lanes=lanes).train_many([(st, i, t, t) for st, (i, t) in zip(sts, sets)])

    def plain(sts, ep=epochs):
        for k in range(JOINTS):
            train_plain(sts, k, [i for i, _ in sets], [t for _, t in sets], spec, ep, lanes)

    engine(states(), spec.model_copy(update={"max_iterations": 1}))
    plain(states(), 1)
    updates = lanes * JOINTS * PATTERNS * epochs
    out = {"hidden": list(hidden), "lanes": lanes}
    for label, fn in (("lanes", engine), ("plain", plain)):
        out[f"{label}_ns_per_update"] = 1e9 * _best_cpu_time(lambda f=fn: f(states()), repeats) / updates
    ref, a, b = states(), states(), states()
    for st, (i, t) in zip(ref, sets):
        bp.train(st, i, None, t, spec, kernel="scalar")
    engine(a)
    plain(b)
    out["lanes_equal_scalar"] = all(np.array_equal(x.params, y.params) for x, y in zip(a, ref))
    out["plain_equal_scalar"] = all(np.array_equal(x.params, y.params) for x, y in zip(b, ref))
    out["plain_vs_lanes"] = out["plain_ns_per_update"] / out["lanes_ns_per_update"]
    return out


def call_overhead_us(calls: int) -> float:
    """CPU time of one train() call doing almost nothing (1 pattern, 1 epoch, [10, 10]): fixed cost per call."""
    spec = MlpNetworkSpec(hidden=(10, 10), max_iterations=1)
    state = bp.NetworkState.init(np.random.default_rng(0), JOINTS, spec)
    inputs, targets = np.zeros((1, 2)), np.zeros((1, JOINTS))
    bp.train(state, inputs, None, targets, spec)
    start = time.process_time()
    for _ in range(calls):
        bp.train(state, inputs, None, targets, spec)
    return (time.process_time() - start) / calls * 1e6


def main(quick: bool = False, verbose: bool = True, tiny: bool = False) -> dict:
    """``quick``: shorter runs; ``tiny``: the tiniest sizes, every path once, figures meaningless (``python -m bench
    --quick``, the test suite's smoke test of the benches)."""
    quick = quick or tiny
    epochs = 3 if tiny else 300 if quick else 2000
    reference_epochs = 1 if tiny else 2 if quick else 5
    repeats = 1 if tiny else 3 if quick else 7
    hiddens = ((6, 6),) if tiny else ((6, 6), (8, 8), (10, 10))
    rows = [bench_hidden(h, epochs, reference_epochs, repeats) for h in hiddens]
    single = [bench_hidden(h, epochs, 0, repeats, joints=1, with_reference=False) for h in hiddens]
    full = [full_lanes(h, epochs, repeats) for h in (((8, 8),) if quick else ((6, 6), (8, 8), (10, 10)))]
    peak = matmul_peak_gflops(200 if tiny else 1000 if quick else 2000)
    # the non-FMA float64 ceiling, measured now: the larger of a mul+add loop and half the FMA matmul peak
    # (on CPUs with separate add pipes, as AMD's Zen, unfused mul+add reaches about the FMA peak)
    loop = nonfma_loop_gflops(20_000 if tiny else 500_000 if quick else 2_000_000)
    ceiling = max(loop, peak / 2)
    exp_value_ns = exp_ns(rounds=5 if tiny else 100 if quick else 500)
    for row in full:
        exps = EXP_FLOPS * sum(row["hidden"])
        flops = update_flops(2, *row["hidden"]) + exps
        row["lanes_fraction_of_peak_with_exp"] = flops / row["lanes_ns_per_update"] / peak
        row["flops_with_exp"] = flops
        row["ceiling_ns_per_update"] = flops / ceiling
        row["share_of_nonfma_ceiling"] = row["ceiling_ns_per_update"] / row["lanes_ns_per_update"]
        row["exp_ns_per_update"] = sum(row["hidden"]) * exp_value_ns
        row["exp_share_of_update"] = row["exp_ns_per_update"] / row["lanes_ns_per_update"]
    for row in rows + single:
        for v in row["variants"].values():
            v["fraction_of_matmul_peak"] = v["gflops"] / peak
            v["fraction_of_peak_with_exp"] = v["gflops_with_exp"] / peak
    figures = {
        "joints": JOINTS,
        "patterns": PATTERNS,
        "epochs": epochs,
        "matmul_peak_gflops_1thread": peak,
        "nonfma_loop_gflops_1thread": loop,
        "nonfma_ceiling_gflops": ceiling,
        "exp_ns_per_value": exp_value_ns,
        "goal_75pct_of_ceiling_at_8x8": next(
            (r["share_of_nonfma_ceiling"] >= 0.75 for r in full if r["hidden"] == [8, 8]), None
        ),
        "rows": rows,
        "single_joint_rows": single,
        "full_lane_rows": full,
        "call_overhead_us": call_overhead_us(50 if tiny else 500 if quick else 5000),
        "load_average_1min": os.getloadavg()[0],
        "goal_speedup_50x_met": all(r["speedup_vs_numpy"] >= 50 for r in rows),
        "weights_equal": all(r["max_abs_weight_diff"] <= 1e-9 for r in rows),
        "simd_equals_scalar_bitwise": all(r["simd_equals_scalar_bitwise"] for r in rows + single)
        and all(r["lanes_equal_scalar"] and r["plain_equal_scalar"] for r in full),
    }
    if verbose:
        print(f"Faithful trainer, {PATTERNS} patterns, online BP, CPU time, best of {repeats}; "
              f"ns per pattern update (speedup vs scalar) GFLOP/s (with exp) share of matmul peak")  # fmt: skip
        for title, group in (
            (f"{JOINTS} joints in one call", rows),
            ("1 joint (the scalar kernel on every path)", single),
        ):
            print(f"{title}:")
            print(f"{'hidden':<9}" + "".join(f"{label:>27}" for label, _, _ in VARIANTS))
            for r in group:
                cells = []
                for label, _, _ in VARIANTS:
                    v = r["variants"][label]
                    cells.append(f"{v['ns_per_update']:5.0f} ({v['speedup_vs_scalar']:3.1f}x) {v['gflops']:4.1f} "
                                 f"({v['gflops_with_exp']:4.1f}) {v['fraction_of_peak_with_exp']:4.0%}")  # fmt: skip
                print(f"{str(r['hidden']):<9}" + "".join(f"{c:>27}" for c in cells))
        for r in rows:
            print(f"{str(r['hidden'])}: numpy loop {r['reference_updates_per_s']:,.0f} updates/s, "
                  f"lanes {r['speedup_vs_numpy']:,.0f}x that; max |dw| vs numpy {r['max_abs_weight_diff']:.1e}; "
                  f"float32 max |dw| vs float64 {r['variants']['float32']['max_abs_weight_diff_vs_float64']:.1e}")  # fmt: skip
        print("every lane busy (4 calls x 3 joints): lane kernel against the plain-numba lane-loop kernel")
        for r in full:
            print(f"{str(r['hidden']):<9} lanes {r['lanes_ns_per_update']:5.1f} ns ({r['lanes_fraction_of_peak_with_exp']:4.0%} "
                  f"of peak with exp)  plain {r['plain_ns_per_update']:5.1f} ns  plain/lanes {r['plain_vs_lanes']:.2f}x  "
                  f"= scalar bit for bit: lanes {r['lanes_equal_scalar']}, plain {r['plain_equal_scalar']}")  # fmt: skip
        print(
            f"single-thread float64 matmul (numpy/OpenBLAS): {peak:.1f} GFLOP/s (half, the FMA-free reading: "
            f"{peak / 2:.1f}); unfused mul+add loop (bench.ceiling): {loop:.1f} GFLOP/s; the non-FMA ceiling: "
            f"{ceiling:.1f} GFLOP/s"
        )
        print("the kernel against that ceiling, every lane busy (flops with exp / ceiling = the ceiling's ns):")
        for r in full:
            print(f"{str(r['hidden']):<9} {r['lanes_ns_per_update']:5.1f} ns vs ceiling {r['ceiling_ns_per_update']:5.1f} ns"
                  f" ({r['flops_with_exp']} flops): {r['share_of_nonfma_ceiling']:4.0%} of it; the exponentials "
                  f"{r['exp_ns_per_update']:4.1f} ns ({r['exp_share_of_update']:4.0%} of the update, "
                  f"{sum(r['hidden'])} x {exp_value_ns:.2f} ns)")  # fmt: skip
        print(f"fixed cost of a train() call (1 pattern, 1 epoch, 3 joints): {figures['call_overhead_us']:.1f} us")
        print(f"load average (1 min) during the run: {figures['load_average_1min']:.2f} on {os.cpu_count()} cores")
        print(
            f"goals: speedup >= 50x: {figures['goal_speedup_50x_met']}; weights equal to 1e-9: "
            f"{figures['weights_equal']}; lanes and generic = scalar bit for bit: {figures['simd_equals_scalar_bitwise']}"
        )
    if not (figures["weights_equal"] and figures["simd_equals_scalar_bitwise"]):
        raise SystemExit("bench.trainer: the compiled trainer disagrees with the reference")
    return figures


# ------------------------------------------------------------------ replay


def load_dump(path) -> tuple[dict, MlpNetworkSpec, int, list[dict]]:
    """A ``bench.profile_study --dump`` file: header, network spec, joints, the calls in order."""
    z = np.load(path, allow_pickle=False)
    header = json.loads(z["header"].tobytes().decode())
    spec = MlpNetworkSpec(**header["network"])
    joints = int(header["joints"])
    ns = z["n"]
    size = z["params_before"].size // max(len(ns), 1)
    calls, row = [], 0
    for i, n in enumerate(ns):
        n = int(n)
        p, s, j = slice(i * size, (i + 1) * size), slice(row, row + n), slice(i * joints, (i + 1) * joints)
        calls.append({
            "n": n,
            "params_before": z["params_before"][p], "velocity_before": z["velocity_before"][p],
            "params_after": z["params_after"][p], "velocity_after": z["velocity_after"][p],
            "inputs": z["inputs"].reshape(-1, 2)[s], "upstream": z["upstream"].reshape(-1, joints)[s],
            "targets": z["targets"].reshape(-1, joints)[s],
            "epochs": z["epochs"][j], "error": z["error"][j], "converged": z["converged"][j],
        })  # fmt: skip
        row += n
    return header, spec, joints, calls


def _warm_up(spec: MlpNetworkSpec, joints: int, kernel: str, engine: bool = False) -> None:  # noqa: D401
    """Compile (or load) the kernels outside the timed part: one epoch on two patterns."""
    short = spec.model_copy(update={"max_iterations": 1})
    inputs = np.zeros((2, 2))
    if engine:
        state, targets = bp.NetworkState.zeros(joints, spec), np.zeros((2, joints))
        bp.TrainingEngine(short, joints).train_many([(state, inputs, targets, targets)])
        return
    for j in {joints, 1}:  # the lane and the scalar kernels
        state, targets = bp.NetworkState.zeros(j, spec), np.zeros((2, j))
        _train_with(kernel, state, inputs, targets, short, targets)


def replay(path, precision: str = "float64", kernel: str = "auto", stride: int = 1, verbose: bool = True) -> dict:
    """Every ``stride``-th logged call, from its logged starting state: CPU time per update, agreement."""
    header, spec, joints, calls = load_dump(path)
    vspec = with_precision(spec, precision)
    _warm_up(vspec, joints, kernel)
    state = bp.NetworkState.zeros(joints, spec)
    cpu, updates, logged_updates = 0.0, 0, 0
    bitwise = same_epochs = same_outcome = 0
    max_dw, epoch_ratio = 0.0, []
    chosen = calls[::stride]
    for c in chosen:
        state.params[:] = c["params_before"]
        state.velocity[:] = c["velocity_before"]
        t0 = time.process_time()
        r = _train_with(kernel, state, c["inputs"], c["targets"], vspec, c["upstream"])
        cpu += time.process_time() - t0
        updates += int(r.epochs.sum()) * c["n"]
        logged_updates += int(c["epochs"].sum()) * c["n"]
        bitwise += bool(
            np.array_equal(state.params, c["params_after"]) and np.array_equal(state.velocity, c["velocity_after"])
            and np.array_equal(r.epochs, c["epochs"]) and np.array_equal(r.error, c["error"])
        )  # fmt: skip
        same_epochs += bool(np.array_equal(r.epochs, c["epochs"]))
        same_outcome += bool(r.all_converged == bool(np.all(c["converged"])))
        max_dw = max(max_dw, float(np.abs(state.params - c["params_after"]).max()))
        epoch_ratio.append(float(r.epochs.sum() / max(c["epochs"].sum(), 1)))
    out = {
        "dump": str(path),
        "protocol": header["protocol"],
        "joints": joints,
        "hidden": list(spec.hidden),
        "precision": precision,
        "kernel": kernel,
        "calls": len(chosen),
        "updates": updates,
        "cpu_s": cpu,
        "ns_per_update": 1e9 * cpu / max(updates, 1),
        "calls_bitwise_equal": bitwise,
        "calls_same_epochs": same_epochs,
        "calls_same_outcome": same_outcome,
        "max_abs_weight_diff": max_dw,
        "updates_vs_logged": updates / max(logged_updates, 1),
        "load_average_1min": os.getloadavg()[0],
    }
    if verbose:
        print(
            f"{header['protocol']} {joints} DOF {spec.hidden} {precision}/{kernel}: {len(chosen)} calls, "
            f"{updates:,} updates, {cpu:.1f} s CPU, {out['ns_per_update']:.0f} ns/update; bit for bit "
            f"{bitwise}/{len(chosen)}, same epochs {same_epochs}, same outcome {same_outcome}, "
            f"max |dw| {max_dw:.1e}, updates x{out['updates_vs_logged']:.3f} the logged; load {out['load_average_1min']:.1f}",
            flush=True,
        )
    return out


def replay_engine(path, runs: int, precision: str = "float64", stride: int = 1, verbose: bool = True) -> dict:
    """``runs`` copies of a logged run through one TrainingEngine, each copy starting at another call
    (phase-shifted, wrapping around), each submitting its next call when the previous completes, as
    concurrent runs of one cell would. CPU time per update; calls equal to the logged ones."""
    header, spec, joints, calls = load_dump(path)
    calls = calls[::stride]
    vspec = with_precision(spec, precision)
    _warm_up(vspec, joints, "auto", engine=True)
    engine = bp.TrainingEngine(vspec, joints)
    order = [[(start * len(calls) // runs + i) % len(calls) for i in range(len(calls))] for start in range(runs)]
    position = [0] * runs
    states = [bp.NetworkState.zeros(joints, spec) for _ in range(runs)]
    owner, pending = {}, {}
    updates = bitwise = same_outcome = 0
    max_dw = 0.0

    def submit(r):
        c = calls[order[r][position[r]]]
        states[r].params[:] = c["params_before"]
        states[r].velocity[:] = c["velocity_before"]
        ticket = engine.submit(states[r], c["inputs"], c["upstream"], c["targets"])
        owner[ticket], pending[ticket] = r, c

    t0 = time.process_time()
    for r in range(runs):
        submit(r)
    while pending:
        for ticket, report in engine.advance():
            r, c = owner.pop(ticket), pending.pop(ticket)
            updates += int(report.epochs.sum()) * c["n"]
            bitwise += bool(
                np.array_equal(states[r].params, c["params_after"]) and np.array_equal(report.epochs, c["epochs"])
            )
            same_outcome += bool(report.all_converged == bool(np.all(c["converged"])))
            max_dw = max(max_dw, float(np.abs(states[r].params - c["params_after"]).max()))
            position[r] += 1
            if position[r] < len(calls):
                submit(r)
    cpu = time.process_time() - t0
    total = runs * len(calls)
    out = {
        "dump": str(path), "protocol": header["protocol"], "joints": joints, "hidden": list(spec.hidden),
        "precision": precision, "kernel": "engine", "runs": runs, "calls": total, "updates": updates, "cpu_s": cpu,
        "ns_per_update": 1e9 * cpu / max(updates, 1), "calls_bitwise_equal": bitwise, "calls_same_outcome": same_outcome,
        "max_abs_weight_diff": max_dw, "load_average_1min": os.getloadavg()[0],
    }  # fmt: skip
    if verbose:
        print(
            f"{header['protocol']} {joints} DOF {spec.hidden} {precision}/engine x{runs} runs: {total} calls, "
            f"{updates:,} updates, {cpu:.1f} s CPU, {out['ns_per_update']:.0f} ns/update; bit for bit {bitwise}/{total}, "
            f"same outcome {same_outcome}, max |dw| {max_dw:.1e}; load {out['load_average_1min']:.1f}",
            flush=True,
        )
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer epochs and repeats")
    parser.add_argument("--replay", nargs="+", default=None, metavar="DUMP", help="replay logged train calls")
    parser.add_argument("--precision", nargs="+", default=["float64"], choices=bp.PRECISIONS)
    parser.add_argument("--kernel", default="auto", choices=bp.KERNELS)
    parser.add_argument("--stride", type=int, default=1, help="replay every k-th call")
    parser.add_argument(
        "--engine",
        type=int,
        default=0,
        metavar="R",
        help="replay through a TrainingEngine as R concurrent, phase-shifted runs",
    )
    parser.add_argument("--json", default=None, help="write the replay rows to this file")
    args = parser.parse_args()
    if args.replay:
        if args.engine:
            rows = [replay_engine(p, args.engine, prec, args.stride) for p in args.replay for prec in args.precision]
        else:
            rows = [replay(p, prec, args.kernel, args.stride) for p in args.replay for prec in args.precision]
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(rows, fh, indent=1)
    else:
        main(quick=args.quick)
