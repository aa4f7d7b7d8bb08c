"""The vocabulary of cost models: what one run's work is, the measured speeds, and counting helpers.

Each protocol declares its own cost model (``Protocol.cost``, in the protocol's
file): a function of a cell's ``RunConfig`` that returns the ``Work`` one run of
that cell does *at most*. ``motionlearn.study.estimate`` adds the runs of an experiment up
and the service (``services/limits.py``) compares the sum with its limits. The
counting rules and the constants are explained in ``motionlearn/study/estimate.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

from motionlearn.core.spec import MlpNetworkSpec, RunConfig

# Measured constants (seconds); see motionlearn/study/estimate.py and docs/reliability.md.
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

COST_CONSTANTS = (
    "HAEA_GENERATION",
    "HAEA_EVALUATION",
    "SIM_STEP",
    "SIM_ELEMENT",
    "PATTERN_UPDATE",
    "PATTERN_PARAMETER",
    "PROBLEM_SETUP",
    "RUN_OVERHEAD",
)


@dataclass(frozen=True)
class Work:
    """The worst-case work of ONE run of one cell (``RUN_OVERHEAD`` is added by the budget)."""

    evaluations: int = 0
    """HAEA fitness evaluations (exhaustive grids: their points)."""
    pattern_updates: int = 0
    """Presentations of one pattern to one joint's network."""
    simulated_steps: int = 0
    """Joint-movement steps of batched simulator calls."""
    result_rows: int = 0
    """Rows the run's result holds at most (records, groups, history values)."""
    seconds: float = 0.0
    """That work at the measured speeds, one core."""


def haea_search_work(population: int, generations: int) -> tuple[int, int]:
    """(evaluations, population evaluations) of one HAEA search at most."""
    return population * (1 + 2 * generations), generations + 1


def sim_seconds(steps: int, width: int) -> float:
    return steps * (SIM_STEP + width * SIM_ELEMENT)


def network_parameters(cfg: RunConfig) -> list[int]:
    """Parameters of each joint's network (the dependent structure feeds joint k k more inputs); with
    ``training.grow`` the largest the layers can grow to (each grows by one until the larger is grow_max).
    An rbf network (``network.learner``): what one pattern of its fit touches at most, a row of the basis
    matrix over TS_size centres and its share of the solve, TS_size * (inputs + TS_size / 3 + 1)."""
    joints = cfg.robot.joints
    dependent = cfg.network.structure == "dependent"
    if not isinstance(cfg.network, MlpNetworkSpec):
        size, base = cfg.training.size, cfg.network.shared_inputs(joints)
        return [size * (base + (k if dependent else 0) + size // 3 + 1) for k in range(joints)]
    h1, h2 = cfg.network.hidden
    if cfg.training.grow != "off":
        more = max(0, cfg.training.grow_max - max(h1, h2))
        h1, h2 = h1 + more, h2 + more
    return [h1 * (2 + (k if dependent else 0)) + h1 + h2 * h1 + h2 + h2 + 1 for k in range(joints)]


def pattern_seconds(params: int) -> float:
    return PATTERN_UPDATE + params * PATTERN_PARAMETER


def distinct_plants(cfg: RunConfig) -> int:
    return len(set(cfg.robot.joint_plants))


def table_work(cfg: RunConfig) -> tuple[int, float]:
    """Simulated steps and seconds of building the exact response table (once per run): a row per command code,
    and per controller gene code (``controller_genes``, haea-controller; 0 bits for the source's search)."""
    if cfg.haea.evaluation != "table":
        return 0, 0.0
    genes = cfg.controller_genes
    codes = 2 ** (cfg.haea.bits + genes.gain_bits + genes.speed_bits)
    steps, width = cfg.sim.steps, codes * distinct_plants(cfg)
    return steps * width, sim_seconds(steps, width)


def generation_simulation(cfg: RunConfig, population: int) -> tuple[int, float]:
    """(simulated steps, seconds) of simulating one evaluate call's candidates, at most P + #crossovers = 2P
    genomes; (0, 0.0) with the exact table (nothing is simulated during a search)."""
    if cfg.haea.evaluation != "simulate":
        return 0, 0.0
    width = 2 * population * cfg.robot.joints
    return cfg.sim.steps * width, sim_seconds(cfg.sim.steps, width)


def search_seconds(cfg: RunConfig, population: int, generations: int) -> tuple[int, int, float]:
    """(evaluations, simulated steps, seconds) of one search in cfg's evaluation mode."""
    evaluations, calls = haea_search_work(population, generations)
    call_steps, call_seconds = generation_simulation(cfg, population)
    seconds = calls * HAEA_GENERATION + evaluations * HAEA_EVALUATION + calls * call_seconds
    return evaluations, calls * call_steps, seconds
