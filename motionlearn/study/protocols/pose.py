"""nn-pose (MODEL.md section 7, level 2: "the pose becomes a network input"): level 1b from a pose.

Every training and test movement starts at rest at a random pose (``training.start = random``,
``motionlearn.learning.poses``), and HAEA searches each target's commands from it. Cells, for nn-dependent's 2- and
3-DOF cells: the networks with the pose as inputs (``network.pose_inputs``), the same networks without it
(same samples and random numbers: the difference is what the pose input buys), and the faithful
nn-dependent cell from home (the source's setting, its own targets' numbers: the baseline of the seed).
"""

from __future__ import annotations

from motionlearn.study.protocols.nn import HAEA_AS_ROBOTS, PLAIN_METRICS, ROBOT_CELLS, plain_loop

__all__ = ["NN_POSE", "POSE_PROTOCOLS"]

POSE_METRICS = (*PLAIN_METRICS, "turned_m", "targets_tried", "epochs_total")

POSE_CELLS = tuple(
    {**robot, **cell}
    for robot in ROBOT_CELLS[:2]
    for cell in (
        {"training.start": "home", "network.pose_inputs": False},
        {"training.start": "random", "network.pose_inputs": False},
        {"training.start": "random", "network.pose_inputs": True},
    )
)

NN_POSE = plain_loop(
    "nn-pose",
    "Section 7, level 1b from a pose: movements start at random poses; dependent networks with the pose as extra "
    "inputs against the same networks without it and the faithful start at home, 2 and 3 DOF.",
    POSE_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent"},
    POSE_CELLS,
    source_study=False,
)

POSE_PROTOCOLS = (NN_POSE,)
