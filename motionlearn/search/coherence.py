"""Model-free coherent teachers (MODEL.md section 7, ``nn-coherent``): answers for neighbouring targets that agree.

The source's own diagnosis: HAEA may answer similar targets with different movements (another elbow branch),
"yielding an incoherence in the learned movements". The diagnostic grid teachers (``motionlearn.search.teachers``)
measure how much of the distance that costs, but they enumerate the whole genome grid. The teachers here use
only what the architecture already has: the past samples' targets and commands, and the search's own
evaluations (``Problem.evaluate``): no kinematics, no grid. Each is an object with its own parameters, chosen by
``training.teacher``; HAEA runs first as usual in every case (so the seeded loop's threshold and generation
counts are HAEA's), then:

- ``archive``: every genome HAEA evaluated for the target (all its searches: seeded and restarted) is kept with
  its fitness; the sample is the archived genome within ``teacher_tolerance`` of the archive's best (and at or
  over ``f_min`` when that is met) nearest in commands to the nearest trained target's commands
  (``teachers.coherent_choice``). The archive is what ``haea-coherent``'s final population forgot.
- ``neighbour-refine``: a second HAEA search (``refine_population`` individuals, ``refine_generations``
  generations, no ``f_min`` stop: it keeps refining past it) from a population made of HAEA's best genome, the
  nearest trained target's genome (its commands encoded) and bit-mutants of the latter (p = 1/L); the sample is
  its best. HAEA's best is in its first population and HAEA never loses its best, so the answer is at least as
  fit as HAEA's.
- ``neighbour-refine-archive``: the refinement, then the archive's choice over every genome both searches
  evaluated.
- ``neighbour-descent``: steepest ascent in code space (``climb``: one joint's code one step up or down at a
  time) from the nearest trained target's codes and from HAEA's best, each to its local optimum; then the
  archive's choice over every genome HAEA and the two climbs evaluated. The climb from the neighbour stays on
  the neighbour's branch of solutions (coherent) and ends at that branch's local optimum (precise); when that
  optimum is more than ``teacher_tolerance`` below the best seen, the choice falls to a fitter genome.
- ``neighbour-ridge``: ``neighbour-descent`` whose climbs also move two joints' codes at once (``steps``): a
  single-joint climb stops where the fitness rises only along a ridge (one joint turned one way, the next the
  other: the arm's redundancy keeps the end point), a local optimum of one-joint moves below the branch's best.
- ``coherence-term``: the refinement with the fitness ``f - coherence_weight * sum_i |q_i - q_nb,i| /
  T_mmax`` (``q_nb``: the neighbour's commands, degrees; ``T_mmax`` the fitness's own), whose best the sample is.

The first sample (no trained target yet) has no neighbour: the refinement starts from HAEA's best and its
mutants and the choice is the best. The refinement's evaluations draw from the run's ``search`` stream (after
HAEA's) and are recorded per target as ``teacher_evaluations`` (the record's ``evaluations`` stay HAEA's).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from motionlearn.search.fitness import (
    ReachProblem,
    codes_from_commands,
    codes_from_genomes,
    genomes_from_codes,
    genomes_from_commands,
)
from motionlearn.search.haea import run_haea
from motionlearn.arm.sim import decode_codes
from motionlearn.search.teachers import (
    TEACHERS,
    GridCoherentTeacher,
    GridOptimalTeacher,
    HaeaCoherentTeacher,
    HaeaTeacher,
    Teacher,
    coherent_choice,
)

__all__ = [
    "MODEL_FREE",
    "Archive",
    "ArchiveTeacher",
    "RefineTeacher",
    "DescentTeacher",
    "climb",
    "refine_population",
    "make_teacher",
]

MODEL_FREE = (
    "archive",
    "neighbour-refine",
    "neighbour-refine-archive",
    "coherence-term",
    "neighbour-descent",
    "neighbour-ridge",
)


class Archive:
    """A Problem that passes every evaluation through and keeps each genome evaluated with its fitness."""

    def __init__(self, problem):
        self.inner = problem
        self.genome_length = problem.genome_length
        self._genomes: list[np.ndarray] = []
        self._fitness: list[np.ndarray] = []

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        fitness = self.inner.evaluate(genomes)
        g = np.asarray(genomes, dtype=np.uint8).reshape(-1, self.genome_length)
        self._genomes.append(g.copy())
        self._fitness.append(np.asarray(fitness, dtype=np.float64).reshape(-1).copy())
        return fitness

    def __getattr__(self, name):  # details, arm, bits ...: the wrapped problem's
        return getattr(self.inner, name)

    @property
    def count(self) -> int:
        return int(sum(len(f) for f in self._fitness))

    def distinct(self) -> tuple[np.ndarray, np.ndarray]:
        """(genomes [M, L], fitness [M]): each genome once, in the order first evaluated."""
        if not self._genomes:
            return np.zeros((0, self.genome_length), dtype=np.uint8), np.zeros(0)
        genomes, fitness = np.concatenate(self._genomes), np.concatenate(self._fitness)
        _, first = np.unique(genomes, axis=0, return_index=True)
        first = np.sort(first)
        return genomes[first], fitness[first]


def refine_population(
    best: np.ndarray, neighbour: np.ndarray | None, size: int, rng: np.random.Generator, problem: ReachProblem
) -> np.ndarray:
    """The refinement's first population: HAEA's best, the neighbour's genome, and bit-mutants of the
    neighbour's genome (of HAEA's best without a neighbour), one ``rng.random`` draw for the flips."""
    best = np.asarray(best, dtype=np.uint8).reshape(-1)
    length = best.size
    base = (
        best
        if neighbour is None
        else np.asarray(
            genomes_from_commands(np.asarray(neighbour)[None, :], problem.bits, problem.arm.joint_limit), dtype=np.uint8
        ).reshape(-1)
    )
    pop = np.repeat(base[None, :], size, axis=0)
    head = 1 if neighbour is None else 2
    if size > head:
        flips = rng.random((size - head, length)) < 1.0 / length
        pop[head:] ^= flips.astype(np.uint8)
    pop[0] = best
    return pop


class _CoherenceTerm:
    """The refinement's Problem for ``coherence-term``: fitness minus the weighted normalized command distance
    to the neighbour."""

    def __init__(self, problem, neighbour: np.ndarray | None, weight: float):
        self.inner, self.neighbour, self.weight = problem, neighbour, float(weight)
        self.genome_length = problem.genome_length

    def evaluate(self, genomes: np.ndarray) -> np.ndarray:
        fitness = self.inner.evaluate(genomes)
        if self.neighbour is None:
            return fitness
        p = self.inner
        codes = codes_from_genomes(np.asarray(genomes), p.joints, p.bits)
        commands = decode_codes(codes, p.bits, p.arm.joint_limit)
        distance = np.abs(commands - self.neighbour).sum(axis=-1)
        return fitness - self.weight * distance / p.t_mmax


def _commands(problem, genomes: np.ndarray) -> np.ndarray:
    return decode_codes(
        codes_from_genomes(genomes, problem.joints, problem.bits), problem.bits, problem.arm.joint_limit
    )


@dataclass
class ArchiveTeacher:
    """``archive``: the coherent choice over every genome HAEA evaluated for the target."""

    f_min: float | None
    tolerance: float = 0.005
    name: str = "archive"
    wraps: bool = field(default=True, init=False)
    evaluations: int = field(default=0, init=False)

    def wrap(self, problem):
        return Archive(problem)

    def answer(self, problem, result, neighbour: np.ndarray | None, rng=None) -> np.ndarray:
        self.evaluations = 0
        genomes, fitness = problem.distinct()
        if neighbour is None or not len(genomes):
            return np.asarray(result.best_genome, dtype=np.uint8)
        return genomes[coherent_choice(_commands(problem, genomes), fitness, neighbour, self.f_min, self.tolerance)]


@dataclass
class RefineTeacher:
    """``neighbour-refine`` (``archive`` False, ``weight`` 0), ``neighbour-refine-archive`` (``archive`` True) and
    ``coherence-term`` (``weight`` above 0): a second search seeded from the neighbour."""

    haea: object  # the run's HaeaSpec: operators and rate update of the refinement
    population: int
    generations: int
    f_min: float | None
    tolerance: float = 0.005
    weight: float = 0.0
    archive: bool = False
    name: str = "neighbour-refine"
    evaluations: int = field(default=0, init=False)

    @property
    def wraps(self) -> bool:
        return self.archive

    def wrap(self, problem):
        return Archive(problem)

    def answer(self, problem, result, neighbour: np.ndarray | None, rng=None) -> np.ndarray:
        if rng is None:
            raise ValueError(f"the {self.name} teacher searches: it needs the run's search stream")
        spec = self.haea.model_copy(update={"population": self.population})
        pop = refine_population(result.best_genome, neighbour, self.population, rng, problem)
        target = problem if self.weight == 0 else _CoherenceTerm(problem, neighbour, self.weight)
        refined = run_haea(target, spec, rng, initial_population=pop, generations=self.generations, f_min=None)
        self.evaluations = int(refined.evaluations)
        if self.archive and neighbour is not None:
            genomes, fitness = problem.distinct()
            return genomes[coherent_choice(_commands(problem, genomes), fitness, neighbour, self.f_min, self.tolerance)]
        return np.asarray(refined.best_genome, dtype=np.uint8)


def steps(n: int, pairs: bool = False) -> np.ndarray:
    """The moves of ``climb`` in code space [M, n]: one joint one code down or up (2n, joint order, down first);
    with ``pairs``, then every two joints i < j moved together by one code each, in the four combinations
    (-1 -1, -1 +1, +1 -1, +1 +1): 2n + 2n(n - 1) moves. A pair that turns one joint one way and the next the
    other way follows a ridge of the reaching fitness (the arm's redundancy: the end point nearly kept), where
    every single-joint move is worse."""
    out = []
    for i in range(n):
        for d in (-1, 1):
            m = np.zeros(n, dtype=np.int64)
            m[i] = d
            out.append(m)
    if pairs:
        for i in range(n):
            for j in range(i + 1, n):
                for di in (-1, 1):
                    for dj in (-1, 1):
                        m = np.zeros(n, dtype=np.int64)
                        m[i], m[j] = di, dj
                        out.append(m)
    return np.array(out, dtype=np.int64).reshape(-1, n)


def climb(problem, codes: np.ndarray, max_steps: int, pairs: bool = False) -> np.ndarray:
    """Steepest ascent over the codes from ``codes`` [N]: each step evaluates the neighbours ``steps(N, pairs)``
    (one joint's code one up or one down; with ``pairs`` two joints' codes at once too), inside [0, 2^B - 1], and
    moves to the fittest if it is strictly fitter (ties: the first in ``steps``' order); stops at a local optimum
    or after ``max_steps`` moves. Returns the codes reached. Every evaluation goes through ``problem`` (an
    ``Archive`` keeps them)."""
    top = 2**problem.bits - 1
    here = np.asarray(codes, dtype=np.int64).reshape(-1).copy()
    fit = float(problem.evaluate(genomes_from_codes(here[None, :], problem.bits))[0])
    delta = steps(here.size, pairs)
    for _ in range(max_steps):
        moves = here[None, :] + delta
        moves = moves[((moves >= 0) & (moves <= top)).all(axis=1)]
        scores = problem.evaluate(genomes_from_codes(moves, problem.bits))
        k = int(np.argmax(scores))
        if not scores[k] > fit:
            break
        here, fit = moves[k], float(scores[k])
    return here


@dataclass
class DescentTeacher:
    """``neighbour-descent``: steepest ascent in code space from the neighbour's codes and from HAEA's best, then
    the coherent choice over every genome evaluated (HAEA's and the climbs'). ``neighbour-ridge``: the same with
    ``pairs`` (moves of two joints at once as well: ``steps``)."""

    f_min: float | None
    tolerance: float = 0.005
    max_steps: int = 1000
    pairs: bool = False
    name: str = "neighbour-descent"
    wraps: bool = field(default=True, init=False)
    evaluations: int = field(default=0, init=False)

    def wrap(self, problem):
        return Archive(problem)

    def answer(self, problem, result, neighbour: np.ndarray | None, rng=None) -> np.ndarray:
        before = problem.count
        best = codes_from_genomes(np.asarray(result.best_genome)[None, :], problem.joints, problem.bits)[0]
        climb(problem, best, self.max_steps, self.pairs)
        if neighbour is not None:
            start = codes_from_commands(np.asarray(neighbour)[None, :], problem.bits, problem.arm.joint_limit)[0]
            climb(problem, start, self.max_steps, self.pairs)
        self.evaluations = problem.count - before
        genomes, fitness = problem.distinct()
        return genomes[coherent_choice(_commands(problem, genomes), fitness, neighbour, self.f_min, self.tolerance)]


def make_teacher(cfg) -> Teacher:
    """The teacher object of ``cfg.training.teacher``: the source's, a diagnostic one (``motionlearn.search.teachers``) or a
    model-free coherent one (this module)."""
    t = cfg.training
    name, tolerance, f_min = t.teacher, float(t.teacher_tolerance), cfg.haea.f_min
    if name == "haea":
        return HaeaTeacher()
    if name == "grid-optimal":
        return GridOptimalTeacher()
    if name == "grid-coherent":
        return GridCoherentTeacher(f_min=f_min, tolerance=tolerance)
    if name == "haea-coherent":
        return HaeaCoherentTeacher(f_min=f_min, tolerance=tolerance)
    if name == "archive":
        return ArchiveTeacher(f_min=f_min, tolerance=tolerance)
    if name in ("neighbour-descent", "neighbour-ridge"):
        return DescentTeacher(
            f_min=f_min,
            tolerance=tolerance,
            max_steps=t.refine_generations * 50,
            pairs=name == "neighbour-ridge",
            name=name,
        )
    if name in ("neighbour-refine", "neighbour-refine-archive", "coherence-term"):
        return RefineTeacher(
            haea=cfg.haea,
            population=t.refine_population,
            generations=t.refine_generations,
            f_min=f_min,
            tolerance=tolerance,
            weight=float(t.coherence_weight) if name == "coherence-term" else 0.0,
            archive=name == "neighbour-refine-archive",
            name=name,
        )
    raise ValueError(f"training.teacher must be one of {(*TEACHERS, *MODEL_FREE)}, got {name!r}")
