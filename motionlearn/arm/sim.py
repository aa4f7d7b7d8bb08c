"""Closed-loop joint simulation: fuzzy controller + RK4 motor, batched over candidates.

Semantics (MODEL.md section 1): every evaluation starts at rest at home
(y = 0, y' = 0, u_(-1) = 0). At each step k = 0..S-1 the controller measures
y_k, v_k = (y_k - y_(k-1)) / dt (0 at k = 0) and e_k = ref - y_k, sets
u_k = u_(k-1) + gain * fuzzy(e_k, v_k), and u_k is held over the RK4 step
from t_k to t_(k+1). The result of a movement is y_S at t = S * dt.

Joints do not interact, so every array is shaped ``[..., joints]`` and every
operation is elementwise: a candidate's result never depends on the batch it
is simulated in (bit for bit), which is what makes ``ResponseTable`` exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from motionlearn.arm.fuzzy import rule_base
from motionlearn.arm.motor import PlantCoefficients, Rk4Map
from motionlearn.core.spec import ControllerSpec, Plant, RunConfig, SimSpec


def decode_codes(codes: np.ndarray, bits: int, joint_limit: float) -> np.ndarray:
    """Joint value v in [0, 2^B - 1] -> command in degrees, -gamma + v * 2 gamma / (2^B - 1).

    The one decoding used by the genome, the simulator and the table, so all agree bit for bit.
    """
    step = 2.0 * joint_limit / (2**bits - 1)
    return -joint_limit + np.asarray(codes, dtype=np.float64) * step


MOVEMENT_BAND = 0.02
"""Movement time: a joint has arrived once within 2 % of gamma_m (0.02 normalized) of its command for good."""


class Simulator:
    """Batched closed-loop simulator of N independent joints, each with its own plant."""

    def __init__(
        self,
        plants: Plant | Sequence[Plant],
        controller: ControllerSpec | None = None,
        sim: SimSpec | None = None,
        joint_limit: float = 120.0,
        start_deg: Sequence[float] | None = None,
    ):
        """``start_deg``: the pose (degrees, one per joint) every movement starts from, at rest, the
        controller's output holding it (MODEL.md section 7, level 2); None: home, the source's start."""
        self.plants: tuple[Plant, ...] = (plants,) if isinstance(plants, Plant) else tuple(plants)
        self.controller = controller if controller is not None else ControllerSpec()
        self.sim = sim if sim is not None else SimSpec()
        self.joint_limit = float(joint_limit)
        self.joints = len(self.plants)
        self.dt = float(self.sim.dt)
        self.steps = self.sim.steps
        self._map = Rk4Map.build(self.plants, self.dt)
        self._infer = rule_base(self.controller.and_op, self.controller.accumulation)
        self.start_deg: tuple[float, ...] | None = None
        self._start = None  # (y_0, u_0) at rest at the start pose; None: home
        if start_deg is not None:
            self.start_deg = tuple(float(q) for q in start_deg)
            if len(self.start_deg) != self.joints:
                raise ValueError(f"start_deg has {len(self.start_deg)} angles for {self.joints} joints")
            self._start = self._at_rest(np.array(self.start_deg) / self.joint_limit)

    def _at_rest(self, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y_0, u_0) of joints at rest at normalized positions ``start``: the output a0 y / num holds them
        (y'' = num u - a0 y = 0)."""
        c = PlantCoefficients.of(self.plants)
        return start, c.a0 * start / c.num

    @classmethod
    def from_config(cls, cfg: RunConfig, start_deg: Sequence[float] | None = None) -> Simulator:
        return cls(cfg.robot.joint_plants, cfg.controller, cfg.sim, cfg.robot.joint_limit, start_deg)

    @property
    def key(self) -> tuple:
        """Everything a final position depends on (for caches)."""
        return (self.plants, self.controller, self.sim, self.joint_limit, self.start_deg)

    def distinct(self, sim: SimSpec | None = None) -> tuple[Simulator, list[int]]:
        """A simulator of this arm's distinct (plant, start angle) pairs and each joint's row in it: a table
        simulates each pair once (joints sharing both share a row). ``sim``: another horizon (default this)."""
        starts = self.start_deg if self.start_deg is not None else (None,) * self.joints
        pairs = list(dict.fromkeys(zip(self.plants, starts)))
        rows = [pairs.index(p) for p in zip(self.plants, starts)]
        return (
            Simulator(
                [p for p, _ in pairs],
                self.controller,
                sim or self.sim,
                self.joint_limit,
                None if self.start_deg is None else [q for _, q in pairs],
            ),
            rows,
        )

    def _check(self, ref: np.ndarray) -> np.ndarray:
        ref = np.asarray(ref, dtype=np.float64)
        if ref.shape[-1:] != (self.joints,):
            raise ValueError(f"references must end in {self.joints} joints, got shape {ref.shape}")
        return ref

    def _run(
        self, ref: np.ndarray, record: bool, gain=None, speed=None, band: float | None = None, observe=None, starts=None
    ):
        """The closed loop; one Python loop over time steps, everything else is array arithmetic.

        ``starts`` (normalized, broadcastable to ``ref``): each candidate's own start pose, at rest, in place of
        the simulator's (level 1b from random poses: one pose per test target).

        ``gain`` and ``speed`` (broadcastable to ``ref``): per-candidate controller gains and speed scales
        (default: the controller's). With ``band``, also the last step index k (0..S) at which
        |y_k - ref| > band, -1 if none (``movement_times``). ``observe(k, y_k)`` is called for k = 0..S.
        """
        dt, infer, step = self.dt, self._infer, self._map.step
        gain = self.controller.gain if gain is None else gain
        speed = self.controller.speed_scale if speed is None else speed
        scaled = not (np.isscalar(speed) and speed == 1.0)  # v / 1 is v: the faithful loop skips the division
        y = np.zeros(ref.shape)
        yd = np.zeros(ref.shape)
        u = np.zeros(ref.shape)
        rest = self._at_rest(starts) if starts is not None else self._start  # per candidate, or the simulator's
        if rest is not None:  # at rest at the start pose, the output that holds it
            y = y + rest[0]
            u = u + rest[1]
        y_prev = y  # so that v_0 = (y_0 - y_0) / dt = 0
        ys = us = last_out = None
        if record:
            ys = np.empty((self.steps + 1,) + ref.shape)
            us = np.empty((self.steps + 1,) + ref.shape)
        if band is not None:
            last_out = np.full(ref.shape, -1, dtype=np.int64)
        for k in range(self.steps):
            v = (y - y_prev) / dt
            u = u + gain * infer(ref - y, v / speed if scaled else v)
            if record:
                ys[k], us[k] = y, u
            if band is not None:
                last_out[np.abs(y - ref) > band] = k
            if observe is not None:
                observe(k, y)
            y_prev = y
            y, yd = step(y, yd, u)
        if band is not None:
            last_out[np.abs(y - ref) > band] = self.steps
        if observe is not None:
            observe(self.steps, y)
        if record:
            # The sample at t_S: the final position and the output the controller would
            # compute from it (so u[k] is always "the output computed at t_k").
            v = (y - y_prev) / dt
            ys[self.steps] = y
            us[self.steps] = u + gain * infer(ref - y, v / speed if scaled else v)
        return y, ys, us, last_out

    def final_positions(self, ref: np.ndarray) -> np.ndarray:
        """Normalized final positions y(t) for normalized commands ref = q_cmd / gamma, [..., N]."""
        return self._run(self._check(ref), record=False)[0]

    def movement_times(
        self, ref: np.ndarray, gain=None, speed=None, band: float = MOVEMENT_BAND
    ) -> tuple[np.ndarray, np.ndarray]:
        """(final normalized positions, movement times in s), each [..., N], for normalized commands ``ref``
        and per-candidate ``gain`` / ``speed`` scales (broadcastable; default: the controller's).

        A joint's movement time is the first t_k after which |y - ref| <= ``band`` (normalized: 2 % of
        gamma_m) at every sample up to t_S; ``sim.t`` when y_S itself is outside (not yet settled).
        """
        ref = self._check(ref)
        y, _, _, last_out = self._run(ref, record=False, gain=gain, speed=speed, band=band)
        times = np.minimum(last_out + 1, self.steps) * self.dt
        return y, times

    def final_angles(self, q_cmd_deg: np.ndarray, start_deg: np.ndarray | None = None) -> np.ndarray:
        """Achieved joint angles in degrees for commanded angles in degrees, [..., N]; ``start_deg`` (degrees,
        broadcastable): each movement's own start pose (default: the simulator's)."""
        q = np.asarray(q_cmd_deg, dtype=np.float64)
        if start_deg is None:
            return self.final_positions(q / self.joint_limit) * self.joint_limit
        starts = np.asarray(start_deg, dtype=np.float64) / self.joint_limit
        return self._run(self._check(q / self.joint_limit), record=False, starts=starts)[0] * self.joint_limit

    def observe(self, ref: np.ndarray, observe, gain=None, speed=None) -> np.ndarray:
        """Final normalized positions; ``observe(k, y_k)`` sees every sample k = 0..S on the way (statistics of a
        long simulation without storing it)."""
        return self._run(self._check(ref), record=False, gain=gain, speed=speed, observe=observe)[0]

    def trajectories(self, ref: np.ndarray, gain=None, speed=None) -> dict[str, np.ndarray]:
        """Time series for plots: t [S+1], y and u [S+1, ..., N] (normalized units); ``gain`` / ``speed`` as in
        ``movement_times``."""
        ref = self._check(ref)
        _, ys, us, _ = self._run(ref, record=True, gain=gain, speed=speed)
        return {"t": np.arange(self.steps + 1) * self.dt, "y": ys, "u": us}


# ------------------------------------------------------------ scalar reference


def _fuzzy_scalar(e: float, v: float, and_op: str, accumulation: str) -> float:
    """The rule base written out for two floats (independent of the array code)."""
    mu_e_pos = min(max((e + 1.0) / 2.0, 0.0), 1.0)
    mu_v_pos = min(max((v + 1.0) / 2.0, 0.0), 1.0)
    mu_e_neg, mu_v_neg = 1.0 - mu_e_pos, 1.0 - mu_v_pos
    conj = min if and_op == "min" else (lambda a, b: a * b)
    rules = [  # (firing strength, singleton)
        (conj(mu_e_neg, mu_v_neg), 0.0),
        (conj(mu_e_neg, mu_v_pos), -1.0),
        (conj(mu_e_pos, mu_v_neg), 1.0),
        (conj(mu_e_pos, mu_v_pos), 0.0),
    ]
    acc: dict[float, float] = {}
    for strength, singleton in rules:
        if singleton in acc:
            acc[singleton] = max(acc[singleton], strength) if accumulation == "max" else acc[singleton] + strength
        else:
            acc[singleton] = strength
    total = sum(acc.values())
    return sum(x * w for x, w in acc.items()) / total if total > 0 else 0.0


def simulate_reference(
    ref_list: Sequence[float],
    plants: Plant | Sequence[Plant],
    controller: ControllerSpec | None = None,
    sim: SimSpec | None = None,
    trajectory: bool = False,
    start: Sequence[float] | None = None,
):
    """One candidate, pure Python floats, classic RK4 stages: the straightforward loop.

    Returns the final normalized position of each joint (list), or with
    ``trajectory=True`` the list of each joint's positions y_0..y_S. ``start``: each joint's normalized
    start position, at rest, held by the output a0 y / num (default home).
    """
    controller = controller if controller is not None else ControllerSpec()
    sim = sim if sim is not None else SimSpec()
    plants = [plants] * len(ref_list) if isinstance(plants, Plant) else list(plants)
    dt, steps, gain = float(sim.dt), sim.steps, controller.gain
    results = []
    starts = [0.0] * len(ref_list) if start is None else [float(y) for y in start]
    for ref, plant, y0 in zip(ref_list, plants, starts):
        num, a1, a0 = plant.num, plant.a1, plant.a0

        def f(y, yd, u):
            return yd, num * u - a1 * yd - a0 * y

        y, yd, u = y0, 0.0, a0 * y0 / num
        y_prev = y
        path = [y]
        for _ in range(steps):
            v = (y - y_prev) / dt / controller.speed_scale  # x / 1.0 is x: the faithful loop unchanged
            u = u + gain * _fuzzy_scalar(ref - y, v, controller.and_op, controller.accumulation)
            y_prev = y
            k1 = f(y, yd, u)
            k2 = f(y + dt / 2 * k1[0], yd + dt / 2 * k1[1], u)
            k3 = f(y + dt / 2 * k2[0], yd + dt / 2 * k2[1], u)
            k4 = f(y + dt * k3[0], yd + dt * k3[1], u)
            y, yd = (
                y + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                yd + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
            )
            path.append(y)
        results.append(path if trajectory else y)
    return results


# ------------------------------------------------------------ exact tabulation

_TABLE_CACHE: dict[tuple, ResponseTable] = {}
_TABLE_CACHE_LIMIT = 64


@dataclass(frozen=True, eq=False)
class ResponseTable:
    """Each joint's final normalized position for each of its 2^B command codes.

    Valid because a joint starts at rest and is not coupled to the others, so its
    final position depends only on its own command; the rows are computed by the
    same batched simulator (elementwise), so a lookup equals simulating, bit for bit.
    """

    bits: int
    joint_limit: float
    positions: np.ndarray  # [joints, 2^B], read-only

    @classmethod
    def build(cls, sim: Simulator, bits: int) -> ResponseTable:
        key = sim.key + (int(bits),)
        table = _TABLE_CACHE.get(key)
        if table is None:
            table = cls._compute(sim, int(bits))
            if len(_TABLE_CACHE) >= _TABLE_CACHE_LIMIT:
                _TABLE_CACHE.pop(next(iter(_TABLE_CACHE)))  # oldest first
            _TABLE_CACHE[key] = table
        return table

    @classmethod
    def _compute(cls, sim: Simulator, bits: int) -> ResponseTable:
        if not 1 <= bits <= 24:
            raise ValueError(f"bits must be in 1..24, got {bits}")
        per_plant, row_of_joint = sim.distinct()
        commands = decode_codes(np.arange(2**bits), bits, sim.joint_limit)
        # The same arithmetic as Simulator.final_angles: ref = command / gamma.
        ref = np.repeat((commands / sim.joint_limit)[:, None], per_plant.joints, axis=1)
        finals = per_plant.final_positions(ref)  # [2^B, distinct]
        positions = np.ascontiguousarray(finals[:, row_of_joint].T)
        positions.setflags(write=False)
        return cls(bits, sim.joint_limit, positions)

    @property
    def joints(self) -> int:
        return self.positions.shape[0]

    def final_positions(self, codes: np.ndarray) -> np.ndarray:
        """Normalized final positions for integer codes [..., N]."""
        codes = np.asarray(codes)
        if codes.shape[-1:] != (self.joints,):
            raise ValueError(f"codes must end in {self.joints} joints, got shape {codes.shape}")
        return self.positions[np.arange(self.joints), codes]

    def final_angles(self, codes: np.ndarray) -> np.ndarray:
        """Achieved angles in degrees, equal to Simulator.final_angles(decode_codes(codes))."""
        return self.final_positions(codes) * self.joint_limit


def settling_time(t: np.ndarray, y: np.ndarray, ref: float, band: float = 0.02) -> float:
    """First time after which |y - ref| stays within band * |ref| (nan if it never settles)."""
    outside = np.flatnonzero(np.abs(np.asarray(y) - ref) > band * abs(ref))
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return math.nan
    return float(t[outside[-1] + 1])


def overshoot(y: np.ndarray, ref: float) -> float:
    """Largest excursion beyond the reference, as a fraction of |ref| (0 if none)."""
    y = np.asarray(y)
    beyond = (y - ref) * np.sign(ref)
    return float(max(beyond.max(), 0.0) / abs(ref))
