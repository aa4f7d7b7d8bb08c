"""The four network protocols of MODEL.md section 5: nn-capacity, nn-independent,
nn-dependent and nn-seeded. A run is one training process (``motionlearn.learning.training``)
followed by the test on fresh targets; HAEA parameters are haea-robots' (G 20,
P 12, B 5, f_min -0.08, alpha 0.9), networks as section 3.
"""

from __future__ import annotations

import math

import numpy as np

from motionlearn.study import cost_model
from motionlearn.arm.kinematics import Arm
from motionlearn.study.cost_model import Work
from motionlearn.learning.diagnostics import (
    GRID_METRICS,
    NEIGHBOUR_METRIC,
    SEEDED_METRICS,
    complete_training,
    sample_jumps,
)
from motionlearn.study.figures import cell_name, history_bands, jumps_figure, metric_bars
from motionlearn.study.plotting import figure, legend_outside, save
from motionlearn.study.protocols.base import Protocol, RunContext
from motionlearn.core.results import RunResult
from motionlearn.arm.sim import Simulator
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import SpecError

__all__ = ["NN_CAPACITY", "NN_INDEPENDENT", "NN_DEPENDENT", "NN_SEEDED", "NN_PROTOCOLS"]

HAEA_AS_ROBOTS = {
    "haea.generations": 20,
    "haea.population": 12,
    "haea.bits": 5,
    "haea.f_min": -0.08,
    "fitness.alpha": 0.9,
}
ROBOT_CELLS = (
    {"robot.joints": 2, "network.hidden": [6, 6], "training.size": 60},
    {"robot.joints": 3, "network.hidden": [8, 8], "training.size": 80},
    {"robot.joints": 4, "network.hidden": [10, 10], "training.size": 100},
)
CAPACITY_METRICS = ("TS_Total", "DT_m", "f_m")
PLAIN_METRICS = ("DT_m", "f_m", "TS_Total", NEIGHBOUR_METRIC)
SEEDED_LOOP_METRICS = (
    *SEEDED_METRICS,
    "DT_m",
    "f_m",
    "TS_Total",
    NEIGHBOUR_METRIC,
    *(m for m in GRID_METRICS if m != "grid_best_fitness"),
)
"""Table columns; every nn run also stores the other diagnostics (grid_gap, f_min_feasible...) in its metrics."""
ARM_SAMPLE = 8  # test targets drawn in the arm figure


# ------------------------------------------------------------------ runs


def _run(ctx: RunContext, seeded: bool) -> RunResult:
    from motionlearn.learning.training import run_training  # start-up time: training loads numba's kernels

    return run_training(
        ctx.config,
        ctx.rng(),
        seeded=seeded,
        progress=ctx.report,
        checkpoint=ctx.checkpoint,
        save_checkpoint=ctx.save_checkpoint,
        train_fn=ctx.train_fn,
    )


def run_plain(ctx: RunContext) -> RunResult:
    """Section 3: HAEA from random populations, the re-training queue, then the test."""
    return _run(ctx, seeded=False)


def run_seeded(ctx: RunContext) -> RunResult:
    """Section 4: the networks seed HAEA for targets near a trained one (threshold T_H)."""
    return _run(ctx, seeded=True)


# ------------------------------------------------------------------ figures


def _cell_runs(results, cell_index: int) -> list[tuple[int, RunResult]]:
    return [(r, res) for (c, r), res in sorted(results.items()) if c == cell_index]


def _figure_threshold(results, cells, out_dir, name: str) -> str | None:
    return history_bands(
        cells,
        lambda c: _cell_runs(results, c),
        "threshold",
        out_dir,
        name,
        ylabel="nearby threshold T_H (mu)",
        xlabel="targets processed (count)",
        title="Nearby threshold after each target: mean over runs, band ± 1 std",
    )


def _figure_distance_hist(cell, runs, out_dir, name: str) -> str | None:
    d = np.array([row["d_T"] for _, res in runs for row in res.records.get("tested", [])], dtype=float)
    if d.size == 0:
        return None
    fig, ax = figure()
    ax.hist(d, bins=min(40, max(5, d.size // 10)), color="C0", alpha=0.8, label="test targets")
    med = float(np.median(d))
    ax.axvline(med, c="C3", lw=1.2, label=f"median of all {d.size}:\n{med:.2f} mu")
    ax.set_xlabel("distance from the end point to the test target, d_T (mu)")
    ax.set_ylabel("test targets (count)")
    ax.set_title(f"Networks alone on test targets, {len(runs)} run(s): {cell_name(cell.overrides)}", fontsize=9)
    legend_outside(ax)
    return save(fig, out_dir, f"{name}_distance_cell{cell.index}")


def _arm_poses(cell, res: RunResult, sample: np.ndarray):
    """Achieved poses of the trained networks on ``sample`` targets (weights artifact if present)."""
    from motionlearn.learning.training import load_weights, network_commands  # start-up time: numba

    cfg = cell.config
    arm = Arm.from_spec(cfg.robot)
    starts = None
    if "weights" in res.artifacts and cfg.training.start == "home":
        state = load_weights(res.artifacts["weights"], cfg)
        commands = network_commands(state, arm, sample)
    else:  # results loaded without artifacts, or movements from poses: the recorded test movements
        tested = res.records.get("tested", [])
        by_xy = {(round(r["x"], 9), round(r["y"], 9)): r for r in tested}
        rows = [by_xy[(round(float(x), 9), round(float(y), 9))] for x, y in sample]
        commands = np.array([r["commands"] for r in rows])
        if cfg.training.start == "random":
            starts = np.array([r["start"] for r in rows])
    achieved = Simulator.from_config(cfg).final_angles(commands, start_deg=starts)
    return arm, arm.joint_positions(achieved)


def _figure_arm(cell, runs, out_dir, name: str) -> str | None:
    from matplotlib.patches import Circle  # start-up time: matplotlib only when a figure is drawn

    if not runs:
        return None
    run_index, res = runs[0]
    tested = res.records.get("tested", [])
    if not tested:
        return None
    targets = np.array([[r["x"], r["y"]] for r in tested], dtype=float)
    pick = np.linspace(0, len(targets) - 1, min(ARM_SAMPLE, len(targets))).round().astype(int)
    sample = targets[pick]
    arm, poses = _arm_poses(cell, res, sample)
    fig, ax = figure(7.0, 6.6)
    reach = arm.reach
    ax.add_patch(Circle((0, 0), reach, fill=False, ls=":", ec="0.6"))
    for k, (pose, target) in enumerate(zip(poses, sample)):
        color = f"C{k % 10}"
        ax.plot(pose[:, 0], pose[:, 1], "-o", c=color, lw=1.5, ms=3)
        ax.plot(target[0], target[1], "x", c=color, ms=8, mew=2)
        ax.plot([pose[-1, 0], target[0]], [pose[-1, 1], target[1]], ":", c=color, lw=0.8)
    ax.plot(0, 0, "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlim(-1.08 * reach, 1.08 * reach)
    ax.set_ylim(-1.08 * reach, 1.08 * reach)
    ax.set_xlabel("x (mu)")
    ax.set_ylabel("y (mu)")
    ax.set_title(
        f"Trained networks reaching test targets (x), run {run_index}\n{cell_name(cell.overrides)}", fontsize=9
    )
    return save(fig, out_dir, f"{name}_arm_cell{cell.index}")


def _figure_jumps(cell, runs, out_dir, name: str) -> str | None:
    """The incoherence a reader can see (``jumps_figure``) for the cell's median run by DT_m; any other run:
    ``motionlearn jumps RUN_ID``."""
    scored = [
        (float(res.metrics.get("DT_m", math.nan)), r, res)
        for r, res in runs
        if len(sample_jumps(res.records.get("trained", []))[0])
    ]
    scored = [t for t in scored if not math.isnan(t[0])] or scored
    if not scored:
        return None
    scored.sort(key=lambda t: (t[0], t[1]))
    dt, run_index, res = scored[(len(scored) - 1) // 2]
    dt_text = "" if math.isnan(dt) else f", DT_m {dt:.1f} mu"
    fig = jumps_figure(
        res.records["trained"],
        float(cell.config.robot.joint_limit),
        f"Training samples against their nearest neighbour's commands: run {run_index} (median "
        f"of {len(scored)}{dt_text}), {cell_name(cell.overrides)}",
    )
    return save(fig, out_dir, f"{name}_jumps_cell{cell.index}")


def training_figures(name: str, threshold: bool):
    def figures(summary, results, cells, out_dir) -> list[str]:
        """Metrics per cell, threshold histories (nn-seeded), test-distance histograms, trained-arm images, the
        samples' jumps to their nearest neighbours."""
        paths = [metric_bars(summary, out_dir, name, what="per robot")]
        if threshold:
            paths.append(_figure_threshold(results, cells, out_dir, name))
        for cell in cells:
            runs = _cell_runs(results, cell.index)
            paths.append(_figure_distance_hist(cell, runs, out_dir, name))
            paths.append(_figure_arm(cell, runs, out_dir, name))
            paths.append(_figure_jumps(cell, runs, out_dir, name))
        return [p for p in paths if p]

    figures.__name__ = f"figures_{name.replace('-', '_')}"
    return figures


# ------------------------------------------------------------------ cost models (motionlearn.study.cost_model)


def _training_work(cfg: RunConfig, seeded: bool) -> Work:
    """One training run at most: every target of TS_size + TS_RQ searched (and, seeded, searched again with
    G_p generations), every train call using its whole epoch budget, then the test's simulation.

    Target t costs at most ``I_NN * N * (min(t, S) + min(t - 1, S))`` pattern updates: the train call on
    the set (never more than TS_size samples), and the retrain after a failure on one sample fewer.
    """
    size = cfg.training.size
    queue = int(math.floor(cfg.training.queue_factor * size + 1e-9))
    targets = size + queue
    joints, epochs = cfg.robot.joints, cfg.network.most_epochs

    # sum over t = 1..T of min(t, S) + min(t - 1, S): the train call, and the retrain after a failure
    def capped_sum(last: int) -> int:  # sum_{t=1..last} min(t, S)
        if last <= size:
            return last * (last + 1) // 2
        return size * (size + 1) // 2 + (last - size) * size

    patterns = capped_sum(targets) + capped_sum(targets - 1)
    params = cost_model.network_parameters(cfg)
    updates = epochs * patterns * joints
    seconds = epochs * patterns * sum(cost_model.pattern_seconds(p) for p in params)

    ev, steps, sec = cost_model.search_seconds(cfg, cfg.haea.population, cfg.haea.generations)
    evaluations, sim_steps, search_seconds = ev * targets, steps * targets, sec * targets
    if seeded:
        g_p = max(1, cfg.haea.generations // max(1, cfg.seeded.D))
        ev2, steps2, sec2 = cost_model.search_seconds(cfg, cfg.haea.population, g_p)
        evaluations += ev2 * targets
        sim_steps += steps2 * targets
        search_seconds += sec2 * targets
    table_steps, table_seconds = cost_model.table_work(cfg)
    if cfg.training.start == "random":  # every target's search from its own pose tabulates its own table
        table_steps, table_seconds = table_steps * targets, table_seconds * targets
    test_width = cfg.training.test_targets * joints
    test_steps = cfg.sim.steps * test_width
    seconds += search_seconds + table_seconds + cost_model.sim_seconds(cfg.sim.steps, test_width)
    seconds += targets * cost_model.PROBLEM_SETUP  # a ReachProblem (simulator, table from the cache) per target
    rows = targets * (4 + 2 * joints) + cfg.training.test_targets * (4 + joints)
    return Work(
        evaluations=evaluations,
        pattern_updates=updates,
        simulated_steps=sim_steps + table_steps + test_steps,
        result_rows=rows,
        seconds=seconds,
    )


def cost_training(cfg: RunConfig) -> Work:
    """Section 3's training process, worst case."""
    return _training_work(cfg, seeded=False)


def cost_seeded_training(cfg: RunConfig) -> Work:
    """Section 4's improved loop, worst case: a seeded search of G_p generations on top of each full one."""
    return _training_work(cfg, seeded=True)


NN_TRAITS = frozenset({"reaching", "searching"})


def check_fixed_stop(cfg: RunConfig) -> None:
    """The loops without the seeded branch have no threshold for training.stop to read."""
    if cfg.training.stop != "fixed":
        raise SpecError(
            "training.stop",
            f"{cfg.training.stop!r} reads the seeded loop's threshold T_H, which this "
            "protocol has not (nn-seeded and nn-adaptive have): only 'fixed' here",
        )


# ------------------------------------------------------------------ protocols

READ_BY_NN = (
    "robot",
    "controller",
    "sensors",
    "sim",
    "targets.sampler",
    "targets.tolerance",
    "fitness",
    "haea",
    "network",
    "training",
)
"""What an nn run reads (the improved loop's adds ``seeded``): not the HAEA protocols' fixed-target count nor
section 7's controller genes and level 2's paths."""


def plain_loop(
    name: str, description: str, metrics: tuple[str, ...], defaults: dict, cells: tuple, **extra
) -> Protocol:
    """A protocol of the training process (MODEL.md section 3): its run, figures, cost model, family and the
    diagnostics it completes; ``extra``: any other ``Protocol`` field (``source_study``...)."""
    return Protocol(
        name=name,
        description=description,
        run=run_plain,
        metrics=metrics,
        defaults=defaults,
        cells=cells,
        figures=training_figures(name, threshold=False),
        reads=READ_BY_NN,
        check=check_fixed_stop,
        cost=cost_training,
        family="nn",
        traits=NN_TRAITS,
        complete=complete_training(seeded=False, shown=metrics),
        **extra,
    )


def seeded_loop(
    name: str, description: str, metrics: tuple[str, ...], defaults: dict, cells: tuple, **extra
) -> Protocol:
    """A protocol of the improved loop (MODEL.md section 4), as ``plain_loop`` for the training process."""
    return Protocol(
        name=name,
        description=description,
        run=run_seeded,
        metrics=metrics,
        defaults=defaults,
        cells=cells,
        figures=training_figures(name, threshold=True),
        reads=(*READ_BY_NN, "seeded"),
        cost=cost_seeded_training,
        family="nn",
        traits=NN_TRAITS | {"seeded"},
        complete=complete_training(seeded=True, shown=metrics),
        **extra,
    )


NN_CAPACITY = plain_loop(
    "nn-capacity",
    "Training-set size reached (TS_Total) by 3-DOF networks with hidden layers [4,4] to [10,10], 100 training targets.",
    CAPACITY_METRICS,
    {**HAEA_AS_ROBOTS, "robot.joints": 3, "training.size": 100, "network.structure": "independent"},
    tuple({"network.hidden": [h, h]} for h in (4, 6, 8, 10)),
)

NN_INDEPENDENT = plain_loop(
    "nn-independent",
    "Independent per-joint networks for 2/3/4 DOF (hidden [6,6]/[8,8]/[10,10], TS 60/80/100), 200 test targets.",
    PLAIN_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "independent"},
    ROBOT_CELLS,
)

NN_DEPENDENT = plain_loop(
    "nn-dependent",
    "Dependent structure (joint k's net also gets joints 1..k-1's commands) for 2/3/4 DOF, 200 test targets.",
    PLAIN_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent"},
    ROBOT_CELLS,
)

NN_SEEDED = seeded_loop(
    "nn-seeded",
    "Improved loop: the dependent networks seed HAEA (G/D generations, D 4) for targets within the threshold T_H.",
    SEEDED_LOOP_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent", "seeded.D": 4},
    ROBOT_CELLS,
)

NN_PROTOCOLS = (NN_CAPACITY, NN_INDEPENDENT, NN_DEPENDENT, NN_SEEDED)
