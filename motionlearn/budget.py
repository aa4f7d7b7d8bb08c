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

The constants below were measured with ``python -m motionlearn.budget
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

from motionlearn.spec import ExperimentSpec, RunConfig

# Measured constants (seconds); see the module doc and docs/reliability.md.
HAEA_GENERATION = 2.5e-4
"""Fixed cost of one population evaluation + operators, table mode (numpy call overheads)."""
HAEA_EVALUATION = 1.3e-6
"""Marginal cost of one genome in a batched table-mode generation."""
SIM_STEP = 2.0e-5
"""Fixed cost of one RK4 + fuzzy step of a batched simulator call."""
SIM_ELEMENT = 8.0e-8
"""Marginal cost of one joint-movement in one step of a batched simulator call."""
PATTERN_UPDATE = 1.3e-7
"""Fixed cost of one pattern presented to one joint's network (faithful compiled trainer)."""
PATTERN_PARAMETER = 1.45e-9
"""Marginal cost per network parameter of one pattern update."""
PROBLEM_SETUP = 6.0e-5
"""Building one ReachProblem (simulator maps, the response table from the process cache): once per target."""
RUN_OVERHEAD = 0.01
"""Planning, target sampling, result assembly of one run."""

COST_CONSTANTS = ("HAEA_GENERATION", "HAEA_EVALUATION", "SIM_STEP", "SIM_ELEMENT", "PATTERN_UPDATE",
                  "PATTERN_PARAMETER", "PROBLEM_SETUP", "RUN_OVERHEAD")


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
    """Which cost model applied ("haea-per-target", "training", ... or "unknown")."""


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


# ------------------------------------------------------------------ counting


def haea_search_work(population: int, generations: int) -> tuple[int, int]:
    """(evaluations, population evaluations) of one HAEA search at most."""
    return population * (1 + 2 * generations), generations + 1


def sim_seconds(steps: int, width: int) -> float:
    return steps * (SIM_STEP + width * SIM_ELEMENT)


def network_parameters(cfg: RunConfig) -> list[int]:
    """Parameters of each joint's network (the dependent structure feeds joint k k more inputs)."""
    h1, h2 = cfg.network.hidden
    joints = cfg.robot.joints
    dependent = cfg.network.structure == "dependent"
    return [h1 * (2 + (k if dependent else 0)) + h1 + h2 * h1 + h2 + h2 + 1 for k in range(joints)]


def pattern_seconds(params: int) -> float:
    return PATTERN_UPDATE + params * PATTERN_PARAMETER


def _distinct_plants(cfg: RunConfig) -> int:
    return len(set(cfg.robot.joint_plants))


def _table_work(cfg: RunConfig) -> tuple[int, float]:
    """Simulated steps and seconds of building the exact response table (once per run)."""
    if cfg.haea.evaluation != "table":
        return 0, 0.0
    steps, width = cfg.sim.steps, (2 ** cfg.haea.bits) * _distinct_plants(cfg)
    return steps * width, sim_seconds(steps, width)


def _search_seconds(cfg: RunConfig, population: int, generations: int) -> tuple[int, int, float]:
    """(evaluations, simulated steps, seconds) of one search in cfg's evaluation mode."""
    evaluations, calls = haea_search_work(population, generations)
    seconds = calls * HAEA_GENERATION + evaluations * HAEA_EVALUATION
    steps = 0
    if cfg.haea.evaluation == "simulate":
        width = 2 * population * cfg.robot.joints  # at most P + #crossovers genomes per call
        steps = calls * cfg.sim.steps * width
        seconds += calls * sim_seconds(cfg.sim.steps, width)
    return evaluations, steps, seconds


def _per_target(cfg: RunConfig, searches: int) -> tuple[int, int, int, float]:
    table_steps, table_seconds = _table_work(cfg)
    ev, st, sec = _search_seconds(cfg, cfg.haea.population, cfg.haea.generations)
    rows = searches * (1 + cfg.haea.generations + 1)  # a group per target + its best-fitness history
    seconds = table_seconds + (sec + PROBLEM_SETUP) * searches
    return ev * searches, table_steps + st * searches, rows, seconds


def _convergence(cfg: RunConfig) -> tuple[int, int, int, float]:
    ev, steps, rows, seconds = _per_target(cfg, 1)
    return ev, steps, 3 * (cfg.haea.generations + 1), seconds


def _pareto(cfg: RunConfig) -> tuple[int, int, int, float]:
    points = 2 ** (cfg.robot.joints * cfg.haea.bits)
    table_steps, table_seconds = _table_work(cfg)
    seconds = table_seconds + HAEA_GENERATION + points * HAEA_EVALUATION * 4  # details() + records: ~4 x a lookup
    if cfg.haea.evaluation == "simulate":
        table_steps += cfg.sim.steps * points * cfg.robot.joints
        seconds += sim_seconds(cfg.sim.steps, points * cfg.robot.joints)
    return points, table_steps, points, seconds


def _step_response(cfg: RunConfig) -> tuple[int, int, int, float]:
    refs = 8
    steps = cfg.sim.steps
    return 0, steps * refs * cfg.robot.joints, refs * (steps + 1) * 2, sim_seconds(steps, refs * cfg.robot.joints)


def _training(cfg: RunConfig, seeded: bool) -> tuple[int, int, int, int, float]:
    """(evaluations, pattern updates, simulated steps, result rows, seconds) of one training run."""
    size = cfg.training.size
    queue = int(math.floor(cfg.training.queue_factor * size + 1e-9))
    targets = size + queue
    joints, epochs = cfg.robot.joints, cfg.network.max_iterations

    # sum over t = 1..T of min(t, S) + min(t - 1, S): the train call, and the retrain after a failure
    def capped_sum(last: int) -> int:  # sum_{t=1..last} min(t, S)
        if last <= size:
            return last * (last + 1) // 2
        return size * (size + 1) // 2 + (last - size) * size

    patterns = capped_sum(targets) + capped_sum(targets - 1)
    params = network_parameters(cfg)
    updates = epochs * patterns * joints
    seconds = epochs * patterns * sum(pattern_seconds(p) for p in params)

    ev, steps, sec = _search_seconds(cfg, cfg.haea.population, cfg.haea.generations)
    evaluations, sim_steps, search_seconds = ev * targets, steps * targets, sec * targets
    if seeded:
        g_p = max(1, cfg.haea.generations // max(1, cfg.seeded.D))
        ev2, steps2, sec2 = _search_seconds(cfg, cfg.haea.population, g_p)
        evaluations += ev2 * targets
        sim_steps += steps2 * targets
        search_seconds += sec2 * targets
    table_steps, table_seconds = _table_work(cfg)
    test_width = cfg.training.test_targets * joints
    test_steps = cfg.sim.steps * test_width
    seconds += search_seconds + table_seconds + sim_seconds(cfg.sim.steps, test_width)
    seconds += targets * PROBLEM_SETUP  # a ReachProblem (simulator, table from the cache) per target
    rows = targets * (4 + 2 * joints) + cfg.training.test_targets * (4 + joints)
    return evaluations, updates, sim_steps + table_steps + test_steps, rows, seconds


def _model_of(protocol: Any) -> str:
    """Which counting applies to a protocol, from its run function (plugins: "unknown")."""
    run = getattr(protocol, "run", None)
    module, name = getattr(run, "__module__", ""), getattr(run, "__name__", "")
    if module == "motionlearn.protocols.haea":
        return {"run_per_target": "haea-per-target", "run_convergence": "haea-convergence"}.get(name, "unknown")
    if module == "motionlearn.protocols.level0":
        return {"run_pareto_front": "pareto-front", "run_step_response": "step-response"}.get(name, "unknown")
    if module == "motionlearn.protocols.nn":
        return {"run_plain": "training", "run_seeded": "training-seeded"}.get(name, "unknown")
    return "unknown"


def cell_estimate(protocol: Any, cell: Any) -> CellEstimate:
    """Worst case of one run of ``cell`` (a ``protocols.base.Cell``) of ``protocol``."""
    cfg: RunConfig = cell.config
    model = _model_of(protocol)
    updates = 0
    if model == "haea-per-target":
        evaluations, steps, rows, seconds = _per_target(cfg, cfg.targets.count)
    elif model == "haea-convergence":
        evaluations, steps, rows, seconds = _convergence(cfg)
    elif model == "pareto-front":
        evaluations, steps, rows, seconds = _pareto(cfg)
    elif model == "step-response":
        evaluations, steps, rows, seconds = _step_response(cfg)
    elif model in ("training", "training-seeded"):
        evaluations, updates, steps, rows, seconds = _training(cfg, seeded=model == "training-seeded")
    else:  # a plugin protocol: nothing is known of its cost
        evaluations, steps, rows, seconds = 0, 0, 0, 0.0
    return CellEstimate(cell=cell.index, label=cell.label, evaluations=int(evaluations),
                        pattern_updates_worst=int(updates), simulated_steps=int(steps), result_rows=int(rows),
                        seconds=float(seconds + RUN_OVERHEAD), model=model)


def estimate(spec: ExperimentSpec, cells: list[Any] | None = None) -> Estimate:
    """The worst-case work and CPU seconds of every run of ``spec`` (``cells``: ``plan(spec)`` if known)."""
    from motionlearn.protocols import PROTOCOLS
    from motionlearn.protocols.base import plan

    protocol = PROTOCOLS[spec.protocol]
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
    import numpy as np

    from motionlearn import backprop
    from motionlearn.fitness import ReachProblem
    from motionlearn.haea import run_haea
    from motionlearn.sim import Simulator
    from motionlearn.spec import apply_overrides

    out: dict[str, float] = {}
    # HAEA in table mode: time = calls * HAEA_GENERATION + evaluations * HAEA_EVALUATION
    calls, evals, secs = [], [], []
    for population in (5, 20, 100, 400):
        cfg = apply_overrides(RunConfig(), {"haea.population": population, "haea.generations": 40,
                                            "haea.f_min": None, "haea.bits": 8})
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
        cfg = apply_overrides(RunConfig(), {"network.hidden": list(hidden), "network.max_iterations": 300,
                                            "network.error_limit": 1e-300})
        state = backprop.NetworkState.init(rng, cfg.robot.joints, cfg.network)
        inputs = rng.uniform(-1, 1, (20, 2))
        targets = rng.uniform(-1, 1, (20, cfg.robot.joints))
        backprop.train(state.copy(), inputs, targets, targets, cfg.network)  # compile / load the cache
        seconds = _best(lambda: backprop.train(state.copy(), inputs, targets, targets, cfg.network), repeats)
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
    from motionlearn.protocols.base import execute_run

    tiny = ExperimentSpec(protocol="haea-robots", runs=1, set={"robot.joints": 2, "targets.count": 1,
                                                               "haea.population": 2, "haea.generations": 1})
    execute_run(tiny, 0, 0)
    out["RUN_OVERHEAD"] = _best(lambda: execute_run(tiny, 0, 0), repeats)
    return out


def main(argv: list[str] | None = None) -> None:
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m motionlearn.budget", description=__doc__.splitlines()[0])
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
                print(f"{name:18s} measured {measured[name]:.3e}   in use {globals()[name]:.3e}")
    if args.spec:
        from motionlearn.spec import spec_document

        spec = ExperimentSpec.model_validate(spec_document(args.spec, runs=args.runs, sets=args.sets))
        est = estimate(spec)
        print(json.dumps(est.to_json(), indent=1))
        print(f"worst case: {est.runs} runs, {est.total_work:.3e} evaluations + pattern updates, "
              f"{human_seconds(est.seconds_estimate)} CPU, longest run {human_seconds(est.run_seconds_max)}")


if __name__ == "__main__":
    main()
