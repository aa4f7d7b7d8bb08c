"""The figures that explain a run: the improved loop's generations, the learned movements' coherence, and
the exact optimum of the genome grid (MODEL.md section 4, issue 11).

Everything here is a pure function of what a run already stores (``RunResult.records``) and of its cell's
config, so the same numbers come out at the end of a run (``training.TrainingProcess.finish``) and when a
report or the API summarizes stored results of an older run that lacks them (``complete``, called by
``protocols.base.summarize``): nothing is recomputed but these figures.

Per trained-target record (``records["trained"]``, one per processed target, see ``training.step``):
``x``, ``y``, ``generations`` (every HAEA generation spent on the target), ``seeded``, ``seed_met_f_min``,
``commands`` (HAEA's answer, degrees), ``haea_fitness``, ``outcome`` (accepted / queued / dropped).

Definitions (MODEL.md section 4; the choices where it is silent are marked):

- ``generations_seeded``: mean over seeded searches of their own generations. A seeded search that met
  ``f_min`` spent the record's ``generations``; one that did not ran exactly ``G_p`` (HAEA stops only at
  ``f_min`` or at its generation budget), the rest of the record's generations being the restart.
  NaN when no search was seeded.
- ``generations_mean``: mean over processed targets of ``generations`` (the training process's own figure;
  equal bit for bit to its counter-based value).
- ``seeded_fraction``: seeded records / processed records.
- ``seeded_success``: seeded records whose seeded search met ``f_min`` / seeded records (NaN if none).
- ``restart_share``: generations of the restarts after failed seeded searches / all generations of the run
  (NaN if the run spent no generation at all).
- ``neighbour_jump_deg``: over the samples finally in the training set (the ``accepted`` records: a
  failed sample is always the last one and is removed at once, so accepted samples stay to the end), the
  mean of ``sum_i |q_i - q_i'|`` (degrees, HAEA's commands) to the sample of the nearest *other* training
  target (Euclidean distance of the targets; ties go to the earlier sample). NaN with fewer than 2 samples.
- ``teacher_gain``, ``teacher_evaluations_mean`` (only when ``training.teacher`` is not ``haea``): the sample's
  fitness minus HAEA's best, and the teacher's own evaluations, per processed target (``teacher_diagnostics``).
- Grid optimum (``grid_best_fitness``): the best fitness of all ``2^(N B)`` genomes of the target's search, found
  exhaustively with the exact tabulated response (the same numbers ``ReachProblem.evaluate`` gives), when
  ``2^(N B) <= GRID_LIMIT``; otherwise not reported. ``grid_gap`` = ``grid_best_fitness`` - HAEA's best fitness
  (>= 0: HAEA searches the same grid). ``f_min_feasible``: 1 if ``grid_best_fitness > f_min`` (some genome beats
  ``f_min``) else 0, per target; a run reports the share of its distinct targets (not reported when
  ``haea.f_min`` is null). For the nn protocols, ``grid_gap`` is the mean over processed targets (each
  HAEA answer, a re-queued target counting once per search) and ``f_min_feasible`` the share of the
  distinct targets processed. A search from a start pose (``training.start = random``: the record's
  ``start``) is compared with the grid from that pose, and each (target, pose) counts as its own target.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import math
from typing import Any, Iterable

import numpy as np

from motionlearn.arm.kinematics import Arm
from motionlearn.search.fitness import ReachProblem, fitness_terms, genomes_from_codes, movement_max
from motionlearn.arm.sim import decode_codes
from motionlearn.core.spec import RunConfig
from motionlearn.core.paths import apply_overrides
from motionlearn.arm.targets import sample_targets

__all__ = [
    "GRID_LIMIT",
    "SEEDED_METRICS",
    "NEIGHBOUR_METRIC",
    "GRID_METRICS",
    "seeded_generations",
    "seeded_diagnostics",
    "neighbour_jump_deg",
    "grid_size",
    "grid_optimum",
    "grid_best",
    "teacher_diagnostics",
    "training_diagnostics",
    "search_diagnostics",
    "complete_training",
    "complete_search",
]

GRID_LIMIT = 2**16
"""Largest genome grid searched exhaustively: 65,536 genomes (2 DOF at B = 5 is 1,024 and at B = 8 is 65,536;
3 DOF at B = 5 is 32,768; 4 DOF at B = 5, 1,048,576, is over it)."""
SEEDED_METRICS = ("generations_seeded", "generations_mean", "seeded_fraction", "seeded_success", "restart_share")
NEIGHBOUR_METRIC = "neighbour_jump_deg"
GRID_METRICS = ("grid_best_fitness", "grid_gap", "f_min_feasible")
_BLOCK = 2**14  # genomes per block of the exhaustive search


def _nan() -> float:
    return float("nan")


def seeded_generations(haea, seeded) -> int:
    """G_p = max(1, G // D) [assumption: floor, at least one generation]."""
    return max(1, int(haea.generations) // int(seeded.D))


# ------------------------------------------------------------------ the improved loop


def seeded_diagnostics(trained: list[dict[str, Any]], g_p: int) -> dict[str, float]:
    """generations_seeded, generations_mean, seeded_fraction, seeded_success, restart_share of one run."""
    processed = len(trained)
    total = 0
    seeded_gens: list[int] = []
    met = 0
    restart = 0
    for r in trained:
        generations = int(r["generations"])
        total += generations
        if not r.get("seeded"):
            continue
        if r.get("seed_met_f_min"):
            met += 1
            seeded_gens.append(generations)
        else:
            if generations < g_p:
                raise ValueError(
                    f"a failed seeded search has {generations} generations, fewer than G_p = {g_p}: "
                    "the records are not from this config"
                )
            seeded_gens.append(g_p)
            restart += generations - g_p
    n_seeded = len(seeded_gens)
    return {
        "generations_seeded": sum(seeded_gens) / n_seeded if n_seeded else _nan(),
        "generations_mean": total / processed if processed else _nan(),
        "seeded_fraction": n_seeded / processed if processed else _nan(),
        "seeded_success": met / n_seeded if n_seeded else _nan(),
        "restart_share": restart / total if total else _nan(),
    }


def sample_jumps(trained: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(commands [S, N], the nearest other sample's commands [S, N]) of a run's final training samples (the
    ``accepted`` records; nearest by target position, ties to the earlier sample); empty with fewer than 2."""
    samples = [r for r in trained if r.get("outcome") == "accepted"]
    if len(samples) < 2:
        return np.zeros((0, 0)), np.zeros((0, 0))
    xy = np.array([[r["x"], r["y"]] for r in samples], dtype=np.float64)
    commands = np.array([r["commands"] for r in samples], dtype=np.float64)
    distance = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    np.fill_diagonal(distance, np.inf)
    nearest = np.argmin(distance, axis=1)  # first index of the minimum: ties to the earlier sample
    return commands, commands[nearest]


def neighbour_jump_deg(trained: list[dict[str, Any]]) -> float:
    """Mean summed |command difference| (degrees) of each final training sample to its nearest other one."""
    mine, theirs = sample_jumps(trained)
    if not len(mine):
        return _nan()
    return float(np.abs(mine - theirs).sum(axis=1).mean())


# ------------------------------------------------------------------ the genome grid


def grid_size(cfg: RunConfig) -> int:
    return 2 ** (cfg.robot.joints * cfg.haea.bits)


def grid_optimum(cfg: RunConfig, target_xy, start_deg=None) -> tuple[float, np.ndarray]:
    """(best fitness, its genome) over every genome of the target's search, in genome order (ties: first);
    ``start_deg``: the pose the search started from (``training.start = random``), default home.

    Exhaustive with the exact tabulated response and the same arithmetic as ``ReachProblem`` (so the
    value equals the best ``ReachProblem.evaluate`` gives over all genomes). Raises ValueError over
    ``GRID_LIMIT``.
    """
    size = grid_size(cfg)
    if size > GRID_LIMIT:
        raise ValueError(
            f"the genome grid has 2^({cfg.robot.joints} x {cfg.haea.bits}) = {size} genomes, more "
            f"than the limit {GRID_LIMIT}"
        )
    problem = ReachProblem(cfg, target_xy, evaluation="table", start_deg=start_deg)  # the exact response table
    table = problem.table
    joints, bits = problem.joints, problem.bits
    radix = 2**bits
    weights = radix ** np.arange(joints - 1, -1, -1, dtype=np.int64)  # joint 0 is the most significant
    best, best_index = -math.inf, -1
    limit = problem.arm.joint_limit
    t_mmax = movement_max(problem.arm, cfg.fitness.t_mmax)
    for lo in range(0, size, _BLOCK):
        index = np.arange(lo, min(size, lo + _BLOCK), dtype=np.int64)
        codes = (index[:, None] // weights[None, :]) % radix
        commands = decode_codes(codes, bits, limit)
        achieved = table.final_angles(codes)
        fit = fitness_terms(
            commands, achieved, problem.target, problem.arm, problem.alpha, t_mmax=t_mmax, start_deg=problem.start
        )["fitness"]
        k = int(np.argmax(fit))
        if fit[k] > best:
            best, best_index = float(fit[k]), int(index[k])
    codes = (np.array([best_index], dtype=np.int64)[:, None] // weights[None, :]) % radix
    return best, genomes_from_codes(codes, bits)[0]


_GRID_CACHE: collections.OrderedDict[tuple, float] = collections.OrderedDict()
_GRID_CACHE_LIMIT = 65536  # entries (about 100 bytes each)


def config_digest(cfg: RunConfig) -> str:
    return hashlib.sha256(cfg.model_dump_json().encode()).hexdigest()


def grid_best(cfg: RunConfig, target_xy, *, digest: str | None = None, start_deg=None) -> float | None:
    """The grid optimum's fitness for one target (from ``start_deg``, default home; cached per config, target and
    pose), None over GRID_LIMIT."""
    if grid_size(cfg) > GRID_LIMIT:
        return None
    x, y = (float(v) for v in np.asarray(target_xy, dtype=np.float64).reshape(2))
    start = None if start_deg is None else tuple(float(q) for q in start_deg)
    key = (digest or config_digest(cfg), x, y, start)
    best = _GRID_CACHE.get(key)
    if best is None:
        best = grid_optimum(cfg, (x, y), start)[0]
        if len(_GRID_CACHE) >= _GRID_CACHE_LIMIT:
            _GRID_CACHE.popitem(last=False)
        _GRID_CACHE[key] = best
    return best


def _feasible(best: float, f_min: float | None) -> float | None:
    return None if f_min is None else float(best > f_min)


# ------------------------------------------------------------------ per protocol family


def teacher_diagnostics(trained: list[dict[str, Any]]) -> dict[str, float]:
    """A teacher other than HAEA's best (``training.teacher``): ``teacher_gain``, the mean over processed targets
    of the sample's fitness minus HAEA's best (above 0: the teacher answered more precisely than HAEA; below:
    it gave fitness up for coherence), and ``teacher_evaluations_mean``, the fitness evaluations the teacher
    spent per processed target beyond HAEA's (0 for the grid teachers, which read a table)."""
    gains = [
        float(r["teacher_fitness"]) - float(r["haea_fitness"])
        for r in trained
        if r.get("teacher_fitness") is not None and r.get("haea_fitness") is not None
    ]
    return {
        "teacher_gain": float(np.mean(gains)) if gains else _nan(),
        "teacher_evaluations_mean": float(np.mean([r.get("teacher_evaluations", 0) for r in trained]))
        if trained
        else _nan(),
    }


def training_diagnostics(
    cfg: RunConfig, trained: list[dict[str, Any]], *, seeded: bool, grid: bool = True
) -> dict[str, float]:
    """The diagnostics of one training-process run (nn protocols) from its trained-target records."""
    out: dict[str, float] = {}
    if seeded:
        out.update(seeded_diagnostics(trained, seeded_generations(cfg.haea, cfg.seeded)))
    out[NEIGHBOUR_METRIC] = neighbour_jump_deg(trained)
    if cfg.training.teacher != "haea":
        out.update(teacher_diagnostics(trained))
    if grid and trained and grid_size(cfg) <= GRID_LIMIT:
        digest = config_digest(cfg)
        gaps, feasible = [], {}
        for r in trained:  # each search from its own start pose (training.start = random), else home
            start = r.get("start")
            best = grid_best(cfg, (r["x"], r["y"]), digest=digest, start_deg=start)
            if r.get("haea_fitness") is not None:
                gaps.append(best - float(r["haea_fitness"]))
            feasible[(float(r["x"]), float(r["y"]), *(start or ()))] = _feasible(best, cfg.haea.f_min)
        out["grid_gap"] = float(np.mean(gaps)) if gaps else _nan()
        if cfg.haea.f_min is not None:
            out["f_min_feasible"] = float(np.mean(list(feasible.values())))
    return out


def search_diagnostics(cfg: RunConfig, answers: Iterable[dict[str, Any]]) -> dict[int, dict[str, float]]:
    """Per target index: grid_best_fitness, grid_gap, f_min_feasible of HAEA's answers (``records["best"]``).

    Empty over GRID_LIMIT.
    """
    if grid_size(cfg) > GRID_LIMIT:
        return {}
    digest = config_digest(cfg)
    out: dict[int, dict[str, float]] = {}
    for a in answers:
        best = grid_best(cfg, (a["x"], a["y"]), digest=digest)
        metrics = {"grid_best_fitness": best, "grid_gap": best - float(a["best_fitness"])}
        feasible = _feasible(best, cfg.haea.f_min)
        if feasible is not None:
            metrics["f_min_feasible"] = feasible
        out[int(a.get("target", 0))] = metrics
    return out


# ------------------------------------------------------------------ filling in stored results


def _missing(metrics: dict[str, Any], names: Iterable[str]) -> bool:
    return any(name not in metrics for name in names)


def complete_training(seeded: bool, shown: Iterable[str]):
    """A ``Protocol.complete`` for the nn protocols: the training diagnostics among ``shown`` (the protocol's
    table) that a stored result lacks. The grid figures (a few ms a 3-DOF target) only where shown."""
    shown = tuple(shown)
    grid_shown = any(m in shown for m in GRID_METRICS)

    def complete(cfg: RunConfig, result):
        wanted = [m for m in (*(SEEDED_METRICS if seeded else ()), NEIGHBOUR_METRIC) if m in shown]
        if grid_shown and grid_size(cfg) <= GRID_LIMIT:
            wanted += [
                m
                for m in ("grid_gap", "f_min_feasible")
                if m in shown and (m != "f_min_feasible" or cfg.haea.f_min is not None)
            ]
        trained = result.records.get("trained")
        if trained is None or not _missing(result.metrics, wanted):
            return result
        derived = training_diagnostics(
            cfg, trained, seeded=seeded, grid=grid_shown and _missing(result.metrics, ("grid_gap",))
        )
        return dataclasses.replace(result, metrics={**derived, **result.metrics})

    complete.__name__ = f"complete_training_{'seeded' if seeded else 'plain'}"
    return complete


def complete_search(cfg: RunConfig, result):
    """A ``Protocol.complete`` for the HAEA protocols: per target (``groups``) and per run (their mean) the
    grid optimum, HAEA's gap to it and f_min_feasible, from the answers in ``records["best"]``."""
    answers = result.records.get("best")
    if not answers or grid_size(cfg) > GRID_LIMIT:
        return result
    per_target = search_diagnostics(cfg, answers)
    groups = []
    for g in result.groups:
        extra = per_target.get(int(g["key"].get("target", -1)), {})
        groups.append({**g, "metrics": {**extra, **g["metrics"]}} if extra else g)
    means = {
        name: float(np.mean([m[name] for m in per_target.values()]))
        for name in GRID_METRICS
        if per_target and all(name in m for m in per_target.values())
    }
    return dataclasses.replace(result, groups=groups, metrics={**means, **result.metrics})


# ------------------------------------------------------------------ a measurement for docs/spec.md


def feasibility(joints: int, targets: int, seed: int = 0, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Share of random targets (the configured sampler) for which some genome beats f_min, per T_mmax reading
    and V_m reading (reach, and 240 where the arm's reach is at most 240)."""
    base = apply_overrides(RunConfig(), {"robot.joints": joints, **(overrides or {})})
    points = sample_targets(np.random.default_rng(seed), targets, Arm.from_spec(base.robot), base.targets)
    out: dict[str, Any] = {
        "joints": joints,
        "targets": targets,
        "seed": seed,
        "f_min": base.haea.f_min,
        "bits": base.haea.bits,
        "shares": {},
    }
    visions: list[float | None] = [None] + ([240.0] if base.robot.reach < 240.0 else [])
    for t_mmax in ("joint-limit", "full-range"):
        for vision in visions:
            cfg = apply_overrides(base, {"fitness.t_mmax": t_mmax, "robot.vision": vision})
            best = np.array([grid_optimum(cfg, p)[0] for p in points])
            key = f"t_mmax={t_mmax} V_m={'reach' if vision is None else f'{vision:g}'}"
            out["shares"][key] = float(np.mean(best > cfg.haea.f_min))
    return out


def main(argv: list[str] | None = None) -> None:
    import argparse
    import json

    parser = argparse.ArgumentParser(
        description="f_min_feasible of random targets under the V_m and T_mmax readings (exhaustive genome grid)"
    )
    parser.add_argument("--joints", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--targets", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for joints in args.joints:
        print(json.dumps(feasibility(joints, args.targets, args.seed)))


if __name__ == "__main__":
    main()
