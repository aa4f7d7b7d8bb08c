"""nn-learners (MODEL.md section 7: "other network types and activation functions could improve the results"): a
radial-basis-function network per joint (``motionlearn.nn.rbf``) against the source's Gaussian MLP, under the
same training process, re-training queue and tests, on the same seeds.

Cells: nn-dependent's 2- and 3-DOF cells (the source's dependent structure, TS 60 / 80), each with
``network.learner`` = ``gaussian-mlp`` (exactly nn-dependent's cell) and ``rbf`` (width 0.3, ridge 1e-3). The
runs of a DOF share their training and test targets and (for the same target) HAEA's draws until their sets
differ. The rbf fit is one linear solve a call: its "epochs" are one per joint and call.
"""

from __future__ import annotations

from motionlearn.diagnostics import complete_training
from motionlearn.protocols.base import Protocol
from motionlearn.protocols.nn import (
    HAEA_AS_ROBOTS,
    NN_TRAITS,
    PLAIN_METRICS,
    ROBOT_CELLS,
    check_fixed_stop,
    cost_training,
    run_plain,
    training_figures,
)

__all__ = ["NN_LEARNERS", "LEARNER_PROTOCOLS"]

LEARNER_METRICS = (*PLAIN_METRICS, "targets_tried", "dropped", "epochs_total")

NN_LEARNERS = Protocol(
    name="nn-learners",
    description="Section 7: a radial-basis-function network per joint (width 0.3, ridge 1e-3) against the "
                "Gaussian MLP, dependent structure, 2 and 3 DOF, the same training process and seeds.",
    run=run_plain,
    metrics=LEARNER_METRICS,
    defaults={**HAEA_AS_ROBOTS, "network.structure": "dependent"},
    cells=tuple({**robot, "network.learner": learner} for robot in ROBOT_CELLS[:2]
                for learner in ("gaussian-mlp", "rbf")),
    figures=training_figures("nn-learners", threshold=False),
    ignores=("seeded", "targets.count", "controller_genes", "sequence"),
    check=check_fixed_stop,
    cost=cost_training,   # the MLP's worst case bounds the rbf's fits too
    family="nn",
    traits=NN_TRAITS,
    complete=complete_training(seeded=False, shown=LEARNER_METRICS),
    source_study=False,
)

LEARNER_PROTOCOLS = (NN_LEARNERS,)
