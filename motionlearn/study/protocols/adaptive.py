"""Adaptive training (MODEL.md section 7, the source's future work): nn-adaptive stops drawing training targets
once the seeded loop's threshold has converged, against the fixed training-set size; nn-growing grows the
hidden layers when samples keep failing, against the source's fixed sizes; both on the same seeds.

Each DOF of nn-seeded (2 and 3; 4 is left to ``--set robot.joints=4``) is two cells: ``training.stop =
fixed`` (exactly nn-seeded's cell) and ``threshold-converged`` (``training.stop_window`` 10 processed
targets, ``training.stop_tolerance`` 5 %: both fields, so a sweep varies them). Runs of the two cells share
their random numbers (a run's seed depends on the experiment seed and the run index only), so a stopped
run is the fixed run cut short: the difference of the cells is the stopping rule's effect alone. Time is
reported as work, which the seed fixes: targets tried, new targets, HAEA generations and network epochs.
"""

from __future__ import annotations

from motionlearn.study.protocols.nn import HAEA_AS_ROBOTS, PLAIN_METRICS, ROBOT_CELLS, plain_loop, seeded_loop

__all__ = ["NN_ADAPTIVE", "NN_GROWING", "ADAPTIVE_PROTOCOLS"]

ADAPTIVE_METRICS = (
    "DT_m",
    "f_m",
    "TS_Total",
    "new_targets",
    "targets_tried",
    "epochs_total",
    "generations_mean",
    "threshold_final",
    "stopped_early",
)
STOPS = ("fixed", "threshold-converged")

NN_ADAPTIVE = seeded_loop(
    "nn-adaptive",
    "Section 7: the seeded loop with training stopped once T_H converges (range over the last 10 targets within 5 % "
    "of its mean) against the fixed TS_size, 2 and 3 DOF, same seeds.",
    ADAPTIVE_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent", "seeded.D": 4},
    tuple({**robot, "training.stop": stop} for robot in ROBOT_CELLS[:2] for stop in STOPS),
    source_study=False,  # its cost model is the fixed size's: a stop only shortens a run
)

GROWING_METRICS = tuple(dict.fromkeys((*PLAIN_METRICS, "hidden_final", "grown", "epochs_total", "targets_tried")))
GROWING_START = [2, 2]

NN_GROWING = plain_loop(
    "nn-growing",
    "Section 7: dependent networks that start at hidden [2,2] and grow a neuron per layer after 3 failed samples in a "
    "row (at most 16) against the source's fixed sizes, 2 and 3 DOF, same seeds.",
    GROWING_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent"},
    tuple(
        cell
        for robot in ROBOT_CELLS[:2]
        for cell in (
            {**robot, "training.grow": "off"},
            {**robot, "network.hidden": GROWING_START, "training.grow": "failures"},
        )
    ),
    source_study=False,
)

ADAPTIVE_PROTOCOLS = (NN_ADAPTIVE, NN_GROWING)
