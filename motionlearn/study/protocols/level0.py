"""Level-0 protocols: the motor's step response and the fitness's Pareto front."""

from __future__ import annotations


import numpy as np

from motionlearn.study import cost_model
from motionlearn.arm.kinematics import Arm
from motionlearn.study.cost_model import Work
from motionlearn.search.fitness import ReachProblem
from motionlearn.study.plotting import figure, legend_outside, plant_text, save, subplots
from motionlearn.study.protocols.base import Protocol, RunContext
from motionlearn.core.results import RunResult
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import SpecError
from motionlearn.arm.sim import Simulator
from motionlearn.arm.targets import sample_targets

STEP_REFERENCES = (-1.0, -0.75, -0.5, -0.25, 0.25, 0.5, 0.75, 1.0)
"""References of the step-response figure (0 is left out: its response is identically 0)."""

SETTLING_BAND = 0.02


def step_metrics(t: np.ndarray, y: np.ndarray, ref: float) -> dict[str, float]:
    """Settling time (2 % band), overshoot (%) and final error of one normalized response.

    A response still outside the band at the end gets ``settled = 0`` and the simulated
    time as its settling time (a lower bound), so every metric stays a finite number.
    """
    ratio = y / ref
    outside = np.nonzero(np.abs(ratio - 1.0) > SETTLING_BAND)[0]
    settled = outside.size == 0 or outside[-1] < len(t) - 1
    if outside.size == 0:
        settling = 0.0
    else:
        settling = float(t[min(outside[-1] + 1, len(t) - 1)])
    return {
        "settling_time": settling,
        "settled": float(settled),
        "overshoot_pct": float(max(0.0, (ratio.max() - 1.0) * 100.0)),
        "final_error": float(abs(y[-1] - ref)),
    }


def run_step_response(ctx: RunContext) -> RunResult:
    sim = Simulator.from_config(ctx.config)
    refs = np.array(STEP_REFERENCES)
    traj = sim.trajectories(refs[:, None] * np.ones((1, ctx.config.robot.joints)))
    t = np.asarray(traj["t"])
    y = np.asarray(traj["y"])[:, :, 0]  # [steps+1, refs] of joint 1
    groups, histories = [], {"t": t.tolist()}
    base = y[:, -1] / refs[-1]  # response to +1, the reference curve
    spread = 0.0
    for i, ref in enumerate(refs):
        metrics = step_metrics(t, y[:, i], ref)
        spread = max(spread, float(np.max(np.abs(y[:, i] / ref - base))))
        groups.append({"key": {"reference": float(ref)}, "metrics": metrics})
        histories[f"y[{ref:+.2f}]"] = y[:, i].tolist()
    return RunResult(
        metrics={"curve_spread": spread, "settling_time": max(g["metrics"]["settling_time"] for g in groups)},
        groups=groups,
        histories=histories,
    )


def figures_step_response(summary, results, cells, out_dir) -> list[str]:
    """One panel per plant: the responses to each reference, divided by nothing (the source's figure)."""
    drawn = [(cell, results[(cell.index, 0)]) for cell in cells if (cell.index, 0) in results]
    if not drawn:
        return []
    fig, axes = subplots(1, len(drawn), 4.2 * len(drawn) + 1.6, 3.6, sharey=True)
    for ax, (cell, res) in zip(axes[0], drawn):
        t = res.histories["t"]
        for key, ys in res.histories.items():
            if key.startswith("y["):
                ax.plot(t, ys, lw=1.2, label=f"reference {float(key[2:-1]):+g}")
        ax.axhline(0.0, color="0.85", lw=0.5)
        ax.set_xlabel("time (s)")
        ax.set_title(f"plant {plant_text(cell.config.robot.plant)}, gain {cell.config.controller.gain:g}", fontsize=9)
    axes[0][0].set_ylabel(f"normalized joint position y (1 = {drawn[0][0].config.robot.joint_limit:g} deg)")
    legend_outside(axes[0][-1])
    fig.suptitle("Step responses of one fuzzy-controlled motor", fontsize=10)
    return [save(fig, out_dir, "step_response")]


# ------------------------------------------------------------- pareto front

MAX_EXHAUSTIVE_BITS = 20


def check_exhaustive(cfg: RunConfig) -> None:
    bits = cfg.robot.joints * cfg.haea.bits
    if bits > MAX_EXHAUSTIVE_BITS:
        raise SpecError(
            "haea.bits",
            f"an exhaustive grid of robot.joints * haea.bits = {bits} bits exceeds the limit {MAX_EXHAUSTIVE_BITS}",
        )


def all_genomes(length: int) -> np.ndarray:
    """Every bit string of the given length, MSB first, in counting order."""
    codes = np.arange(2**length, dtype=np.int64)
    shifts = np.arange(length - 1, -1, -1)
    return ((codes[:, None] >> shifts) & 1).astype(np.uint8)


def pareto_mask(d_n: np.ndarray, t_n: np.ndarray) -> np.ndarray:
    """Non-dominated points when both objectives are minimized."""
    order = np.lexsort((t_n, d_n))  # by distance, then movement
    mask = np.zeros(d_n.size, dtype=bool)
    best_t = np.inf
    for i in order:
        if t_n[i] < best_t:
            mask[i] = True
            best_t = t_n[i]
    return mask


def fixed_targets(ctx: RunContext) -> np.ndarray:
    """The protocol's random targets, shared by every run (drawn from the experiment seed)."""
    arm = Arm.from_spec(ctx.config.robot)
    return sample_targets(ctx.shared_rng("targets"), ctx.config.targets.count, arm, ctx.config.targets)


def run_pareto_front(ctx: RunContext) -> RunResult:
    cfg = ctx.config
    target = fixed_targets(ctx)[0]
    problem = ReachProblem(cfg, target)
    details = problem.details(all_genomes(problem.genome_length))
    d_n, t_n, fit = (np.asarray(details[k], dtype=float) for k in ("d_n", "T_n", "fitness"))
    front = pareto_mask(d_n, t_n)
    best = int(np.argmax(fit))
    return RunResult(
        metrics={
            "points": float(d_n.size),
            "pareto_points": float(front.sum()),
            "best_fitness": float(fit[best]),
            "best_distance": float(np.asarray(details["d_T"])[best]),
        },
        records={
            "points": [
                {"d_n": float(a), "T_n": float(b), "fitness": float(f), "pareto": bool(p)}
                for a, b, f, p in zip(d_n, t_n, fit, front)
            ]
        },
        histories={"target": [float(target[0]), float(target[1])]},
    )


def figures_pareto_front(summary, results, cells, out_dir) -> list[str]:
    paths = []
    for cell in cells:
        res = results.get((cell.index, 0))
        if res is None:
            continue
        pts = res.records["points"]
        d_n = np.array([p["d_n"] for p in pts])
        t_n = np.array([p["T_n"] for p in pts])
        on = np.array([p["pareto"] for p in pts])
        fig, ax = figure(6.4, 4.6)
        ax.scatter(t_n[~on], d_n[~on], s=6, c="0.6", label="genome of the grid")
        order = np.argsort(t_n[on])
        ax.plot(t_n[on][order], d_n[on][order], "o-", c="C3", ms=4, label="Pareto front")
        ax.set_xlabel("normalized movement T_n = T_m / T_mmax (no unit)")
        ax.set_ylabel("normalized distance d_n = d_T / V_m (no unit)")
        bits = cell.config.haea.bits
        x, y = res.histories["target"]
        ax.set_title(
            f"Distance against movement: all {len(pts)} genomes of {bits} bits a joint, "
            f"{cell.config.robot.joints} DOF, target ({x:.1f}, {y:.1f}) mu",
            fontsize=9,
        )
        legend_outside(ax)
        paths.append(save(fig, out_dir, f"pareto_front_cell{cell.index}"))
    return paths


# ------------------------------------------------------------- cost models (motionlearn.study.cost_model)


def cost_step_response(cfg: RunConfig) -> Work:
    """Eight references simulated together, one batched call; a group and two series per reference."""
    refs = 8
    steps = cfg.sim.steps
    return Work(
        simulated_steps=steps * refs * cfg.robot.joints,
        result_rows=refs * (steps + 1) * 2,
        seconds=cost_model.sim_seconds(steps, refs * cfg.robot.joints),
    )


def cost_pareto_front(cfg: RunConfig) -> Work:
    """Every point of the exhaustive 2^(N B) grid, looked up (or simulated), and one record per point."""
    points = 2 ** (cfg.robot.joints * cfg.haea.bits)
    table_steps, table_seconds = cost_model.table_work(cfg)
    seconds = (
        table_seconds + cost_model.HAEA_GENERATION + points * cost_model.HAEA_EVALUATION * 4
    )  # details() + records
    if cfg.haea.evaluation == "simulate":
        table_steps += cfg.sim.steps * points * cfg.robot.joints
        seconds += cost_model.sim_seconds(cfg.sim.steps, points * cfg.robot.joints)
    return Work(evaluations=points, simulated_steps=table_steps, result_rows=points, seconds=seconds)


STEP_RESPONSE = Protocol(
    name="step-response",
    description="One fuzzy-controlled motor's response to references in [-1, 1], gain 0.175: the source's plant 4/(s^2+5s+4) and the experiments' 4/(s^2+12s+4).",
    run=run_step_response,
    metrics=("settling_time", "settled", "overshoot_pct", "final_error"),
    defaults={"robot.joints": 1},
    # The source's controller chapter used 4/(s^2+5s+4); the experiments' plant is 4/(s^2+12s+4).
    cells=({"robot.plant": {"num": 4.0, "a1": 5.0, "a0": 4.0}}, {"robot.plant": {"num": 4.0, "a1": 12.0, "a0": 4.0}}),
    figures=figures_step_response,
    group_label="reference",
    deterministic=True,
    reads=("robot", "controller", "sim"),
    cost=cost_step_response,
    family="level0",
)

PARETO_FRONT = Protocol(
    name="pareto-front",
    description="Normalized distance against normalized movement over the exhaustive 3-bit grid (512 points, 3 DOF).",
    run=run_pareto_front,
    metrics=("pareto_points", "best_fitness", "best_distance"),
    defaults={"robot.joints": 3, "haea.bits": 3},
    figures=figures_pareto_front,
    deterministic=True,
    check=check_exhaustive,
    reads=(
        "robot",
        "controller",
        "sim",
        "targets.sampler",
        "targets.tolerance",
        "fitness",
        "haea.bits",
        "haea.evaluation",
    ),
    cost=cost_pareto_front,
    family="level0",
    traits=frozenset({"reaching", "fixed-targets"}),
)

LEVEL0_PROTOCOLS = (STEP_RESPONSE, PARETO_FRONT)
