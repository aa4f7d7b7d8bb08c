"""What an experiment costs before it runs: a worst-case estimate from its spec alone.

``estimate(spec) -> Estimate`` counts, for every cell and run, the work the
protocol can do *at most* (no early stop, every re-training queue filled, every
network call using its whole epoch budget) and converts it to CPU seconds with
constants measured on the project's 2-core machine. The service
(``services/limits.py``) compares it with configured limits before it writes
anything, so a valid but absurd spec (a run that would take days) is refused
with a message naming the limit and the estimate.

Counted work (the names of ``Estimate`` fields):

- ``evaluations``: HAEA fitness evaluations. One search of population P and G
  generations evaluates at most ``P * (1 + 2 G)`` genomes (the initial
  population, then per generation one offspring per individual plus the second
  child of every crossover); it runs at most ``G + 1`` population evaluations.
  Exhaustive grids (``pareto-front``) count their ``2^(N B)`` points.
- ``pattern_updates_worst``: presentations of one pattern to one joint's
  network (forward + back-propagation + update). A training call on a set of
  m samples costs at most ``I_NN * m * N``; a target whose sample fails is
  retrained on ``m - 1`` samples. A run processes at most
  ``TS_size + TS_RQ`` targets (``TS_RQ = floor(queue_factor * TS_size)``), and
  the set never holds more than ``TS_size`` samples (one per new target), so
  target t costs at most ``I_NN * N * (min(t, S) + min(t - 1, S))``.
- simulated steps: batched simulator calls (a Python loop over ``sim.steps``
  RK4 steps on arrays of ``width`` joint-movements): the exact response table
  (``2^B`` codes per distinct plant, once per run), ``haea.evaluation =
  "simulate"`` (one call per population evaluation), and the test of the
  networks (``training.test_targets`` movements).

Cost model (CPU seconds, one core, single-threaded numpy/numba)::

    HAEA, table lookups:  population_evaluations * HAEA_GENERATION + evaluations * HAEA_EVALUATION
    simulator call:       steps * (SIM_STEP + width * SIM_ELEMENT)
    pattern update:       PATTERN_UPDATE + parameters_of_one_net * PATTERN_PARAMETER
    per target searched:  PROBLEM_SETUP
    per run:              RUN_OVERHEAD

Each protocol declares its cost model in its own file (``Protocol.cost``: a
function of a cell's config returning ``motionlearn.study.cost_model.Work``); this module
adds them up over cells and runs. The constants (``motionlearn/study/cost_model.py``) were measured with ``python -m motionlearn.study.estimate
--calibrate`` (the minimum of several repeats, on the loaded 2-core machine the
project runs on; docs/reliability.md has the figures). The estimate is an upper
bound of the *work*; the seconds are that work at measured speeds, so a real
run usually takes far less (early stops, converged networks).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from motionlearn.study import cost_model
from motionlearn.study.cost_model import (  # noqa: F401 (the measured constants and helpers, also read from here)
    COST_CONSTANTS,
    HAEA_EVALUATION,
    HAEA_GENERATION,
    PATTERN_PARAMETER,
    PATTERN_UPDATE,
    PROBLEM_SETUP,
    RUN_OVERHEAD,
    SIM_ELEMENT,
    SIM_STEP,
    Work,
    haea_search_work,
    network_parameters,
    pattern_seconds,
    sim_seconds,
)
from motionlearn.study.experiment import execute_run, plan
from motionlearn.search.fitness import ReachProblem
from motionlearn.search.haea import run_haea
from motionlearn.study.protocols.base import Protocol
from motionlearn.study.protocols.registry import get_protocol, load_plugins
from motionlearn.core.results import Cell
from motionlearn.arm.sim import Simulator
from motionlearn.core.spec import ExperimentSpec, RunConfig
from motionlearn.core.paths import apply_overrides, spec_document

NO_COST_MODEL = "none"
"""``CellEstimate.model`` of a protocol that declares no cost model (the service refuses it)."""


@dataclass(frozen=True)
class CellEstimate:
    """Worst-case work of ONE run of one cell, and its CPU seconds."""

    cell: int
    label: str
    evaluations: int
    pattern_updates_worst: int
    simulated_steps: int
    result_rows: int
    """Rows a run's result holds at most (records, groups, history values): the size of what is stored."""
    seconds: float
    model: str
    """Which cost model applied (the protocol's: "per_target", "training", ...; "none" without one)."""


@dataclass(frozen=True)
class Estimate:
    """Worst case of a whole experiment (every cell x ``runs``)."""

    runs: int
    """cells x runs: the queue rows the experiment creates."""
    evaluations: int
    pattern_updates_worst: int
    seconds_estimate: float
    """CPU seconds of all runs together, worst case at the measured speeds."""
    run_seconds_max: float
    """The longest single run (worst case): what one crash can cost at most is bounded by this."""
    cells: list[CellEstimate] = field(default_factory=list)

    @property
    def total_work(self) -> int:
        """HAEA evaluations + network pattern updates (the figure ``max_total_evaluations`` limits)."""
        return self.evaluations + self.pattern_updates_worst

    @property
    def cpu_hours(self) -> float:
        return self.seconds_estimate / 3600.0

    def wall_hours(self, cpus: int) -> float:
        """A lower bound of the wall time on ``cpus`` cores (runs are the unit of parallelism)."""
        cpus = max(1, int(cpus))
        return max(self.seconds_estimate / cpus, self.run_seconds_max) / 3600.0

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["total_work"] = self.total_work
        data["cpu_hours"] = self.cpu_hours
        return data


# ------------------------------------------------------------------ adding up the protocols' cost models


def model_name(protocol: Protocol) -> str:
    """The name of the protocol's cost model (its function's, without ``cost_``), or ``NO_COST_MODEL``."""
    if protocol.cost is None:
        return NO_COST_MODEL
    return getattr(protocol.cost, "__name__", type(protocol.cost).__name__).removeprefix("cost_")


def cell_estimate(protocol: Protocol, cell: Cell) -> CellEstimate:
    """Worst case of one run of ``cell`` of ``protocol``, from the protocol's own cost model (``Protocol.cost``).

    A protocol without one counts as no work here (0 s plus the run overhead): local runs may use it, and
    the service refuses it before reading this (``services/limits.py``).
    """
    work = protocol.cost(cell.config) if protocol.cost is not None else Work()
    return CellEstimate(
        cell=cell.index,
        label=cell.label,
        evaluations=int(work.evaluations),
        pattern_updates_worst=int(work.pattern_updates),
        simulated_steps=int(work.simulated_steps),
        result_rows=int(work.result_rows),
        seconds=float(work.seconds + RUN_OVERHEAD),
        model=model_name(protocol),
    )


def estimate(spec: ExperimentSpec, cells: list[Any] | None = None) -> Estimate:
    """The worst-case work and CPU seconds of every run of ``spec`` (``cells``: ``plan(spec)`` if known)."""
    protocol = get_protocol(spec.protocol)
    cells = cells if cells is not None else plan(spec)
    per_cell = [cell_estimate(protocol, cell) for cell in cells]
    runs = spec.runs
    return Estimate(
        runs=len(per_cell) * runs,
        evaluations=sum(c.evaluations for c in per_cell) * runs,
        pattern_updates_worst=sum(c.pattern_updates_worst for c in per_cell) * runs,
        seconds_estimate=sum(c.seconds for c in per_cell) * runs,
        run_seconds_max=max((c.seconds for c in per_cell), default=0.0),
        cells=per_cell,
    )


def human_seconds(seconds: float) -> str:
    """3.2 s, 14 min, 5.1 h, 3.0 days."""
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


# ------------------------------------------------------------------ calibration


def _best(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _fit(xs: list[float], ys: list[float]) -> tuple[float, float]:
    """Least squares y = a + b x."""
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if sxx else 0.0
    return my - b * mx, b


def calibrate(repeats: int = 5) -> dict[str, float]:
    """Measure the cost constants on this machine (single thread); returns name -> seconds."""
    from motionlearn.learning import nn  # start-up time: numba's compiled trainer, for the calibration alone

    out: dict[str, float] = {}
    # HAEA in table mode: time = calls * HAEA_GENERATION + evaluations * HAEA_EVALUATION
    calls, evals, secs = [], [], []
    for population in (5, 20, 100, 400):
        cfg = apply_overrides(
            RunConfig(), {"haea.population": population, "haea.generations": 40, "haea.f_min": None, "haea.bits": 8}
        )
        problem = ReachProblem(cfg, [100.0, 60.0])
        result = run_haea(problem, cfg.haea, np.random.default_rng(0))
        seconds = _best(lambda: run_haea(problem, cfg.haea, np.random.default_rng(0)), repeats)
        calls.append(cfg.haea.generations + 1)
        evals.append(result.evaluations)
        secs.append(seconds)
    # two unknowns from the per-call view: seconds / calls = HAEA_GENERATION + (evals / calls) * HAEA_EVALUATION
    a, b = _fit([e / c for e, c in zip(evals, calls)], [s / c for s, c in zip(secs, calls)])
    out["HAEA_GENERATION"], out["HAEA_EVALUATION"] = max(a, 0.0), max(b, 0.0)

    # the simulator: time = steps * (SIM_STEP + width * SIM_ELEMENT); the fixed part from a 1-wide call,
    # the marginal one from the slope between wide calls (a least-squares fit drowns the fixed part)
    sim = Simulator.from_config(RunConfig())
    per_step = {}
    for width in (1, 1024, 8192):
        ref = np.linspace(-1, 1, width)[:, None] * np.ones((1, sim.joints))
        per_step[width * sim.joints] = _best(lambda: sim.final_positions(ref), repeats) / sim.steps
    (w0, s0), (w1, s1), (w2, s2) = sorted(per_step.items())
    out["SIM_STEP"], out["SIM_ELEMENT"] = s0, max((s2 - s1) / (w2 - w1), 0.0)

    # the faithful trainer: one pattern to one net = PATTERN_UPDATE + params * PATTERN_PARAMETER
    params, per_pattern = [], []
    rng = np.random.default_rng(1)
    for hidden in ((4, 4), (10, 10), (24, 24), (48, 48)):
        cfg = apply_overrides(
            RunConfig(), {"network.hidden": list(hidden), "network.max_iterations": 300, "network.error_limit": 1e-300}
        )
        state = nn.NetworkState.init(rng, cfg.robot.joints, cfg.network)
        inputs = rng.uniform(-1, 1, (20, 2))
        targets = rng.uniform(-1, 1, (20, cfg.robot.joints))
        nn.train(state.copy(), inputs, targets, targets, cfg.network)  # compile / load the cache
        seconds = _best(lambda: nn.train(state.copy(), inputs, targets, targets, cfg.network), repeats)
        updates = cfg.network.max_iterations * 20 * cfg.robot.joints
        params.append(network_parameters(cfg)[0])
        per_pattern.append(seconds / updates)
    a, b = _fit(params, per_pattern)
    out["PATTERN_UPDATE"], out["PATTERN_PARAMETER"] = max(a, 0.0), max(b, 0.0)

    # a ReachProblem per target (simulator, response table from the process cache)
    cfg = RunConfig()
    ReachProblem(cfg, [100.0, 60.0])
    out["PROBLEM_SETUP"] = _best(lambda: [ReachProblem(cfg, [100.0, 60.0]) for _ in range(20)], repeats) / 20

    # a run doing almost nothing: planning, sampling, result assembly
    tiny = ExperimentSpec(
        protocol="haea-robots",
        runs=1,
        set={"robot.joints": 2, "targets.count": 1, "haea.population": 2, "haea.generations": 1},
    )
    execute_run(tiny, 0, 0)
    out["RUN_OVERHEAD"] = _best(lambda: execute_run(tiny, 0, 0), repeats)
    return out


def main(argv: list[str] | None = None) -> None:
    import argparse  # start-up time: the command line of `python -m motionlearn.study.estimate` only
    import json

    parser = argparse.ArgumentParser(prog="python -m motionlearn.study.estimate", description=__doc__.splitlines()[0])
    parser.add_argument("--calibrate", action="store_true", help="measure the cost constants on this machine")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("spec", nargs="?", help="a protocol name or spec .json file to estimate")
    parser.add_argument("--set", action="append", default=[], dest="sets", help="key=value override")
    parser.add_argument("--runs", type=int, default=None)
    args = parser.parse_args(argv)
    if args.calibrate:
        measured = calibrate(args.repeats)
        for name in COST_CONSTANTS:
            if name in measured:
                print(f"{name:18s} measured {measured[name]:.3e}   in use {getattr(cost_model, name):.3e}")
    if args.spec:
        load_plugins()  # MOTIONLEARN_EXTRA_PROTOCOLS
        spec = ExperimentSpec.model_validate(spec_document(args.spec, runs=args.runs, sets=args.sets))
        est = estimate(spec)
        print(json.dumps(est.to_json(), indent=1))
        print(
            f"worst case: {est.runs} runs, {est.total_work:.3e} evaluations + pattern updates, "
            f"{human_seconds(est.seconds_estimate)} CPU, longest run {human_seconds(est.run_seconds_max)}"
        )


if __name__ == "__main__":
    main()
