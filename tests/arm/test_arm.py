"""Kinematics and sensors of the planar arm, against hand-computed poses."""

import math

import numpy as np
import pytest

from motionlearn.arm.kinematics import Arm
from motionlearn.core.spec import RobotSpec


def test_from_spec_defaults():
    arm = Arm.from_spec(RobotSpec())
    assert arm.lengths == (80.0, 80.0, 80.0)
    assert arm.joints == 3 and arm.reach == 240.0 and arm.vision == 240.0 and arm.joint_limit == 120.0
    arm = Arm.from_spec(RobotSpec(joints=2, link_lengths=(50, 30), vision=100, joint_limit=90))
    assert arm.lengths == (50.0, 30.0) and arm.vision == 100.0 and arm.joint_limit == 90.0


def test_invalid_arms_are_refused():
    with pytest.raises(ValueError):
        Arm((80.0, 80.0), 120.0, 100.0)  # vision below reach
    with pytest.raises(ValueError):
        Arm((), 120.0, 1.0)
    with pytest.raises(ValueError):
        Arm((80.0, -1.0), 120.0, 200.0)


def test_forward_hand_poses():
    arm = Arm((80.0, 80.0, 80.0), 120.0, 240.0)
    np.testing.assert_allclose(arm.forward(np.zeros(3)), [240.0, 0.0])  # home: along +x
    # Relative angles: 90 then -90 then -90 -> headings 90, 0, -90.
    np.testing.assert_allclose(arm.forward(np.array([90.0, -90.0, -90.0])), [80.0, 0.0], atol=1e-12)
    q = np.array([30.0, 45.0, -60.0])
    heads = np.radians([30.0, 75.0, 15.0])
    expected = 80.0 * np.array([np.cos(heads).sum(), np.sin(heads).sum()])
    np.testing.assert_allclose(arm.forward(q), expected, rtol=1e-14)


def test_forward_batched_and_unequal_links():
    arm = Arm((50.0, 30.0), 120.0, 80.0)
    q = np.random.default_rng(0).uniform(-120, 120, (4, 5, 2))
    out = arm.forward(q)
    assert out.shape == (4, 5, 2)
    t1 = np.radians(q[..., 0])
    t2 = np.radians(q[..., 0] + q[..., 1])
    np.testing.assert_allclose(out[..., 0], 50 * np.cos(t1) + 30 * np.cos(t2), atol=1e-12)
    np.testing.assert_allclose(out[..., 1], 50 * np.sin(t1) + 30 * np.sin(t2), atol=1e-12)
    with pytest.raises(ValueError):
        arm.forward(np.zeros(3))


def test_joint_positions_chain_ends_at_forward():
    arm = Arm((80.0, 60.0, 40.0, 20.0), 120.0, 200.0)
    q = np.random.default_rng(1).uniform(-120, 120, (7, 4))
    chain = arm.joint_positions(q)
    assert chain.shape == (7, 5, 2)
    np.testing.assert_array_equal(chain[:, 0], 0.0)
    np.testing.assert_allclose(chain[:, -1], arm.forward(q), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(chain, axis=1), axis=-1), np.broadcast_to(arm.lengths, (7, 4)))


def test_polar_and_network_inputs():
    arm = Arm((80.0, 80.0), 120.0, 200.0)
    pts = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0], [-3.0, -0.0], [0.0, -1.0], [1.0, 1.0]])
    r, phi = arm.polar(pts)
    np.testing.assert_allclose(r, [1, 2, 3, 3, 1, math.sqrt(2)])
    np.testing.assert_allclose(phi, [0, 90, 180, 180, -90, 45])
    assert np.all((phi > -180) & (phi <= 180))
    inputs = arm.network_inputs(np.array([[0.0, 100.0]]))
    np.testing.assert_allclose(inputs, [[0.5, 0.5]])
