"""Level 1b from a pose (MODEL.md section 7, level 2: "the pose becomes a network input").

The source's movements all start at home. With ``training.start = "random"`` every training and test movement
starts instead at rest at a pose q0 drawn uniformly in the joint limits, [-gamma_m, gamma_m] per joint
**[assumption]**. HAEA searches that target's commands from the pose (``ReachProblem(start_deg=q0)``: T_m is
the angle each motor turns), and testing simulates each test movement from its own pose. With
``network.pose_inputs`` the networks also see the pose: each joint's inputs become
``(r/V_m, phi/180, q0_0/gamma_m .. q0_(N-1)/gamma_m)``, then the dependent structure's upstream commands
(``nn.state.base_width``). Without it the networks learn, from the same samples, commands that ignore the
pose: the two differ only in what the networks see, on the same random numbers.

Draws come from the run's sixth stream, ``poses`` (``training.STREAMS``; ``rng.spawn(6)`` keeps the first
five): at the start one ``uniform(-gamma_m, gamma_m, (test_targets, N))`` call for the test poses, then one
``uniform(-gamma_m, gamma_m, N)`` call per processed target (a queued target gets a new pose when it comes
back). With ``"home"`` nothing is drawn and every number is the source's. The joint angles are sensed
exactly (the noisy sensors of ``motionlearn.arm.sensors`` are the vision sensor's). The seeded loop's nearby
distance d_NT stays the distance between targets **[assumption]**: the pose is not part of "nearby".
"""

from __future__ import annotations

import numpy as np

from motionlearn.core.spec import RunConfig

__all__ = ["Poses", "with_pose"]


def with_pose(inputs: np.ndarray, poses, limit: float) -> np.ndarray:
    """The networks' inputs [n, 2] with each row's start pose / gamma_m after them ([n, 2 + N]; ``poses``
    in degrees, [N] or [n, N])."""
    poses = np.asarray(poses, dtype=np.float64)
    return np.hstack([inputs, np.broadcast_to(poses / limit, (inputs.shape[0], poses.shape[-1]))])


class Poses:
    """Where a run's movements start (module doc): home, or poses drawn from ``rng``."""

    def __init__(self, cfg: RunConfig, rng: np.random.Generator | None):
        self.random = cfg.training.start == "random"
        self.pose_inputs = bool(cfg.network.pose_inputs)
        self.joints = cfg.robot.joints
        self.limit = float(cfg.robot.joint_limit)
        self.rng = rng
        if self.random and rng is None:
            raise ValueError("random start poses need a random stream")

    def draw(self, n: int | None = None) -> np.ndarray | None:
        """``n`` poses [n, N] in degrees (``n`` None: one pose [N]); None when movements start at home."""
        if not self.random:
            return None
        shape = self.joints if n is None else (int(n), self.joints)
        return self.rng.uniform(-self.limit, self.limit, shape)

    def inputs(self, inputs: np.ndarray, poses: np.ndarray | None) -> np.ndarray:
        """The networks' inputs: ``inputs`` [n, 2], and with pose inputs each row's pose / gamma_m after them."""
        return with_pose(inputs, poses, self.limit) if self.pose_inputs else inputs
