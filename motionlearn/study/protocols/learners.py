"""nn-learners (MODEL.md section 7: "other network types and activation functions could improve the results"): a
radial-basis-function network per joint (``motionlearn.learning.nn.rbf``) against the source's Gaussian MLP, under the
same training process, re-training queue and tests, on the same seeds.

Cells: nn-dependent's 2- and 3-DOF cells (the source's dependent structure, TS 60 / 80), each with
``network.learner`` = ``gaussian-mlp`` (exactly nn-dependent's cell) and ``rbf`` (width 0.3, ridge 1e-3; the rbf
network has no ``network.hidden``, so its cells leave the robot cell's hidden sizes out). The
runs of a DOF share their training and test targets and (for the same target) HAEA's draws until their sets
differ. The rbf fit is one linear solve a call: its "epochs" are one per joint and call.
"""

from __future__ import annotations

from typing import Any

from motionlearn.core.spec import MLP_ONLY
from motionlearn.study.protocols.nn import HAEA_AS_ROBOTS, PLAIN_METRICS, ROBOT_CELLS, plain_loop

__all__ = ["NN_LEARNERS", "LEARNER_PROTOCOLS"]


def rbf_cell(robot: dict[str, Any]) -> dict[str, Any]:
    """A robot cell for the rbf learner: without the gaussian-mlp's fields (``network.hidden``), which it has not."""
    return {k: v for k, v in robot.items() if k.removeprefix("network.") not in MLP_ONLY}


LEARNER_METRICS = (*PLAIN_METRICS, "targets_tried", "dropped", "epochs_total")

NN_LEARNERS = plain_loop(  # the MLP's cost model bounds the rbf's fits too
    "nn-learners",
    "Section 7: a radial-basis-function network per joint (width 0.3, ridge 1e-3) against the Gaussian MLP, "
    "dependent structure, 2 and 3 DOF, the same training process and seeds.",
    LEARNER_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent"},
    tuple(
        {**robot, "network.learner": "gaussian-mlp"}
        if learner == "mlp"
        else {**rbf_cell(robot), "network.learner": "rbf"}
        for robot in ROBOT_CELLS[:2]
        for learner in ("mlp", "rbf")
    ),
    source_study=False,
)

LEARNER_PROTOCOLS = (NN_LEARNERS,)
