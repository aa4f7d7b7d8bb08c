"""haea-controller (MODEL.md section 7): the fuzzy controller's gain and speed-input scale per motor as extra
HAEA genes (``motionlearn.search.controller_genes``), against the fixed controller, on haea-robots' targets and seeds.

Cells, for 2, 3 and 4 DOF (haea-robots' G 20, P 12, B 5, f_min -0.08, 30 targets drawn from the experiment seed,
so every cell of a DOF sees the same targets):

- ``fixed``: no controller gene: exactly haea-robots' cell (the same genomes, draws and numbers; a test says so);
- ``gain``: a 4-bit gain gene per motor over [0.05, 2.0];
- ``gain+speed``: and a 3-bit speed-scale gene per motor over [0.5, 4.0];
- ``gain+speed, time weight 0.1``: the same genes with ``fitness -= 0.1 * movement_time / sim.t``, which rewards
  arriving sooner (the source's "smoother, faster or slower movements").

Every gene value of every cell is proven stable before any work (``controller_genes.check_stable``). The
metrics are per target, then the mean over the run's targets: best fitness, distance (mu), movement T_m (deg),
movement time (s), generations and the chosen gain and speed scale. The longer genome draws other random
numbers than haea-robots' (HAEA's stream depends on the genome length), so the evolved cells are compared
with the fixed one on the same targets, not the same draws.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from motionlearn.study import cost_model
from motionlearn.search.controller_genes import STABILITY_HORIZON, GeneReachProblem, check_stable
from motionlearn.study.cost_model import Work
from motionlearn.search.haea import run_haea
from motionlearn.study.protocols.base import Protocol, RunContext
from motionlearn.study.protocols.haea import HAEA_TRAITS, READ_BY_SEARCH, cost_per_target, search_fixed_targets
from motionlearn.study.plotting import (
    INTERVAL_WORDS,
    figure_legend,
    grouped_points,
    interval,
    panel_title,
    save,
    subplots,
    unit_label,
    wrap,
)
from motionlearn.core.results import RunResult
from motionlearn.core.spec import RunConfig

__all__ = ["HAEA_CONTROLLER", "CONTROLLER_PROTOCOLS", "VARIANTS"]

CONTROLLER_METRICS = (
    "best_fitness",
    "distance",
    "movement_deg",
    "movement_time",
    "generations",
    "gain_mean",
    "speed_scale_mean",
)
VARIANTS = (
    {"controller_genes.gain_bits": 0, "controller_genes.speed_bits": 0, "controller_genes.time_weight": 0.0},
    {"controller_genes.gain_bits": 4, "controller_genes.speed_bits": 0, "controller_genes.time_weight": 0.0},
    {"controller_genes.gain_bits": 4, "controller_genes.speed_bits": 3, "controller_genes.time_weight": 0.0},
    {"controller_genes.gain_bits": 4, "controller_genes.speed_bits": 3, "controller_genes.time_weight": 0.1},
)
"""fixed, gain, gain+speed, gain+speed with the time term (module doc)."""


def solve(
    cfg: RunConfig, target: np.ndarray, rng: np.random.Generator, wrap=None
) -> tuple[dict[str, float], dict, list]:
    """One search: its metrics, its answer (a ``records.best`` row) and its best-fitness history (``wrap``:
    ``RunContext.problem``)."""
    problem = GeneReachProblem(cfg, target)
    problem = problem if wrap is None else wrap(problem)
    result = run_haea(problem, cfg.haea, rng)
    d = problem.details(result.best_genome[None, :])
    first = {k: np.asarray(v)[0] for k, v in d.items()}
    metrics = {
        "best_fitness": float(result.best_fitness),
        "distance": float(first["d_T"]),
        "movement_deg": float(first["T_m"]),
        "movement_time": float(first["movement_time"]),
        "generations": float(result.generations),
        "gain_mean": float(np.mean(first["gains"])),
        "speed_scale_mean": float(np.mean(first["speeds"])),
    }
    answer = {
        "x": float(target[0]),
        "y": float(target[1]),
        "genome": "".join(map(str, result.best_genome.tolist())),
        "commands_deg": [float(c) for c in first["commands"]],
        "gains": [float(g) for g in first["gains"]],
        "speed_scales": [float(w) for w in first["speeds"]],
        **metrics,
    }
    return metrics, answer, list(map(float, result.history["best"]))


def run_controller(ctx: RunContext) -> RunResult:
    """HAEA with the controller genes on each fixed target, in order, from the run's stream (haea-robots')."""
    return search_fixed_targets(
        ctx, lambda target, rng: solve(ctx.config, target, rng, ctx.problem), CONTROLLER_METRICS
    )


def cost_controller(cfg: RunConfig) -> Work:
    """haea-robots' searches and response table (``cost_model.table_work`` counts the gene codes too), and the
    stability proof once."""
    work = cost_per_target(cfg)
    genes = cfg.controller_genes
    if not (genes.gain_bits or genes.speed_bits):
        return work
    width = 2 ** (cfg.haea.bits + genes.gain_bits + genes.speed_bits) * cost_model.distinct_plants(cfg)
    proof = int(round(STABILITY_HORIZON / cfg.sim.dt))
    return dataclasses.replace(
        work,
        simulated_steps=work.simulated_steps + proof * width,
        seconds=work.seconds + cost_model.sim_seconds(proof, width),
    )


VARIANT_NAMES = ("fixed gain 0.175", "gain gene", "gain + speed genes", "gain + speed, time weight 0.1")
FIGURE_METRICS = ("best_fitness", "distance", "movement_deg", "movement_time", "gain_mean", "speed_scale_mean")


def variant_name(cfg: RunConfig) -> str:
    """The cell's variant in words (one of ``VARIANT_NAMES`` for the protocol's own cells)."""
    g = cfg.controller_genes
    for variant, name in zip(VARIANTS, VARIANT_NAMES):
        if (g.gain_bits, g.speed_bits, g.time_weight) == tuple(variant.values()):
            return name
    return f"gain bits {g.gain_bits}, speed bits {g.speed_bits}, time weight {g.time_weight:g}"


def figures_controller(summary, results, cells, out_dir) -> list[str]:
    """A panel per metric: per DOF, a bar per variant, the mean over runs of each run's mean over its targets
    with ± std over runs."""
    by_variant: dict[str, dict[int, list]] = {}
    for cell in cells:
        runs = [res for (c, _), res in sorted(results.items()) if c == cell.index]
        if runs:
            by_variant.setdefault(variant_name(cell.config), {})[cell.config.robot.joints] = runs
    if not by_variant:
        return []
    dofs = sorted({n for per_dof in by_variant.values() for n in per_dof})
    fig, axes = subplots(2, 3, 10.8, 6.6)
    for k, metric in enumerate(FIGURE_METRICS):
        ax = axes[k // 3][k % 3]
        series = []
        for name, per_dof in by_variant.items():
            stats = [interval([r.metrics.get(metric, np.nan) for r in per_dof.get(n, [])]) for n in dofs]
            series.append((name, *(np.array(c, dtype=float) for c in zip(*stats))))
        grouped_points(ax, [f"{n} DOF" for n in dofs], series)
        ax.set_title(panel_title(metric), fontsize=8.5)
        ax.set_ylabel(unit_label(metric), fontsize=8)
        if k >= 3:
            ax.set_xlabel("robot", fontsize=8)
    figure_legend(fig, axes, ncol=2)
    runs = max(len(r) for per_dof in by_variant.values() for r in per_dof.values())
    fig.suptitle(
        wrap(
            f"haea-controller: the controller as genes against the fixed gain; points, the mean over "
            f"{runs} runs of each run's mean over its targets; bars, {INTERVAL_WORDS}",
            120,
        ),
        fontsize=10,
    )
    return [save(fig, out_dir, "haea_controller")]


HAEA_CONTROLLER = Protocol(
    name="haea-controller",
    description="Section 7: HAEA with each motor's controller gain (4 bits, 0.05-2) and speed-input scale (3 bits, "
    "0.5-4) as genes, proven stable, against the fixed gain 0.175 on haea-robots' targets, 2/3/4 DOF; "
    "reports movement time.",
    run=run_controller,
    metrics=CONTROLLER_METRICS,
    defaults={"haea.generations": 20, "haea.population": 12, "haea.bits": 5, "haea.f_min": -0.08, "targets.count": 30},
    cells=tuple({"robot.joints": n, **variant} for n in (2, 3, 4) for variant in VARIANTS),
    figures=figures_controller,
    group_label="target",
    check=check_stable,
    reads=(*READ_BY_SEARCH, "controller_genes"),
    cost=cost_controller,
    family="haea",
    traits=HAEA_TRAITS,
    source_study=False,
)

CONTROLLER_PROTOCOLS = (HAEA_CONTROLLER,)
