"""Genome decoding and the fitness HAEA maximizes (MODEL.md section 2).

Genome: uint8 array of 0/1 bits, B bits per joint, joints concatenated, most
significant bit first, plain binary. Joint value v in [0, 2^B - 1] decodes to
-gamma + v * 2 gamma / (2^B - 1) degrees.

Fitness: T_m = sum |commanded angles|, T_mmax = N 2 gamma (``fitness.t_mmax = "full-range"``: a motor's full
range of movement, 240 degrees, the default since 2026-12-24 [assumption, decided]) or N gamma (``"joint-limit"``,
the earlier default, now the named alternative), T_n = T_m / T_mmax;
d_T = distance from the achieved end point to the target, d_n = d_T / V_m;
fitness = -(alpha d_n + (1 - alpha) T_n).
"""

from __future__ import annotations

import math

import numpy as np

from motionlearn.arm.kinematics import Arm
from motionlearn.arm.sim import ResponseTable, Simulator, decode_codes, simulate_reference
from motionlearn.core.spec import RunConfig

EVALUATIONS = ("table", "simulate")
_BLOCK_ROWS = 16384  # individuals per block in evaluate() (fits in cache)


def codes_from_genomes(genomes: np.ndarray, joints: int, bits: int) -> np.ndarray:
    """Bits [..., N*B] (MSB first per joint) -> integer joint values [..., N] (int64)."""
    g = np.asarray(genomes)
    if g.shape[-1:] != (joints * bits,):
        raise ValueError(f"genomes must end in joints*bits = {joints * bits} bits, got shape {g.shape}")
    per_joint = g.reshape(g.shape[:-1] + (joints, bits))
    codes = per_joint[..., 0].astype(np.int64)
    for b in range(1, bits):  # Horner, MSB first: B cheap integer passes, no dtype overflow
        codes <<= 1
        codes |= per_joint[..., b]
    return codes


def decode(genomes: np.ndarray, joints: int, bits: int, joint_limit: float) -> np.ndarray:
    """Genomes [..., N*B] -> commanded angles in degrees [..., N]."""
    return decode_codes(codes_from_genomes(genomes, joints, bits), bits, joint_limit)


def codes_from_commands(commands_deg: np.ndarray, bits: int, joint_limit: float) -> np.ndarray:
    """Nearest code to each command (clipped to the range), int64 [..., N]."""
    step = 2.0 * joint_limit / (2**bits - 1)
    c = np.asarray(commands_deg, dtype=np.float64)
    return np.clip(np.rint((c + joint_limit) / step), 0, 2**bits - 1).astype(np.int64)


def genomes_from_codes(codes: np.ndarray, bits: int) -> np.ndarray:
    """Integer joint values [..., N] -> bits uint8 [..., N*B], MSB first."""
    codes = np.asarray(codes, dtype=np.int64)
    shifts = np.arange(bits - 1, -1, -1, dtype=np.int64)
    bits_ = ((codes[..., None] >> shifts) & 1).astype(np.uint8)
    return bits_.reshape(codes.shape[:-1] + (codes.shape[-1] * bits,))


def genomes_from_commands(commands_deg: np.ndarray, bits: int, joint_limit: float) -> np.ndarray:
    """Commands in degrees [..., N] -> the genome of the nearest codes (seeds HAEA from networks)."""
    return genomes_from_codes(codes_from_commands(commands_deg, bits, joint_limit), bits)


T_MMAX_READINGS = ("joint-limit", "full-range")


DEFAULT_T_MMAX = "full-range"


def movement_max(arm: Arm, reading: str = DEFAULT_T_MMAX) -> float:
    """T_mmax in degrees: the sum over motors of their "maximum movement angle" (MODEL.md section 2).

    "full-range" (the default, [assumption, decided]): the motor's whole range, 2 gamma_m (240); "joint-limit"
    (the named alternative, the default before 2026-12-24): gamma_m per motor (120).
    """
    if reading == "joint-limit":
        return arm.joints * arm.joint_limit
    if reading == "full-range":
        return arm.joints * (2.0 * arm.joint_limit)
    raise ValueError(f"fitness.t_mmax must be one of {T_MMAX_READINGS}, got {reading!r}")


def combine(alpha: float, distance_n, movement_n):
    """fitness = -(alpha d_n + (1 - alpha) T_n)."""
    return -(alpha * distance_n + (1.0 - alpha) * movement_n)


def fitness_terms(
    commands_deg: np.ndarray,
    achieved_deg: np.ndarray,
    target_xy: np.ndarray,
    arm: Arm,
    alpha: float,
    *,
    t_mmax: float | None = None,
    start_deg: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Fitness and its parts; commands and achieved angles [..., N], target [2] or [..., 2].

    ``t_mmax``: T_mmax in degrees (``movement_max(arm, cfg.fitness.t_mmax)``); None: the default reading.
    ``start_deg``: the pose the movement starts from (level 2); T_m is then sum |command - start| (the
    angle each motor turns); None: home, T_m = sum |command| (MODEL.md section 2).
    """
    commands = np.asarray(commands_deg, dtype=np.float64)
    turned = commands if start_deg is None else commands - np.asarray(start_deg, dtype=np.float64)
    movement = np.abs(turned).sum(axis=-1)  # T_m
    movement_n = movement / (movement_max(arm) if t_mmax is None else t_mmax)  # T_n
    end = arm.forward(achieved_deg)
    target = np.asarray(target_xy, dtype=np.float64)
    distance = np.hypot(end[..., 0] - target[..., 0], end[..., 1] - target[..., 1])  # d_T
    distance_n = distance / arm.vision  # d_n
    fitness = combine(alpha, distance_n, movement_n)
    return {"fitness": fitness, "d_T": distance, "d_n": distance_n, "T_n": movement_n, "T_m": movement}


class ReachProblem:
    """What HAEA optimizes: reach one target with the least movement.

    ``evaluation="table"`` looks achieved angles up in the exact ResponseTable;
    ``"simulate"`` runs the batched simulator on every candidate. Both give the
    same numbers bit for bit.
    """

    def __init__(
        self,
        cfg: RunConfig,
        target_xy,
        evaluation: str | None = None,
        start_deg: np.ndarray | None = None,
        measure=None,
    ):
        """``start_deg``: the pose the arm starts from, at rest (level 2, MODEL.md section 7); None: home.
        ``measure(d_T) -> d_T as sensed`` (``sensors.Sensors.measure``, noisy sensors): what ``evaluate``'s
        fitness reads; ``details`` stays the true figures. None: exact."""
        self.measure = measure
        self.cfg = cfg
        self.start = None if start_deg is None else np.asarray(start_deg, dtype=np.float64).reshape(-1)
        self.arm = Arm.from_spec(cfg.robot)
        self.target = np.asarray(target_xy, dtype=np.float64).reshape(2)
        self.joints = cfg.robot.joints
        self.bits = cfg.haea.bits
        self.genome_length = self.joints * self.bits
        self.alpha = cfg.fitness.alpha
        self.t_mmax = movement_max(self.arm, cfg.fitness.t_mmax)
        self.evaluation = evaluation if evaluation is not None else cfg.haea.evaluation
        if self.evaluation not in EVALUATIONS:
            raise ValueError(f"evaluation must be one of {EVALUATIONS}, got {self.evaluation!r}")
        self.simulator = Simulator.from_config(cfg, None if self.start is None else self.start.tolist())
        self.table = ResponseTable.build(self.simulator, self.bits) if self.evaluation == "table" else None
        self.evaluations = 0  # individuals evaluated so far (for reports)

    def _check(self, genomes: np.ndarray) -> np.ndarray:
        g = np.asarray(genomes)
        if g.shape[-1:] != (self.genome_length,):
            raise ValueError(f"genomes must end in {self.genome_length} bits, got shape {g.shape}")
        return g

    def _terms(self, genomes: np.ndarray) -> dict[str, np.ndarray]:
        g = self._check(genomes)
        limit = self.arm.joint_limit
        codes = codes_from_genomes(g, self.joints, self.bits)
        commands = decode_codes(codes, self.bits, limit)
        if self.table is not None:
            achieved = self.table.final_angles(codes)
        else:
            achieved = self.simulator.final_angles(commands)
        self.evaluations += int(np.prod(g.shape[:-1], dtype=np.int64))
        terms = fitness_terms(
            commands, achieved, self.target, self.arm, self.alpha, t_mmax=self.t_mmax, start_deg=self.start
        )
        terms.update(codes=codes, commands=commands, achieved=achieved)
        return terms

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        """Fitness of each genome, [P] for genomes [P, L] (any leading shape).

        Large batches go through in blocks that stay in cache (3-4x faster); every
        operation is per individual, so blocking does not change a single bit.
        """
        g = self._check(genomes)
        flat = g.reshape(-1, self.genome_length)
        if len(flat) <= _BLOCK_ROWS:
            return self._fitness(flat).reshape(g.shape[:-1])
        out = np.empty(len(flat))
        for lo in range(0, len(flat), _BLOCK_ROWS):
            out[lo : lo + _BLOCK_ROWS] = self._fitness(flat[lo : lo + _BLOCK_ROWS])
        return out.reshape(g.shape[:-1])

    def _fitness(self, flat: np.ndarray) -> np.ndarray:
        terms = self._terms(flat)
        if self.measure is None:
            return terms["fitness"]
        return combine(self.alpha, self.measure(terms["d_T"]) / self.arm.vision, terms["T_n"])  # as the arm senses it

    def details(self, genomes: np.ndarray) -> dict[str, np.ndarray]:
        """codes, commands, achieved (degrees), end_point, d_T, d_n, T_n, T_m, fitness."""
        terms = self._terms(genomes)
        terms["end_point"] = self.arm.forward(terms["achieved"])
        return terms

    def evaluate_reference(self, genomes: np.ndarray) -> np.ndarray:
        """The straightforward per-individual pure-Python loop of the same model (tests, benchmark)."""
        g = self._check(genomes)
        flat = g.reshape(-1, self.genome_length).tolist()
        limit, bits, robot = self.arm.joint_limit, self.bits, self.cfg.robot
        step = 2.0 * limit / (2**bits - 1)
        out = []
        for genome in flat:
            commands = []
            for j in range(self.joints):
                value = 0
                for bit in genome[j * bits : (j + 1) * bits]:
                    value = 2 * value + int(bit)
                commands.append(-limit + value * step)
            start = [0.0] * self.joints if self.start is None else [float(q) for q in self.start]
            finals = simulate_reference(
                [c / limit for c in commands],
                robot.joint_plants,
                self.cfg.controller,
                self.cfg.sim,
                start=[q / limit for q in start],
            )
            heading = x = y = 0.0
            for length, final in zip(self.arm.lengths, finals):
                heading += final * limit
                x += length * math.cos(math.radians(heading))
                y += length * math.sin(math.radians(heading))
            d = math.hypot(x - self.target[0], y - self.target[1])
            per_motor = limit if self.cfg.fitness.t_mmax == "joint-limit" else 2.0 * limit
            t_n = sum(abs(c - q) for c, q in zip(commands, start)) / (self.joints * per_motor)
            out.append(-(self.alpha * d / self.arm.vision + (1.0 - self.alpha) * t_n))
        return np.array(out).reshape(g.shape[:-1])
