"""The fuzzy controller's parameters as HAEA genes (MODEL.md section 7: "include the fuzzy controller parameters
into the evolutionary process, for smoother, faster or slower movements").

Genome: the faithful command genome (``N B`` bits, MODEL.md section 2) followed by ``N Gg`` gain bits and
``N Gs`` speed-scale bits (``controller_genes.gain_bits``, ``speed_bits``), each motor's bits contiguous, most
significant bit first, plain binary, like the commands. A gene value ``v`` in ``[0, 2^b - 1]`` decodes to
``lo + v (hi - lo) / (2^b - 1)`` over its range (``gain_range``, ``speed_range``); with 0 bits the parameter is
``controller.gain`` / ``controller.speed_scale`` for every motor and the genome is exactly the faithful one
(``GeneReachProblem`` then gives ``ReachProblem``'s numbers bit for bit: a test says so).

Which parameters. The controller's output is ``u_k = u_(k-1) + gain * out``, ``out`` the centre of gravity of
singletons -1, 0, +1; scaling the singletons by ``s`` scales ``out`` by ``s`` (the centre of gravity is linear
in the singleton values), which is the gain ``s * gain``: the singletons' scale is the gain gene. The second gene
is what the gain cannot reach: the speed input's scale ``w`` (the rule base reads ``v / w``; MODEL.md's
controller is ``w = 1``). Above a gain of about 0.2 the speed feedback sets the pace (the arm approaches its
command like ``e' = -w e``): a larger ``w`` moves faster and, with a small gain, overshoots.

Fitness: the source's (``fitness_terms``) minus ``time_weight * movement_time / sim.t`` (0 by default), where a
movement's time is its slowest joint's (``Simulator.movement_times``: within 2 % of gamma_m of its command for
good). Distance, movement and fitness are measured at ``t_S`` exactly as in the faithful search.

Stability (``check_stable``): every value a gene can decode to, with every command the genome can encode, is
simulated from rest over ``STABILITY_HORIZON`` seconds on each distinct plant of the arm; each response must be
within 2 % of its command over the whole last quarter of the horizon (it settles) and move by at most
``OSCILLATION_TOLERANCE`` of its command there (no sustained oscillation). A cell whose gene grid fails is
refused before any work, naming the range. The proof is exact over what the search can express (the genes are
discrete), not a claim about values between grid points.

Exactness: ``GeneResponseTable`` tabulates each motor's final position and movement time for each (gain,
speed, command) code with the same batched simulator, elementwise, so ``evaluation="table"`` and
``"simulate"`` give the same numbers bit for bit, as for ``ReachProblem``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motionlearn.arm.kinematics import Arm
from motionlearn.search.fitness import EVALUATIONS, codes_from_genomes, fitness_terms, movement_max
from motionlearn.arm.sim import Simulator, decode_codes
from motionlearn.core.spec import ControllerGenesSpec, RunConfig, SimSpec
from motionlearn.core.paths import SpecError

__all__ = [
    "GeneReachProblem",
    "GeneResponseTable",
    "STABILITY_HORIZON",
    "OSCILLATION_TOLERANCE",
    "PROOF_LIMIT",
    "check_stable",
    "decode_genes",
    "gene_values",
    "stability_margins",
]

STABILITY_HORIZON = 60.0
"""Seconds simulated by the stability proof (15 times the source's movement of 4 s)."""
SETTLE_BAND = 0.02
"""The proof's settling band: 2 % of the command (the step-response protocol's band)."""
OSCILLATION_TOLERANCE = 1e-3
"""The proof's oscillation bound: peak-to-peak over the horizon's last quarter, as a share of the command."""
PROOF_LIMIT = 2**13
"""At most this many (gain, speed, command) combinations per plant in one proof (a larger grid is refused)."""

_TABLE_CACHE: dict[tuple, "GeneResponseTable"] = {}
_PROOF_CACHE: dict[tuple, dict[str, float]] = {}
_CACHE_LIMIT = 32


def gene_values(genes: ControllerGenesSpec, fixed_gain: float, fixed_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Every value the gain and the speed-scale genes decode to (one value each when their bits are 0)."""
    return (
        _values(genes.gain_bits, genes.gain_range, fixed_gain),
        _values(genes.speed_bits, genes.speed_range, fixed_speed),
    )


def _values(bits: int, value_range: tuple[float, float], fixed: float) -> np.ndarray:
    if bits == 0:
        return np.array([fixed], dtype=np.float64)
    lo, hi = value_range
    return lo + np.arange(2**bits, dtype=np.float64) * ((hi - lo) / (2**bits - 1))


def decode_genes(codes: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Integer gene codes [..., N] -> their values (``gene_values``)."""
    return values[np.asarray(codes, dtype=np.int64)]


def _plant_simulator(cfg: RunConfig, sim: SimSpec | None = None) -> tuple[Simulator, list[int]]:
    """A simulator of the arm's distinct plants, and each joint's row in it (``Simulator.distinct``)."""
    return Simulator.from_config(cfg).distinct(sim)


def _grid(cfg: RunConfig, joints: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gain [G,1,1,1], speed [1,S,1,1] and normalized commands [G,S,C,joints]: every combination the genome
    encodes, for a simulator of ``joints`` joints."""
    gains, speeds = gene_values(cfg.controller_genes, cfg.controller.gain, cfg.controller.speed_scale)
    bits, limit = cfg.haea.bits, cfg.robot.joint_limit
    ref = decode_codes(np.arange(2**bits), bits, limit) / limit  # the arithmetic of ReachProblem: command / gamma
    gain, speed = gains[:, None, None, None], speeds[None, :, None, None]
    return gain, speed, np.broadcast_to(ref[None, None, :, None], (len(gains), len(speeds), len(ref), joints))


def _genes_key(cfg: RunConfig) -> tuple:
    """What the tables and the proof depend on (not the fitness's time weight)."""
    g = cfg.controller_genes
    return (g.gain_bits, g.gain_range, g.speed_bits, g.speed_range, cfg.haea.bits)


def _proof_size(cfg: RunConfig) -> int:
    g = cfg.controller_genes
    return 2 ** (g.gain_bits + g.speed_bits + cfg.haea.bits)


@dataclass(frozen=True, eq=False)
class GeneResponseTable:
    """Each motor's final normalized position and movement time for each (gain, speed, command) code:
    ``positions`` and ``times`` shaped [joints, 2^Gg, 2^Gs, 2^B] (one gain / speed row when its bits are 0)."""

    positions: np.ndarray
    times: np.ndarray

    @classmethod
    def build(cls, cfg: RunConfig) -> GeneResponseTable:
        sim, rows = _plant_simulator(cfg)
        key = (sim.key, tuple(rows), _genes_key(cfg))
        table = _TABLE_CACHE.get(key)
        if table is None:
            gain, speed, refs = _grid(cfg, sim.joints)
            finals, times = sim.movement_times(refs, gain=gain, speed=speed)
            positions = np.ascontiguousarray(np.moveaxis(finals[..., rows], -1, 0))
            times = np.ascontiguousarray(np.moveaxis(times[..., rows], -1, 0))
            positions.setflags(write=False)
            times.setflags(write=False)
            table = cls(positions, times)
            if len(_TABLE_CACHE) >= _CACHE_LIMIT:
                _TABLE_CACHE.pop(next(iter(_TABLE_CACHE)))
            _TABLE_CACHE[key] = table
        return table

    def lookup(self, gain_codes, speed_codes, command_codes) -> tuple[np.ndarray, np.ndarray]:
        """(final normalized positions, movement times) for integer codes [..., N]."""
        joint = np.arange(self.positions.shape[0])
        index = (joint, gain_codes, speed_codes, command_codes)
        return self.positions[index], self.times[index]


def stability_margins(cfg: RunConfig) -> dict[str, float]:
    """The proof's figures for the cell's gene grid: the largest distance from the command over the last
    quarter of the horizon and the largest peak-to-peak there, both as shares of the command (the worst
    response), and the slowest settling time (s) in the horizon. Cached per plant and grid."""
    sim, _ = _plant_simulator(cfg, SimSpec(t=STABILITY_HORIZON, dt=cfg.sim.dt))
    key = (sim.key, _genes_key(cfg))
    found = _PROOF_CACHE.get(key)
    if found is not None:
        return found
    gain, speed, refs = _grid(cfg, sim.joints)
    shape = refs.shape
    moving = refs != 0.0
    scale = np.where(moving, np.abs(refs), 1.0)
    tail_from = sim.steps - sim.steps // 4
    stats = {
        "hi": np.full(shape, -np.inf),
        "lo": np.full(shape, np.inf),
        "off": np.zeros(shape),
        "last": np.full(shape, -1, dtype=np.int64),
    }

    def observe(k: int, y: np.ndarray) -> None:
        stats["last"][np.abs(y - refs) > SETTLE_BAND * scale] = k
        if k >= tail_from:
            np.maximum(stats["hi"], y, out=stats["hi"])
            np.minimum(stats["lo"], y, out=stats["lo"])
            np.maximum(stats["off"], np.abs(y - refs), out=stats["off"])

    sim.observe(refs, observe, gain=gain, speed=speed)
    off = stats["off"] / scale
    swing = (stats["hi"] - stats["lo"]) / scale
    last = stats["last"]
    badness = np.where(moving, np.maximum(off / SETTLE_BAND, swing / OSCILLATION_TOLERANCE), -np.inf)
    worst = np.unravel_index(int(np.argmax(badness)), shape)
    found = {
        "max_offset": float(off[moving].max(initial=0.0)),
        "max_swing": float(swing[moving].max(initial=0.0)),
        "slowest_settling": float(((last + 1) * sim.dt)[moving].max(initial=0.0)),
        "worst_gain": float(gain.reshape(-1)[worst[0]]),
        "worst_speed": float(speed.reshape(-1)[worst[1]]),
    }
    if len(_PROOF_CACHE) >= _CACHE_LIMIT:
        _PROOF_CACHE.pop(next(iter(_PROOF_CACHE)))
    _PROOF_CACHE[key] = found
    return found


def check_stable(cfg: RunConfig) -> None:
    """Refuse (SpecError naming the range) a gene grid with a value whose step response does not settle within
    2 % or keeps oscillating (module doc); nothing to prove when no controller parameter is a gene."""
    genes = cfg.controller_genes
    if genes.gain_bits == 0 and genes.speed_bits == 0:
        return
    size = _proof_size(cfg)
    if size > PROOF_LIMIT:
        raise SpecError(
            "controller_genes",
            f"2^(gain_bits + speed_bits + haea.bits) = {size} combinations exceed "
            f"the stability proof's limit {PROOF_LIMIT}: use fewer gene bits",
        )
    margins = stability_margins(cfg)
    if _stable(margins):
        return
    field = "controller_genes.gain_range"
    if genes.speed_bits and (
        not genes.gain_bits
        or _stable(
            stability_margins(cfg.model_copy(update={"controller_genes": genes.model_copy(update={"speed_bits": 0})}))
        )
    ):
        field = "controller_genes.speed_range"  # the gains alone (speed scale fixed) are stable
    raise SpecError(
        field,
        f"not every gene value is stable with this arm's plants: over {STABILITY_HORIZON:g} s, "
        f"with gain {margins['worst_gain']:.4g} and speed scale {margins['worst_speed']:.4g}, a "
        f"response stays {margins['max_offset']:.3g} of its command away (limit {SETTLE_BAND}) and "
        f"swings by {margins['max_swing']:.3g} (limit {OSCILLATION_TOLERANCE}) in the last quarter; "
        "narrow the range (docs/spec.md, haea-controller)",
    )


def _stable(margins: dict[str, float]) -> bool:
    return margins["max_offset"] <= SETTLE_BAND and margins["max_swing"] <= OSCILLATION_TOLERANCE


class GeneReachProblem:
    """HAEA's problem with the controller's gain and speed scale per motor as genes (module doc).

    The same interface as ``ReachProblem`` (``genome_length``, ``evaluate``, ``details``); ``details`` adds the
    decoded ``gains``, ``speeds`` and each candidate's ``movement_time``.
    """

    def __init__(self, cfg: RunConfig, target_xy, evaluation: str | None = None):
        self.cfg = cfg
        self.arm = Arm.from_spec(cfg.robot)
        self.target = np.asarray(target_xy, dtype=np.float64).reshape(2)
        genes = cfg.controller_genes
        self.joints, self.bits = cfg.robot.joints, cfg.haea.bits
        self.gain_bits, self.speed_bits = genes.gain_bits, genes.speed_bits
        self.genome_length = self.joints * (self.bits + self.gain_bits + self.speed_bits)
        self.alpha, self.time_weight = cfg.fitness.alpha, genes.time_weight
        self.t_mmax = movement_max(self.arm, cfg.fitness.t_mmax)
        self.gains, self.speeds = gene_values(genes, cfg.controller.gain, cfg.controller.speed_scale)
        self.evaluation = evaluation if evaluation is not None else cfg.haea.evaluation
        if self.evaluation not in EVALUATIONS:
            raise ValueError(f"evaluation must be one of {EVALUATIONS}, got {self.evaluation!r}")
        self.simulator = Simulator.from_config(cfg)
        self.table = GeneResponseTable.build(cfg) if self.evaluation == "table" else None
        self.evaluations = 0

    def _split(self, genomes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = np.asarray(genomes)
        if g.shape[-1:] != (self.genome_length,):
            raise ValueError(f"genomes must end in {self.genome_length} bits, got shape {g.shape}")
        n, c_end = self.joints, self.joints * self.bits
        g_end = c_end + n * self.gain_bits
        zeros = np.zeros(g.shape[:-1] + (n,), dtype=np.int64)
        commands = codes_from_genomes(g[..., :c_end], n, self.bits)
        gains = codes_from_genomes(g[..., c_end:g_end], n, self.gain_bits) if self.gain_bits else zeros
        speeds = codes_from_genomes(g[..., g_end:], n, self.speed_bits) if self.speed_bits else zeros
        return commands, gains, speeds

    def _terms(self, genomes: np.ndarray) -> dict[str, np.ndarray]:
        codes, gain_codes, speed_codes = self._split(genomes)
        limit = self.arm.joint_limit
        commands = decode_codes(codes, self.bits, limit)
        if self.table is not None:
            finals, times = self.table.lookup(gain_codes, speed_codes, codes)
        else:
            finals, times = self.simulator.movement_times(
                commands / limit,
                gain=decode_genes(gain_codes, self.gains),
                speed=decode_genes(speed_codes, self.speeds),
            )
        achieved = finals * limit
        self.evaluations += int(np.prod(codes.shape[:-1], dtype=np.int64))
        terms = fitness_terms(commands, achieved, self.target, self.arm, self.alpha, t_mmax=self.t_mmax)
        movement_time = times.max(axis=-1)
        if self.time_weight:
            terms["fitness"] = terms["fitness"] - self.time_weight * (movement_time / self.cfg.sim.t)
        terms.update(
            codes=codes,
            commands=commands,
            achieved=achieved,
            movement_time=movement_time,
            gains=decode_genes(gain_codes, self.gains),
            speeds=decode_genes(speed_codes, self.speeds),
        )
        return terms

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        """Fitness of each genome, [P] for genomes [P, L] (any leading shape)."""
        return self._terms(genomes)["fitness"]

    def details(self, genomes: np.ndarray) -> dict[str, np.ndarray]:
        """ReachProblem's details plus gains, speeds and movement_time (s)."""
        terms = self._terms(genomes)
        terms["end_point"] = self.arm.forward(terms["achieved"])
        return terms
