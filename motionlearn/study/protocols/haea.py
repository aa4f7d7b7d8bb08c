"""HAEA protocols: convergence on one target, the population x bits grid, and 2/3/4-DOF robots."""

from __future__ import annotations

from typing import Callable

import numpy as np

from motionlearn.study import cost_model
from motionlearn.study.cost_model import Work
from motionlearn.learning.diagnostics import GRID_METRICS, complete_search
from motionlearn.search.fitness import ReachProblem
from motionlearn.search.haea import HaeaResult, run_haea
from motionlearn.study.figures import grid_panels, per_target_panels, robot_summary
from motionlearn.study.plotting import figure, legend_outside, save
from motionlearn.study.protocols.base import Protocol, RunContext
from motionlearn.core.results import RunResult
from motionlearn.study.protocols.level0 import fixed_targets
from motionlearn.core.spec import RunConfig

READ_BY_SEARCH = ("robot", "controller", "sim", "targets", "fitness", "haea")
"""The config groups a HAEA search reads: the arm, its controller and simulation, the targets, the fitness and
HAEA's own (not the networks', the training process's, nor section 7's controller genes, level 2's paths and
noisy sensors: the source's search has none of them)."""
SEARCH_METRICS = ("best_fitness", "distance", "generations")
"""What a search reports; the tables add the grid optimum, HAEA's gap to it and f_min_feasible (derived from
the answers by ``diagnostics.complete_search`` when the grid is within ``diagnostics.GRID_LIMIT``)."""


def solve_target(
    ctx: RunContext, target: np.ndarray, rng: np.random.Generator
) -> tuple[HaeaResult, dict[str, float], dict]:
    """One HAEA search for one target: the result, its table metrics, and its answer as a record row."""
    problem = ctx.problem(ReachProblem(ctx.config, target))
    result = run_haea(problem, ctx.config.haea, rng)
    details = problem.details(result.best_genome[None, :])
    metrics = {
        "best_fitness": float(result.best_fitness),
        "distance": float(np.asarray(details["d_T"])[0]),
        "generations": float(result.generations),
    }
    answer = {  # the run's own answer, so that a viewer can replay it exactly
        "x": float(target[0]),
        "y": float(target[1]),
        "genome": "".join(map(str, result.best_genome.tolist())),
        "commands_deg": [float(c) for c in np.asarray(details["commands"])[0]],
        **metrics,
    }
    return result, metrics, answer


def search_fixed_targets(ctx: RunContext, solve: Callable, metric_names: tuple[str, ...]) -> RunResult:
    """One search on each of the protocol's fixed targets, in order, from this run's random stream:
    ``solve(target, rng) -> (metrics, answer, best-fitness history)``; the run's metrics are the means over its
    targets of ``metric_names``."""
    rng = ctx.rng()
    targets = fixed_targets(ctx)
    groups, histories, answers = [], {}, []
    for i, target in enumerate(targets):
        metrics, answer, best = solve(target, rng)
        answers.append({"target": i, **answer})
        groups.append(
            {"key": {"target": i, "x": round(float(target[0]), 3), "y": round(float(target[1]), 3)}, "metrics": metrics}
        )
        histories[f"best[{i}]"] = best
        ctx.report(i + 1, len(targets), targets_done=i + 1, targets_total=len(targets))
    means = {m: float(np.mean([g["metrics"][m] for g in groups])) for m in metric_names}
    return RunResult(metrics=means, groups=groups, histories=histories, records={"best": answers})


def run_per_target(ctx: RunContext) -> RunResult:
    """HAEA on each of the protocol's fixed targets, in order, from this run's random stream."""

    def solve(target: np.ndarray, rng: np.random.Generator):
        result, metrics, answer = solve_target(ctx, target, rng)
        return metrics, answer, result.history["best"]

    return search_fixed_targets(ctx, solve, SEARCH_METRICS)


def run_convergence(ctx: RunContext) -> RunResult:
    rng = ctx.rng()
    target = fixed_targets(ctx)[0]
    result, metrics, answer = solve_target(ctx, target, rng)
    metrics["final_mean"] = float(result.history["mean"][-1])
    return RunResult(
        metrics=metrics,
        histories={k: list(map(float, result.history[k])) for k in ("best", "mean", "var")},
        records={"best": [{"target": 0, **answer}]},
    )


def figures_convergence(summary, results, cells, out_dir) -> list[str]:
    """Population mean fitness per generation (mean over runs) with its spread, and the best."""
    paths = []
    for cell in cells:
        runs = [res for (c, _), res in sorted(results.items()) if c == cell.index]
        if not runs:
            continue
        mean = np.array([r.histories["mean"] for r in runs])  # [runs, generations+1]
        var = np.array([r.histories["var"] for r in runs])
        best = np.array([r.histories["best"] for r in runs])
        gens = np.arange(mean.shape[1])
        m, sd = mean.mean(axis=0), np.sqrt(var.mean(axis=0))
        fig, ax = figure(7.6, 4.0)
        ax.plot(gens, m, c="C0", label="population mean fitness\n(mean over runs)")
        ax.fill_between(gens, m - sd, m + sd, color="C0", alpha=0.25, label="± sqrt of the mean\npopulation variance")
        ax.plot(gens, best.mean(axis=0), c="C3", lw=1, label="best fitness\n(mean over runs)")
        ax.set_xlabel("generation (index, 0 = the initial population)")
        ax.set_ylabel("fitness -(alpha d_n + (1 - alpha) T_n) (no unit)")
        hc = cell.config.haea
        ax.set_title(
            f"HAEA convergence on one target: {cell.config.robot.joints} DOF, population {hc.population}, "
            f"{hc.bits} bits a joint, {len(runs)} runs",
            fontsize=9,
        )
        legend_outside(ax)
        paths.append(save(fig, out_dir, f"haea_convergence_cell{cell.index}"))
    return paths


def figures_grid(summary, results, cells, out_dir) -> list[str]:
    """The population x bits overview of haea-grid (a row of panels per bits value)."""
    return [p for p in [grid_panels(summary, out_dir, "haea_grid")] if p]


def figures_robots(summary, results, cells, out_dir) -> list[str]:
    """haea-robots: per target and robot, and the per-robot summary over targets."""
    paths = [per_target_panels(summary, out_dir, "haea_robots"), robot_summary(summary, out_dir, "haea_robots")]
    return [p for p in paths if p]


# ------------------------------------------------------------------ cost models (motionlearn.study.cost_model)


def _searches(cfg: RunConfig, searches: int) -> tuple[int, int, int, float]:
    """(evaluations, simulated steps, result rows, seconds) of ``searches`` HAEA searches of one run."""
    table_steps, table_seconds = cost_model.table_work(cfg)
    ev, st, sec = cost_model.search_seconds(cfg, cfg.haea.population, cfg.haea.generations)
    rows = searches * (1 + cfg.haea.generations + 1)  # a group per target + its best-fitness history
    seconds = table_seconds + (sec + cost_model.PROBLEM_SETUP) * searches
    return ev * searches, table_steps + st * searches, rows, seconds


def cost_per_target(cfg: RunConfig) -> Work:
    """One full search (no early stop) per fixed target."""
    evaluations, steps, rows, seconds = _searches(cfg, cfg.targets.count)
    return Work(evaluations=evaluations, simulated_steps=steps, result_rows=rows, seconds=seconds)


def cost_convergence(cfg: RunConfig) -> Work:
    """One full search; three series of G + 1 values."""
    evaluations, steps, _rows, seconds = _searches(cfg, 1)
    return Work(
        evaluations=evaluations, simulated_steps=steps, result_rows=3 * (cfg.haea.generations + 1), seconds=seconds
    )


HAEA_TRAITS = frozenset({"reaching", "searching", "fixed-targets"})

HAEA_CONVERGENCE = Protocol(
    name="haea-convergence",
    description="Population mean and variance of fitness per generation on one random target (3 DOF, P 20, G 100, B 8).",
    run=run_convergence,
    metrics=("best_fitness", "distance", "final_mean"),
    defaults={"robot.joints": 3, "haea.population": 20, "haea.generations": 100, "haea.bits": 8, "haea.f_min": None},
    figures=figures_convergence,
    reads=READ_BY_SEARCH,
    cost=cost_convergence,
    family="haea",
    traits=HAEA_TRAITS,
    complete=complete_search,
)

HAEA_GRID = Protocol(
    name="haea-grid",
    description="Best fitness, distance and generations over population {5,10,15} x bits {8,5} on 2 random targets (3 DOF).",
    run=run_per_target,
    metrics=(*SEARCH_METRICS, *GRID_METRICS),
    defaults={"robot.joints": 3, "haea.generations": 20, "haea.f_min": -0.08, "targets.count": 2},
    cells=tuple({"haea.population": p, "haea.bits": b} for p in (5, 10, 15) for b in (8, 5)),
    figures=figures_grid,
    group_label="target",
    reads=READ_BY_SEARCH,
    cost=cost_per_target,
    family="haea",
    traits=HAEA_TRAITS,
    complete=complete_search,
)

HAEA_ROBOTS = Protocol(
    name="haea-robots",
    description="HAEA on 30 random targets for 2, 3 and 4 DOF (G 20, P 12, B 5, f_min -0.08).",
    run=run_per_target,
    metrics=(*SEARCH_METRICS, *GRID_METRICS),
    defaults={"haea.generations": 20, "haea.population": 12, "haea.bits": 5, "haea.f_min": -0.08, "targets.count": 30},
    cells=tuple({"robot.joints": n} for n in (2, 3, 4)),
    figures=figures_robots,
    group_label="target",
    reads=READ_BY_SEARCH,
    cost=cost_per_target,
    family="haea",
    traits=HAEA_TRAITS,
    complete=complete_search,
)

HAEA_PROTOCOLS = (HAEA_CONVERGENCE, HAEA_GRID, HAEA_ROBOTS)
