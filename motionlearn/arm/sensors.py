"""Noisy sensors (MODEL.md section 7: "further simulations should be performed using noisy sensor inputs").

The arm perceives a target through its vision sensor as polar coordinates (r, phi) seen from the base, and
measures the distance d_T from its end point to the target after a movement. With ``sensors`` sigmas above 0:

- ``see(points)``: r^ = max(0, r + N(0, r_sigma)), phi^ = phi + N(0, phi_sigma) wrapped to (-180, 180]; the
  networks' inputs are (r^ / V_m, phi^ / 180) and the perceived position (r^ cos phi^, r^ sin phi^) is what
  the seeded loop's nearby distance d_NT compares. A target is perceived once each time it is processed
  (training) or tested.
- ``measure(d)``: d^ = max(0, d + N(0, d_sigma)), once for every candidate HAEA evaluates (its fitness uses
  d^; the distances reported, d_T and DT_m, are the true ones: the experimenter's measure, not the arm's).

Draws come from the run's own ``sensors`` stream (``training.STREAMS``), in processing order: ``see`` draws n
r-noises then n phi-noises when r_sigma or phi_sigma is above 0; ``measure`` draws one noise per candidate
when d_sigma is above 0. A sigma of 0 draws nothing and changes no bit: ``see`` returns
``arm.network_inputs(points)`` and the points themselves, ``measure`` its input. The other streams are not
touched, so a noisy run shares its targets, initial weights and threshold with the exact run of its seed.
"""

from __future__ import annotations

import numpy as np

from motionlearn.arm.kinematics import Arm, half_open
from motionlearn.core.spec import SensorsSpec

__all__ = ["Sensors"]


class Sensors:
    """The arm's vision sensor: exact, or with the spec's Gaussian noise drawn from ``rng`` (module doc)."""

    def __init__(self, spec: SensorsSpec, arm: Arm, rng: np.random.Generator | None):
        self.spec, self.arm, self.rng = spec, arm, rng
        if not spec.exact and rng is None:
            raise ValueError("noisy sensors need a random stream")

    @property
    def exact(self) -> bool:
        return self.spec.exact

    @property
    def sees_exactly(self) -> bool:
        return self.spec.r_sigma == 0 and self.spec.phi_sigma == 0

    def see(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(network inputs [n, 2], perceived positions [n, 2]) of targets [n, 2]."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.sees_exactly:
            return self.arm.network_inputs(points), points
        n = len(points)
        r, phi = self.arm.polar(points)
        dr = self.rng.normal(0.0, self.spec.r_sigma, n) if n else np.zeros(0)
        dphi = self.rng.normal(0.0, self.spec.phi_sigma, n) if n else np.zeros(0)
        r_seen = np.maximum(r + dr, 0.0)
        phi_seen = half_open(np.mod(phi + dphi + 180.0, 360.0) - 180.0)  # wrapped to (-180, 180], as Arm.polar
        inputs = self.arm.inputs_of(r_seen, phi_seen)
        rad = np.radians(phi_seen)
        return inputs, np.stack([r_seen * np.cos(rad), r_seen * np.sin(rad)], axis=-1)

    @property
    def measurer(self):
        """What measures HAEA's distances d_T: None when d_T is exact (the fitness's own), else ``measure``."""
        return None if self.spec.d_sigma == 0 else self.measure

    def measure(self, distances: np.ndarray) -> np.ndarray:
        """The distances as the sensor measures them (one draw each when d_sigma > 0)."""
        d = np.asarray(distances, dtype=np.float64)
        if self.spec.d_sigma == 0:
            return d
        return np.maximum(d + self.rng.normal(0.0, self.spec.d_sigma, d.shape), 0.0)
