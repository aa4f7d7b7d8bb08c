"""nn-noisy (MODEL.md section 7: "further simulations should be performed using noisy sensor inputs"): the seeded
loop with the vision sensor's Gaussian noise (``motionlearn.arm.sensors``), against exact sensors, on the same seeds.

Each DOF of nn-seeded (2 and 3; 4 is left to ``--set robot.joints=4``) is three cells: exact sensors (exactly
nn-seeded's cell), and two noise levels, each sigma for r (mu), phi (degrees) and d_T (mu): "low" 2 mu / 1 degree
/ 2 mu and "high" 8 mu / 4 degrees / 8 mu. For scale: a target is 0-160 mu (2 DOF) or 0-240 mu (3 DOF) from
the base, where 1 degree is up to 2.8 or 4.2 mu, and one command step at B = 5 bits moves an end point by up
to 20-30 mu. A noisy run shares its targets, initial weights and initial threshold with the exact run of its
seed (the noise has a stream of its own); the distances reported (DT_m, the diagnostics) are the true ones.
"""

from __future__ import annotations

from motionlearn.study.protocols.nn import HAEA_AS_ROBOTS, ROBOT_CELLS, seeded_loop

__all__ = ["NN_NOISY", "NOISE_LEVELS", "NOISY_PROTOCOLS"]

NOISY_METRICS = (
    "DT_m",
    "f_m",
    "TS_Total",
    "generations_seeded",
    "generations_mean",
    "seeded_fraction",
    "seeded_success",
    "threshold_final",
    "neighbour_jump_deg",
)
NOISE_LEVELS = (
    {"sensors.r_sigma": 0.0, "sensors.phi_sigma": 0.0, "sensors.d_sigma": 0.0},
    {"sensors.r_sigma": 2.0, "sensors.phi_sigma": 1.0, "sensors.d_sigma": 2.0},
    {"sensors.r_sigma": 8.0, "sensors.phi_sigma": 4.0, "sensors.d_sigma": 8.0},
)
"""exact, low, high (module doc)."""

NN_NOISY = seeded_loop(
    "nn-noisy",
    "Section 7: the seeded loop with Gaussian noise on the sensed r, phi and d_T (exact; 2 mu, 1 deg, 2 mu; 8 mu, "
    "4 deg, 8 mu) against exact sensors, 2 and 3 DOF, same seeds.",
    NOISY_METRICS,
    {**HAEA_AS_ROBOTS, "network.structure": "dependent", "seeded.D": 4},
    tuple({**robot, **level} for robot in ROBOT_CELLS[:2] for level in NOISE_LEVELS),
    source_study=False,
)

NOISY_PROTOCOLS = (NN_NOISY,)
