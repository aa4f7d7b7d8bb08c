"""Test-only protocols for tests/services/worker/test_worker.py, registered on import: the example of a plug-in.

A protocol is one declaration in one file: its run function, cells, metrics, cost model
(``cost``: the worst-case ``Work`` of one run, which the service estimates and limits;
without one the service refuses the protocol) and report family. Ray workers are
separate processes: the queue worker makes them import this module through the plugin
hook ``MOTIONLEARN_EXTRA_PROTOCOLS=tests.worker_protocols`` (``Settings.extra_protocols``).

- ``_test-compute``: quick, random (run seed and a shared stream), fills every RunResult part.
- ``_test-poison``: run 0 of every cell always raises; the others are ``_test-compute``.
- ``_test-sleep``: ``sim.steps`` steps of ``sim.dt`` seconds, progress and a checkpoint after each
  step, resumes from a checkpoint; touches ``$MOTIONLEARN_TEST_TOUCH_DIR/<seed>-<cell>-<run>``
  (the step number) so that a test can see whether the task still runs.
- ``_test-uncosted``: ``_test-compute`` without a cost model (the service refuses it; local runs work).
- ``_test-gate``: runs until the file ``$MOTIONLEARN_TEST_TOUCH_DIR/gate-<seed>`` exists (the test opens the
  gate), at most ``sim.t`` seconds, checking it (and reporting progress) every ``sim.dt``; its metric ``opened``
  says whether the gate opened (1) or the time ran out (0).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from motionlearn.study.cost_model import Work
from motionlearn.study.protocols import register
from motionlearn.study.protocols.base import Protocol, RunContext
from motionlearn.core.spec import RunConfig
from motionlearn.core.results import RunResult

TOUCH_DIR_ENV = "MOTIONLEARN_TEST_TOUCH_DIR"


def _compute(ctx: RunContext) -> RunResult:
    rng = ctx.rng()
    x = rng.standard_normal(6) * ctx.config.controller.gain
    shared = ctx.shared_rng("targets").uniform(size=3)
    return RunResult(
        metrics={"mean": float(x.mean()), "first": float(x[0]), "gain": ctx.config.controller.gain},
        groups=[{"key": {"target": i}, "metrics": {"mean": float(v)}} for i, v in enumerate(shared + x[:3])],
        histories={"x": [float(v) for v in x], "third": [1 / 3, 2 / 3]},
        records={"rows": [{"i": i, "v": float(v), "tag": f"r{i}"} for i, v in enumerate(x)]},
        artifacts={"blob": x.tobytes()},
    )


def _poison_inner(ctx: RunContext) -> None:
    raise RuntimeError(f"poison run cell={ctx.cell_index} run={ctx.run_index}")


def _poison(ctx: RunContext) -> RunResult:
    if ctx.run_index == 0:
        _poison_inner(ctx)
    return _compute(ctx)


def _sleep(ctx: RunContext) -> RunResult:
    steps, dt = ctx.config.sim.steps, ctx.config.sim.dt
    start = int(ctx.checkpoint.decode()) if ctx.checkpoint else 0
    touch_dir = os.environ.get(TOUCH_DIR_ENV)
    touch = Path(touch_dir) / f"{ctx.experiment_seed}-{ctx.cell_index}-{ctx.run_index}" if touch_dir else None
    for i in range(start, steps):
        time.sleep(dt)
        ctx.report(i + 1, steps, phase="sleeping")
        if ctx.save_checkpoint is not None:
            ctx.save_checkpoint(str(i + 1).encode())
        if touch is not None:
            touch.write_text(str(i + 1))
    return RunResult(metrics={"resumed_from": float(start), "steps": float(steps - start)})


def _gate(ctx: RunContext) -> RunResult:
    steps, dt = ctx.config.sim.steps, ctx.config.sim.dt
    gate = Path(os.environ[TOUCH_DIR_ENV]) / f"gate-{ctx.experiment_seed}"
    for i in range(steps):
        if gate.exists():
            return RunResult(metrics={"opened": 1.0, "steps": float(i)})
        time.sleep(dt)
        ctx.report(i + 1, steps, phase="gated")
    return RunResult(metrics={"opened": 0.0, "steps": float(steps)})


def cost_compute(cfg: RunConfig) -> Work:
    """Six numbers: 3 metrics, 3 groups, 8 history values, 6 records; about nothing of a core."""
    return Work(result_rows=3 + 3 + 8 + 6, seconds=1e-3)


def cost_sleep(cfg: RunConfig) -> Work:
    """``sim.steps`` sleeps of ``sim.dt``: the run's wall time is its cost (it sleeps on a core's slot)."""
    return Work(result_rows=2, seconds=cfg.sim.steps * cfg.sim.dt)


COMPUTE = register(
    Protocol(
        name="_test-compute",
        description="test: quick random numbers",
        run=_compute,
        metrics=("mean", "first", "gain"),
        cells=({"controller.gain": 0.1}, {"controller.gain": 0.2}),
        group_label="target",
        cost=cost_compute,
    )
)
POISON = register(
    Protocol(
        name="_test-poison",
        description="test: run 0 raises",
        run=_poison,
        metrics=("mean", "first", "gain"),
        cost=cost_compute,
    )
)
SLEEP = register(
    Protocol(
        name="_test-sleep",
        description="test: sleeps, reports progress, checkpoints",
        run=_sleep,
        metrics=("resumed_from", "steps"),
        defaults={"sim.t": 1.0, "sim.dt": 0.1},
        cost=cost_sleep,
    )
)
UNCOSTED = register(
    Protocol(
        name="_test-uncosted",
        description="test: _test-compute without a cost model",
        run=_compute,
        metrics=("mean", "first", "gain"),
    )
)
GATE = register(
    Protocol(
        name="_test-gate",
        description="test: runs until the test opens its gate (at most sim.t seconds)",
        run=_gate,
        metrics=("opened", "steps"),
        defaults={"sim.t": 1.0, "sim.dt": 0.1},
        cost=cost_sleep,
    )
)
