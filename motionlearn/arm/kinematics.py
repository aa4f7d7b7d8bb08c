"""Planar serial arm: kinematics and the target sensors (MODEL.md section 1).

Angles are in degrees at the interface; arrays are shaped ``[..., joints]``
for joint angles and ``[..., 2]`` for points (x, y) in mu.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionlearn.core.spec import MAX_JOINTS, RobotSpec


def half_open(phi: np.ndarray) -> np.ndarray:
    """Angles (degrees) in [-180, 180] with -180 taken as 180: the interval (-180, 180] of ``Arm.polar``."""
    return np.where(phi <= -180.0, 180.0, phi)


@dataclass(frozen=True)
class Arm:
    """N revolute joints at relative angles, N links; joint 1 at the origin, home pose along +x."""

    lengths: tuple[float, ...]
    joint_limit: float  # gamma_m, degrees, the same for every joint
    vision: float  # V_m, mu

    def __post_init__(self) -> None:
        object.__setattr__(self, "lengths", tuple(float(s) for s in self.lengths))
        if not 1 <= len(self.lengths) <= MAX_JOINTS:
            raise ValueError(f"an arm has 1..{MAX_JOINTS} links, got {len(self.lengths)}")
        if min(self.lengths) <= 0:
            raise ValueError(f"link lengths must be positive, got {self.lengths}")
        if not 0 < self.joint_limit <= 180:
            raise ValueError(f"joint_limit must be in (0, 180], got {self.joint_limit}")
        if self.vision < self.reach - 1e-9:
            raise ValueError(f"vision {self.vision} must be at least the reach {self.reach}")

    @classmethod
    def from_spec(cls, robot: RobotSpec) -> Arm:
        return cls(tuple(robot.lengths), float(robot.joint_limit), float(robot.vision_distance))

    @property
    def joints(self) -> int:
        return len(self.lengths)

    @property
    def reach(self) -> float:
        return float(sum(self.lengths))

    def headings(self, q_deg: np.ndarray) -> np.ndarray:
        """Cumulative link headings theta_k = q_1 + ... + q_k, radians, [..., N]."""
        q = np.asarray(q_deg, dtype=np.float64)
        self._check_joints(q)
        return np.deg2rad(np.cumsum(q, axis=-1))

    def forward(self, q_deg: np.ndarray) -> np.ndarray:
        """End point A_p, [..., 2].

        Links are summed in joint order by an explicit loop (N <= 8) so that the
        result is the same for any batch shape; BLAS would not guarantee that.
        """
        theta = self.headings(q_deg)
        cos, sin = np.cos(theta), np.sin(theta)
        x = self.lengths[0] * cos[..., 0]
        y = self.lengths[0] * sin[..., 0]
        for k in range(1, self.joints):
            x = x + self.lengths[k] * cos[..., k]
            y = y + self.lengths[k] * sin[..., k]
        return np.stack([x, y], axis=-1)

    def joint_positions(self, q_deg: np.ndarray) -> np.ndarray:
        """Base, every joint and the end point, [..., N+1, 2] (for drawing)."""
        theta = self.headings(q_deg)
        steps = np.stack([np.cos(theta), np.sin(theta)], axis=-1) * np.asarray(self.lengths)[:, None]
        zero = np.zeros(steps.shape[:-2] + (1, 2))
        return np.concatenate([zero, np.cumsum(steps, axis=-2)], axis=-2)

    def polar(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Target seen from the base: distance r and angle phi in degrees, phi in (-180, 180]."""
        p = np.asarray(points, dtype=np.float64)
        r = np.hypot(p[..., 0], p[..., 1])
        phi = np.degrees(np.arctan2(p[..., 1], p[..., 0]))
        return r, half_open(phi)  # arctan2 gives -180 for y = -0.0, x < 0

    def network_inputs(self, points: np.ndarray) -> np.ndarray:
        """The networks' inputs (r / V_m, phi / 180), [..., 2]."""
        return self.inputs_of(*self.polar(points))

    def inputs_of(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """The networks' inputs (r / V_m, phi / 180), [..., 2], of a target seen at (r, phi) (phi in degrees)."""
        return np.stack([r / self.vision, phi / 180.0], axis=-1)

    def distance(self, q_deg: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
        """d_T: distance from the end point to the target, [...]."""
        end = self.forward(q_deg)
        t = np.asarray(target_xy, dtype=np.float64)
        return np.hypot(end[..., 0] - t[..., 0], end[..., 1] - t[..., 1])

    def _check_joints(self, q: np.ndarray) -> None:
        if q.shape[-1:] != (self.joints,):
            raise ValueError(f"joint arrays must end in {self.joints} joints, got shape {q.shape}")
