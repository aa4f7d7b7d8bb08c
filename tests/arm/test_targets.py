"""Reachability and target samplers, against the analytic 2-DOF workspace and exhaustive search."""

import numpy as np
import pytest

from motionlearn.arm.kinematics import Arm
from motionlearn.core.spec import RobotSpec, TargetSpec
from motionlearn.arm.targets import reach_distance, sample_targets


def exhaustive_distance(arm, points, per_joint):
    """Distance to the reachable set by brute force over joints 2..N on a dense grid.

    Joint 1 is exact rather than gridded: rotating the arm about the base moves the end
    point (rho, psi) along its circle, so the nearest rotation within limits is the angle
    difference clipped to [-gamma, gamma], and the law of cosines gives the distance.
    """
    axes = [np.linspace(-arm.joint_limit, arm.joint_limit, per_joint)] * (arm.joints - 1)
    tail = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], -1)
    end = arm.forward(np.concatenate([np.zeros((len(tail), 1)), tail], -1))
    rho, psi = np.hypot(end[:, 0], end[:, 1]), np.degrees(np.arctan2(end[:, 1], end[:, 0]))
    out = []
    for x, y in points:
        r, phi = np.hypot(x, y), np.degrees(np.arctan2(y, x))
        gap = (phi - psi + 180.0) % 360.0 - 180.0
        miss = np.radians(gap - np.clip(gap, -arm.joint_limit, arm.joint_limit))
        d2 = r**2 + rho**2 - 2 * r * rho * np.cos(miss)
        out.append(np.sqrt(max(d2.min(), 0.0)))
    return np.array(out)


def analytic_reachable_2dof(points, length, limit=120.0):
    """Equal links L, |q| <= 120: r = 2L cos(q2/2) and phi = q1 + q2/2."""
    r = np.hypot(points[:, 0], points[:, 1])
    phi = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
    half = np.degrees(np.arccos(np.clip(r / (2 * length), -1, 1)))
    return (r >= 2 * length * np.cos(np.radians(limit / 2))) & (r <= 2 * length) & (np.abs(phi) <= limit + half)


def test_two_dof_matches_analytic_workspace():
    arm = Arm((80.0, 80.0), 120.0, 160.0)
    axis = np.linspace(-171.3, 168.9, 33)
    points = np.stack(np.meshgrid(axis, axis), -1).reshape(-1, 2)
    dist, pose = reach_distance(arm, points, return_pose=True)
    inside = analytic_reachable_2dof(points, 80.0)
    assert 0.3 < inside.mean() < 0.7
    assert dist[inside].max() < 1e-8
    assert dist[~inside].min() > 1e-6
    # the distance is attained by a pose within limits ...
    assert np.abs(pose).max() <= 120.0
    np.testing.assert_allclose(arm.distance(pose, points), dist, atol=1e-9)
    # ... and is the smallest: brute force over q2 (step 0.012 deg) agrees to 0.01 mu
    brute = exhaustive_distance(arm, points, 20001)
    assert np.all(dist <= brute + 1e-9)
    assert np.abs(dist - brute).max() < 0.01


def test_three_dof_against_exhaustive_grid():
    arm = Arm((80.0, 60.0, 40.0), 120.0, 180.0)
    rng = np.random.default_rng(3)
    radius = 200 * np.sqrt(rng.uniform(0, 1, 50))
    angle = rng.uniform(-np.pi, np.pi, 50)
    points = np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
    dist, pose = reach_distance(arm, points, return_pose=True)
    np.testing.assert_allclose(arm.distance(pose, points), dist, atol=1e-9)
    brute = exhaustive_distance(arm, points, 721)  # (q2, q3) every 1/3 degree, q1 exact
    print(f"\n3 DOF: {np.mean(dist < 1e-8):.2f} inside; max(brute - ours) = {np.max(brute - dist):.3f} mu")
    assert np.all(dist <= brute + 1e-9)  # never worse than exhaustive search
    assert np.max(brute - dist) < 0.05  # and is within the grid's own error of it (measured 0.003)
    assert 0.1 < np.mean(dist < 1e-8) < 0.95  # both inside and outside points were tested


@pytest.mark.parametrize("joints", range(1, 9))
def test_reachable_points_have_distance_zero(joints):
    arm = Arm(tuple(np.linspace(80, 40, joints)), 120.0, 80.0 * joints)
    q = np.random.default_rng(joints).uniform(-120, 120, (400, joints))
    assert reach_distance(arm, arm.forward(q)).max() < 1e-8


def test_one_joint_is_an_arc():
    arm = Arm((80.0,), 90.0, 80.0)
    pts = np.array([[80.0, 0.0], [0.0, 100.0], [-80.0, 0.0], [0.0, 0.0], [80 * np.cos(2.0), 80 * np.sin(2.0)]])
    expected = [0.0, 20.0, 80 * np.sqrt(2.0), 80.0, 2 * 80 * np.sin((np.degrees(2.0) - 90) / 2 * np.pi / 180)]
    np.testing.assert_allclose(reach_distance(arm, pts), expected, atol=1e-9)


def test_workspace_sampler_reproducible_and_reachable():
    arm = Arm((80.0, 80.0), 120.0, 160.0)
    a = sample_targets(np.random.default_rng(42), 300, arm, TargetSpec())
    b = sample_targets(np.random.default_rng(42), 300, arm, TargetSpec())
    c = sample_targets(np.random.default_rng(43), 300, arm, TargetSpec())
    assert a.shape == (300, 2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(sample_targets(np.random.default_rng(42), 7, arm), a[:7])  # n does not change the stream
    assert exhaustive_distance(arm, a, 20001).max() <= 1.0 + 0.01  # within tolerance of reachable
    r = np.hypot(a[:, 0], a[:, 1])
    assert r.min() >= 79.0 and r.max() <= 160.0  # the unreachable hole is not sampled
    # area-uniform over the workspace: radii of the annulus part follow r dr
    core = r[(r > 85) & (r < 155)]
    assert 0.4 < np.mean(core > 120) < 0.75


def test_workspace_sampler_default_arm_and_tolerance():
    arm = Arm((80.0, 80.0, 80.0), 120.0, 240.0)
    targets = sample_targets(np.random.default_rng(0), 200, arm, TargetSpec(tolerance=1.0))
    assert targets.shape == (200, 2) and reach_distance(arm, targets).max() <= 1.0
    loose = sample_targets(np.random.default_rng(0), 400, Arm((80.0, 80.0), 120.0, 160.0), TargetSpec(tolerance=15))
    d = reach_distance(Arm((80.0, 80.0), 120.0, 160.0), loose)
    assert d.max() <= 15 and (d > 1).any()
    assert sample_targets(np.random.default_rng(0), 0, arm).shape == (0, 2)


def test_joint_space_sampler():
    arm = Arm((80.0, 80.0, 80.0), 120.0, 240.0)
    spec = TargetSpec(sampler="joint-space")
    a = sample_targets(np.random.default_rng(5), 100, arm, spec)
    assert np.array_equal(a, sample_targets(np.random.default_rng(5), 100, arm, spec))
    q = np.random.default_rng(5).uniform(-120, 120, (100, 3))
    np.testing.assert_allclose(a, arm.forward(q))


def test_front_half_plane_sampler_is_the_workspace_sampler_with_x_at_least_0():
    arm = Arm((80.0, 80.0, 80.0), 120.0, 240.0)
    front = sample_targets(np.random.default_rng(11), 150, arm, TargetSpec(sampler="front-half-plane"))
    assert front.shape == (150, 2) and (front[:, 0] >= 0).all()
    assert exhaustive_distance(arm, front[:40], 801).max() <= 1.0 + 0.05
    # the same candidate stream as the workspace sampler: its accepted points with x >= 0, in order
    whole = sample_targets(np.random.default_rng(11), 400, arm, TargetSpec())
    assert np.array_equal(front, whole[whole[:, 0] >= 0][:150])
    # area-uniform over the half workspace: about as many above the x axis as below it
    assert 0.35 < np.mean(front[:, 1] > 0) < 0.65
    assert np.array_equal(
        sample_targets(np.random.default_rng(11), 9, arm, TargetSpec(sampler="front-half-plane")), front[:9]
    )


def test_a_workspace_too_thin_for_the_tolerance_fails_fast_naming_it():
    """Issue 28 (found by schemathesis: a random trajectory of a 1-joint run held a server thread for minutes):
    the sampler gives up after HOPELESS_DRAWS candidates that kept none, naming targets.tolerance."""
    import time

    from motionlearn.arm.targets import HOPELESS_DRAWS, UnreachableTargets

    arm = Arm.from_spec(RobotSpec(joints=1))
    start = time.monotonic()
    with pytest.raises(UnreachableTargets, match="targets.tolerance: no target within 1e-09 mu"):
        sample_targets(np.random.default_rng(0), 1, arm, TargetSpec(tolerance=1e-9))
    assert time.monotonic() - start < 30
    # a thin but possible workspace still samples (the 1-joint arc with the default tolerance keeps ~3 %)
    points = sample_targets(np.random.default_rng(0), 50, arm, TargetSpec())
    assert len(points) == 50 and HOPELESS_DRAWS > 50 / 0.03


@pytest.mark.parametrize("tolerance, refused", [(3.0, True), (8.0, False)])
def test_check_workspace_refuses_a_share_under_a_thousandth(tolerance, refused):
    """Two links of 80 within 0.001 degrees of home reach (almost) only the point (160, 0) (the arc is 0.006 mu
    long): the set grown by the tolerance t is a disc, a share t^2 / 160^2 of the disc of the reach: 3.5e-4 at
    t = 3 (refused: about 6 of the probe's 16,384 expected), 2.5e-3 at t = 8 (about 41: kept)."""
    from motionlearn.arm.targets import PROBE_DRAWS, PROBE_KEPT, UnreachableTargets, check_workspace

    assert (3.0 / 160) ** 2 * PROBE_DRAWS < PROBE_KEPT / 2 and (8.0 / 160) ** 2 * PROBE_DRAWS > 2 * PROBE_KEPT
    robot, spec = RobotSpec(joints=2, joint_limit=0.001), TargetSpec(tolerance=tolerance)
    if refused:
        with pytest.raises(UnreachableTargets, match="too thin for the tolerance"):
            check_workspace(robot, spec)
    else:
        check_workspace(robot, spec)
        points = sample_targets(np.random.default_rng(1), 5, Arm.from_spec(robot), spec)
        assert np.all(np.hypot(points[:, 0] - 160.0, points[:, 1]) <= tolerance + 0.01)


@pytest.mark.parametrize(
    "joints, limit, tolerance, sampler",
    [
        (2, 120.0, 1.0, "workspace"),
        (3, 120.0, 1.0, "front-half-plane"),
        (4, 120.0, 1.0, "workspace"),
        (1, 120.0, 1.0, "workspace"),
        (1, 120.0, 1e-9, "workspace"),
        (3, 0.001, 1.0, "workspace"),
        (3, 0.001, 1.0, "joint-space"),
    ],
)
def test_check_workspace_agrees_with_the_sampler(joints, limit, tolerance, sampler):
    """What check_workspace refuses, the sampler cannot draw (it gives up, naming targets.tolerance); what it
    accepts, the sampler draws (from another seed than the probe's)."""
    from motionlearn.arm.targets import UnreachableTargets, check_workspace

    robot, spec = RobotSpec(joints=joints, joint_limit=limit), TargetSpec(tolerance=tolerance, sampler=sampler)
    arm = Arm.from_spec(robot)
    try:
        check_workspace(robot, spec)
    except UnreachableTargets:
        with pytest.raises(UnreachableTargets, match="targets.tolerance"):
            sample_targets(np.random.default_rng(7), 1, arm, spec)
        assert (joints, limit, tolerance) in ((1, 120.0, 1e-9), (3, 0.001, 1.0))
        return
    points = sample_targets(np.random.default_rng(7), 30, arm, spec)
    assert len(points) == 30 and (reach_distance(arm, points) <= tolerance + 1e-9).all()
    assert (joints, limit, tolerance) not in ((1, 120.0, 1e-9),) and not (limit < 1 and sampler != "joint-space")


@pytest.mark.parametrize("joints,limit", [(1, 0.001), (2, 0.001), (2, 5.0), (3, 30.0), (4, 120.0), (3, 180.0)])
def test_the_cheap_bound_refuses_no_point_the_search_keeps(joints, limit, monkeypatch):
    """may_reach (the box around the reachable set that sample_targets tests first) is a necessary condition of
    reach_distance <= tolerance: on points uniform in the disc and on points near the set (random poses moved by
    up to three tolerances); it refuses most candidates of a thin workspace; and sample_targets keeps the same
    targets, in the same order, as with the bound switched off (the exact search on every candidate)."""
    from motionlearn.arm import targets

    rng = np.random.default_rng(100 * joints + int(limit))
    lengths = tuple(rng.uniform(20.0, 100.0, joints))
    arm = Arm(lengths=lengths, joint_limit=limit, vision=sum(lengths))
    tolerance = 0.5
    angle = rng.uniform(-np.pi, np.pi, 3000)
    disc = arm.reach * np.sqrt(rng.uniform(0.0, 1.0, 3000))[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    near = arm.forward(rng.uniform(-limit, limit, (3000, joints))) + rng.uniform(-1.5, 1.5, (3000, 2))
    points = np.concatenate([disc, near])
    kept = reach_distance(arm, points) <= tolerance
    passed = targets.may_reach(arm, points, tolerance)
    assert kept.sum() > 100 and not (kept & ~passed).any()
    if limit < 1.0:
        assert passed[:3000].mean() < 0.01  # a thin workspace: the search runs on under 1 % of the candidates
    # (a thin workspace keeps few candidates: 3 targets within 2 mu, so that the search on every one stays short)
    n, spec = (3, TargetSpec(tolerance=2.0)) if limit < 10.0 else (20, TargetSpec(tolerance=tolerance))
    with_bound = sample_targets(np.random.default_rng(5), n, arm, spec)
    monkeypatch.setattr(targets, "may_reach", lambda arm, points, tolerance: np.ones(len(points), dtype=bool))
    assert np.array_equal(sample_targets(np.random.default_rng(5), n, arm, spec), with_bound)
