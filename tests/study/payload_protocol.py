"""A plug-in protocol that reads a config group of its own, registered on import (issue 26: adding a protocol that
reads a new config group touches that protocol's file and the group's model, nothing else).

The group ``extensions.payload`` is ``PayloadSpec`` below (``register_group``); the protocol ``_test-payload``
declares ``reads=("robot", "extensions.payload")``, so every other protocol ignores the group and this one
ignores every other group. A run computes the static gravity torque a payload of ``mass`` at the end point puts
on each joint of the stretched arm (home pose, links along x): tau_j = mass * g * (the lengths from joint j on).
"""

from __future__ import annotations

from pydantic import Field

from motionlearn.core.results import RunResult
from motionlearn.core.spec import Frozen, RunConfig, register_group
from motionlearn.study.cost_model import Work
from motionlearn.study.protocols import register
from motionlearn.study.protocols.base import Protocol, RunContext


class PayloadSpec(Frozen):
    """A mass held at the end point."""

    mass: float = Field(0.5, ge=0, le=100, allow_inf_nan=False, description="the payload's mass, kg")
    gravity: float = Field(9.81, gt=0, le=100, allow_inf_nan=False, description="g, m/s^2")


register_group("payload", PayloadSpec)


def _run(ctx: RunContext) -> RunResult:
    payload = ctx.config.group("payload")
    lengths = ctx.config.robot.lengths
    torques = [payload.mass * payload.gravity * sum(lengths[j:]) for j in range(len(lengths))]
    return RunResult(metrics={"base_torque": torques[0], "last_torque": torques[-1]})


def _cost(cfg: RunConfig) -> Work:
    return Work(evaluations=cfg.robot.joints, result_rows=1, seconds=0.01)


PAYLOAD = register(
    Protocol(
        name="_test-payload",
        description="static gravity torque of a payload (a plug-in)",
        run=_run,
        metrics=("base_torque", "last_torque"),
        deterministic=True,
        cells=({"robot.joints": 2}, {"robot.joints": 3}),
        cost=_cost,
        source_study=False,
        reads=("robot", "extensions.payload"),
    )
)
