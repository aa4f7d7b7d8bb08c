"""Random targets and the arm's reachable set (MODEL.md section 1, Targets).

``reach_distance`` gives, for each point, the distance to the set of end points
the arm reaches with every joint inside its limits. It is an upper bound by
construction (it returns |A_p(q) - p| for a valid pose q), so a point it
accepts is truly within tolerance; the search makes it tight:

1. starts: poses of joints 2..N (a grid for up to 3 joints, fixed
   pseudo-random poses beyond); for each, joint 1 is set analytically
   (rotating the whole arm about the base, the best q_1 is the angle
   difference clipped to the limits), and the nearest few are kept;
2. the best few starts per point are refined together by a batched damped
   Newton method (exact Hessian, Levenberg-Marquardt damping) on the box
   [-gamma, gamma]^N, with an active set for the joint limits.
"""

from __future__ import annotations

import functools

import numpy as np

from motionlearn.arm.kinematics import Arm
from motionlearn.core.spec import RobotSpec, TargetSpec

_GRID_BUDGET = 2048  # start poses of joints 2..N scored per point
_REFINED_STARTS = 4
_ITERATIONS = 100
_CHUNK = 512  # points per block when scoring starts (bounds memory)
_SAMPLER_CHUNK = 64  # workspace sampler: candidates per rng draw
HOPELESS_DRAWS = 65_536
"""The workspace sampler gives up when this many candidates kept none (a 1-joint arm's arc with a tolerance of
1e-9 mu: ten million draws would take minutes); the stream of a sampler that keeps any is unchanged."""


PROBE_DRAWS = 16_384
PROBE_KEPT = 16
"""``check_workspace``: a workspace sampler is refused before any work when fewer than ``PROBE_KEPT`` of a fixed
probe of ``PROBE_DRAWS`` candidates are kept (a share under 1e-3: a sampler keeping that little draws over a
thousand candidates per target, and one keeping none gives up only after ``HOPELESS_DRAWS``). The arms of the
source keep 67 % (2 DOF) to 99 %."""
_PROBE_SEED = 0
_PROBE_BLOCK = 256


class UnreachableTargets(ValueError):
    """The workspace sampler keeps no candidate (or, ``check_workspace``, too few): the message names
    targets.tolerance."""


def _wrap_deg(angle: np.ndarray) -> np.ndarray:
    """Angle difference in (-180, 180]."""
    return 180.0 - np.mod(180.0 - angle, 360.0)


def _start_tails(arm: Arm) -> np.ndarray:
    """Start poses of joints 2..N, [G, N-1] ([1, 0] for one joint).

    Up to two free joints: a grid of cell midpoints with an even count per joint, so no
    start sits exactly at 0 (a straight arm is a saddle where the gradient vanishes and
    Gauss-Newton cannot move). More: fixed pseudo-random poses, so results do not depend
    on any caller's generator.
    """
    free = arm.joints - 1
    if free == 0:
        return np.zeros((1, 0))
    if free <= 2:
        per_joint = 64 if free == 1 else 44
        axis = -arm.joint_limit + (np.arange(per_joint) + 0.5) * (2.0 * arm.joint_limit / per_joint)
        mesh = np.meshgrid(*([axis] * free), indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=-1)
    return np.random.default_rng(20240601).uniform(-arm.joint_limit, arm.joint_limit, (_GRID_BUDGET, free))


def _scored_starts(arm: Arm, tail: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    """The k best full poses [P, k, N] for each point: tails with q_1 set analytically.

    Rotating the whole arm about the base by q_1 moves the end point (rho, psi) along a
    circle, so the best q_1 is the angle difference clipped to the limits, and the squared
    distance follows from the law of cosines.
    """
    zeros = np.zeros(tail.shape[:-1] + (1,))
    end = arm.forward(np.concatenate([zeros, tail], axis=-1))  # q_1 = 0, [G, 2]
    rho = np.hypot(end[:, 0], end[:, 1])
    psi = np.degrees(np.arctan2(end[:, 1], end[:, 0]))
    r = np.hypot(points[:, 0], points[:, 1])
    phi = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
    q1 = np.clip(_wrap_deg(phi[:, None] - psi[None, :]), -arm.joint_limit, arm.joint_limit)
    miss = np.deg2rad(phi[:, None] - psi[None, :] - q1)
    score = r[:, None] ** 2 + rho[None, :] ** 2 - 2.0 * r[:, None] * rho[None, :] * np.cos(miss)
    if k < tail.shape[0]:
        best = np.argpartition(score, k - 1, axis=1)[:, :k]
    else:
        best = np.broadcast_to(np.arange(k), (len(points), k))
    q1_best = np.take_along_axis(q1, best, axis=1)
    return np.concatenate([q1_best[..., None], tail[best]], axis=-1)


def _residual_and_derivatives(arm: Arm, q_rad: np.ndarray, points: np.ndarray):
    """r = A_p(q) - p [M, 2], J = dA_p/dq [M, 2, N] and the tail sums [M, 2, N] (q in radians).

    With C_j, S_j the sums over links k >= j of s_k cos(theta_k), s_k sin(theta_k):
    dA/dq_j = (-S_j, C_j) and d2A/dq_i dq_j = -(C_m, S_m) with m = max(i, j).
    """
    theta = np.cumsum(q_rad, axis=-1)
    lengths = np.asarray(arm.lengths)
    cx, sy = lengths * np.cos(theta), lengths * np.sin(theta)
    tail_c = np.cumsum(cx[..., ::-1], axis=-1)[..., ::-1]
    tail_s = np.cumsum(sy[..., ::-1], axis=-1)[..., ::-1]
    residual = np.stack([tail_c[..., 0], tail_s[..., 0]], axis=-1) - points
    return residual, np.stack([-tail_s, tail_c], axis=-2), np.stack([tail_c, tail_s], axis=-2)


def _refine(arm: Arm, q_rad: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimize |A_p(q) - p|^2 / 2 over the joint box from starts q_rad [M, N], points [M, 2].

    Damped Newton with the exact Hessian (Gauss-Newton alone zig-zags on far-away points,
    whose residual is large), shifted to be positive definite, steps accepted only if they
    lower the cost (Levenberg-Marquardt damping), and an active set for the joint limits.
    Starts that have converged drop out of the batch.
    """
    n = arm.joints
    limit = np.deg2rad(arm.joint_limit)
    eye = np.eye(n)
    deepest = np.maximum.outer(np.arange(n), np.arange(n))  # m = max(i, j)
    scale = arm.reach**2
    q_rad = q_rad.copy()
    residual, jac, tails = _residual_and_derivatives(arm, q_rad, points)
    cost = 0.5 * np.einsum("mi,mi->m", residual, residual)
    damping = np.full(len(q_rad), 1e-3 * scale)
    tiny_cost = 0.5 * (1e-12 * arm.reach) ** 2
    moving = np.flatnonzero(cost > tiny_cost)
    edge = 1e-12
    for _ in range(_ITERATIONS):
        if moving.size == 0:
            break
        q, r, j, c, lam, p = q_rad[moving], residual[moving], jac[moving], cost[moving], damping[moving], points[moving]
        t = tails[moving]
        grad = np.einsum("mij,mi->mj", j, r)
        second = -np.einsum("mi,mik->mk", r, t)[:, deepest]  # sum_c r_c d2A_c/dq_i dq_j
        hess = np.einsum("mij,mik->mjk", j, j) + second
        # Active set: a joint at a limit whose descent direction (-grad) points out of the box
        # stays put; a joint the step would carry past a limit goes to the limit, is held
        # there, and the others are solved again for the rest (at most N passes).
        held = ((q >= limit - edge) & (grad < 0)) | ((q <= -limit + edge) & (grad > 0))
        held_move = np.zeros_like(q)
        for _pass in range(n):
            free = ~held
            pair = free[:, :, None] & free[:, None, :]
            h_free = np.where(pair, hess, 0.0)
            shift = np.maximum(0.0, -np.linalg.eigvalsh(h_free)[:, 0])  # make it positive definite
            normal = h_free + (lam + 1.01 * shift)[:, None, None] * eye
            rhs = np.where(free, grad + np.einsum("mij,mj->mi", hess, held_move), 0.0)
            delta = np.where(free, -np.linalg.solve(normal, rhs[..., None])[..., 0], held_move)
            past = free & (np.abs(q + delta) > limit)
            if not past.any():
                break
            held = held | past
            held_move = np.where(past, np.clip(q + delta, -limit, limit) - q, held_move)
        trial = np.clip(q + delta, -limit, limit)
        trial_r, trial_j, trial_t = _residual_and_derivatives(arm, trial, p)
        trial_c = 0.5 * np.einsum("mi,mi->m", trial_r, trial_r)
        better = trial_c < c
        step = np.abs(trial - q).max(axis=-1)
        q_rad[moving] = np.where(better[:, None], trial, q)
        residual[moving] = np.where(better[:, None], trial_r, r)
        jac[moving] = np.where(better[:, None, None], trial_j, j)
        tails[moving] = np.where(better[:, None, None], trial_t, t)
        cost[moving] = np.where(better, trial_c, c)
        damping[moving] = np.clip(np.where(better, lam * 0.1, lam * 10.0), 1e-12 * scale, 1e12 * scale)
        done = (cost[moving] <= tiny_cost) | (better & (step < 1e-13)) | (~better & (lam >= 1e11 * scale))
        moving = moving[~done]
    return q_rad, np.sqrt(2.0 * cost)


def reach_distance(arm: Arm, points: np.ndarray, return_pose: bool = False):
    """Distance from each point [..., 2] to the reachable set, [...] (0 inside, up to ~1e-9).

    With ``return_pose=True`` also returns the pose in degrees [..., N] that attains it.
    """
    pts = np.asarray(points, dtype=np.float64)
    flat = pts.reshape(-1, 2)
    tail = _start_tails(arm)
    k = min(_REFINED_STARTS, tail.shape[0])
    starts = np.concatenate(
        [_scored_starts(arm, tail, flat[lo : lo + _CHUNK], k) for lo in range(0, len(flat), _CHUNK)]
        or [np.zeros((0, k, arm.joints))]
    )
    q, dist = _refine(arm, np.deg2rad(starts.reshape(-1, arm.joints)), np.repeat(flat, k, axis=0))
    dist = dist.reshape(-1, k)
    pick = np.argmin(dist, axis=1)
    distance = dist[np.arange(len(flat)), pick].reshape(pts.shape[:-1])
    if not return_pose:
        return distance
    pose = np.rad2deg(q.reshape(-1, k, arm.joints)[np.arange(len(flat)), pick])
    return distance, pose.reshape(pts.shape[:-1] + (arm.joints,))


def may_reach(arm: Arm, points: np.ndarray, tolerance: float) -> np.ndarray:
    """A cheap necessary condition for ``reach_distance(arm, points) <= tolerance``, per point [P].

    Link k's absolute angle is within min(k gamma, 180 deg) of the home pose's +x axis, so the reachable set lies in
    the box x in [sum s_k cos(min(k gamma, pi)), reach], |y| <= sum s_k sin(min(k gamma, pi / 2)); a point farther
    than the tolerance from that box is farther from the set, and reach_distance (an upper bound of the distance)
    refuses it too. The slack (1e-6 of the reach) covers the rounding of the bound. For a thin workspace (a small
    gamma) nearly every candidate fails it, and the exact search runs on the few that pass.
    """
    angles = np.minimum(np.arange(1, arm.joints + 1) * np.deg2rad(arm.joint_limit), np.pi)
    lengths = np.asarray(arm.lengths)
    x_lo = float(np.sum(lengths * np.cos(angles)))
    y_hi = float(np.sum(lengths * np.sin(np.minimum(angles, np.pi / 2))))
    dx = np.maximum(x_lo - points[:, 0], 0.0) + np.maximum(points[:, 0] - arm.reach, 0.0)
    dy = np.maximum(np.abs(points[:, 1]) - y_hi, 0.0)
    return np.hypot(dx, dy) <= tolerance + 1e-6 * arm.reach


def sample_targets(rng: np.random.Generator, n: int, arm: Arm, spec: TargetSpec | None = None) -> np.ndarray:
    """n targets [n, 2] from the seeded generator, by ``spec.sampler``.

    "workspace" [assumption]: area-uniform in the disk of radius sum(lengths), keeping only
    points within ``spec.tolerance`` of the reachable set (so: uniform over the workspace
    grown by the tolerance), in the order drawn. "joint-space": forward kinematics of joint
    angles uniform within the limits (denser where the map from joints to points folds).
    "front-half-plane": the workspace sampler's candidates, keeping only those with x >= 0 as well (the side the
    home pose points to; MODEL.md section 1): the same draws, so its targets are the workspace sampler's with
    x >= 0, in the order drawn.
    """
    spec = spec if spec is not None else TargetSpec()
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if spec.sampler == "joint-space":
        q = rng.uniform(-arm.joint_limit, arm.joint_limit, size=(n, arm.joints))
        return arm.forward(q)
    if spec.sampler not in ("workspace", "front-half-plane"):
        raise ValueError(f"unknown target sampler {spec.sampler!r}")
    front = spec.sampler == "front-half-plane"
    # Candidates come in fixed chunks (radius draws, then angle draws, per chunk), so the
    # stream of accepted points does not depend on n: sample_targets(rng, 5) equals the first
    # 5 of sample_targets(rng, 50) from the same state. Several chunks are tested at once.
    accepted: list[np.ndarray] = []
    have, drawn, kept = 0, 0, 0
    while have < n:
        if drawn > 10_000_000:
            raise RuntimeError("workspace sampler: too few candidates are reachable")
        if drawn >= HOPELESS_DRAWS and kept == 0:  # a legitimate workspace keeps > 1 % (P(none) < e^-655)
            raise UnreachableTargets(
                f"targets.tolerance: no target within {spec.tolerance:.3g} mu of the arm's "
                f"reach in {drawn} candidates (the arm's workspace is too thin for the "
                "tolerance; raise it or use targets.sampler 'joint-space')"
            )
        rate = max(kept / drawn if drawn else 0.5, 0.01)
        chunks = int(min(max(np.ceil((n - have) / (rate * _SAMPLER_CHUNK)), 1), 256))
        candidates = []
        for _ in range(chunks):
            radius = arm.reach * np.sqrt(rng.uniform(0.0, 1.0, _SAMPLER_CHUNK))
            angle = rng.uniform(-np.pi, np.pi, _SAMPLER_CHUNK)
            candidates.append(np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1))
        block = np.concatenate(candidates)
        drawn += len(block)
        if front:  # the reach test only where x >= 0 (the same points as testing all, then filtering)
            block = block[block[:, 0] >= 0.0]
        block = block[may_reach(arm, block, spec.tolerance)]  # the same points kept, the search on fewer
        keep = block[reach_distance(arm, block) <= spec.tolerance]
        accepted.append(keep)
        have += len(keep)
        kept += len(keep)
    return np.concatenate(accepted, axis=0)[:n] if accepted else np.zeros((0, 2))


def check_workspace(robot: RobotSpec, spec: TargetSpec) -> None:
    """Refuse, before any work, a workspace sampler that would keep (almost) no candidate: an arm whose reachable
    set grown by ``targets.tolerance`` covers under 1e-3 of the disk of its reach (a joint limit of a fraction of
    a degree, one joint and a tiny tolerance). Raises ``UnreachableTargets`` naming targets.tolerance.

    A pure function of the arm and the sampler (a fixed probe: ``PROBE_DRAWS`` candidates drawn as the sampler
    draws them, from a seed of its own; no run's stream is touched), cached; the probe stops at the
    ``PROBE_KEPT``-th kept candidate, so an ordinary arm costs one block of ``_PROBE_BLOCK`` candidates.
    The joint-space sampler keeps every draw: nothing to check.
    """
    if spec.sampler not in ("workspace", "front-half-plane"):
        return
    kept = _probe_kept(
        tuple(robot.lengths), float(robot.joint_limit), float(spec.tolerance), spec.sampler == "front-half-plane"
    )
    if kept < PROBE_KEPT:
        side = " in the front half-plane (x >= 0)" if spec.sampler == "front-half-plane" else ""
        raise UnreachableTargets(
            f"targets.tolerance: {kept} of {PROBE_DRAWS} candidates{side} are within {spec.tolerance:.3g} mu of what "
            f"the arm reaches (at least {PROBE_KEPT} are needed: a share of 1e-3; the arm's workspace is too thin "
            "for the tolerance, robot.joint_limit "
            f"{robot.joint_limit:.3g} degrees); raise targets.tolerance or robot.joint_limit, or use "
            "targets.sampler 'joint-space'"
        )


@functools.lru_cache(maxsize=512)
def _probe_kept(lengths: tuple[float, ...], joint_limit: float, tolerance: float, front: bool) -> int:
    """Candidates of the fixed probe kept by the sampler's own test, counted up to ``PROBE_KEPT``."""
    arm = Arm(lengths, joint_limit, float(sum(lengths)))
    rng = np.random.default_rng(_PROBE_SEED)
    radius = arm.reach * np.sqrt(rng.uniform(0.0, 1.0, PROBE_DRAWS))
    angle = rng.uniform(-np.pi, np.pi, PROBE_DRAWS)
    points = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    if front:
        points = points[points[:, 0] >= 0.0]
    kept = 0
    for lo in range(0, len(points), _PROBE_BLOCK):
        block = points[lo : lo + _PROBE_BLOCK]
        block = block[may_reach(arm, block, tolerance)]
        if len(block):
            kept += int(np.count_nonzero(reach_distance(arm, block) <= tolerance))
        if kept >= PROBE_KEPT:
            break
    return kept
