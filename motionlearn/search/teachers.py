"""Teachers: which commands a training sample gets for a target (MODEL.md section 6, "Diagnostic teachers").

The source's teacher is HAEA: the sample's commands are the best genome of the search (``haea``). The
diagnostic teachers answer how much of the networks' distance gap is the incoherence of those answers; each
is an object with its own parameters, chosen once per run from ``training.teacher``:

- ``haea`` (default, the source): HAEA's best genome.
- ``grid-optimal``: the optimum of the exhaustive genome grid (all ``2^(N B)`` genomes; ties: the first in
  genome order), no coherence choice. It separates the precision of the answers from their coherence.
- ``grid-coherent``: among the grid's genomes whose fitness is at least ``max(f_min, best - tolerance)``
  (best = the grid optimum; ``tolerance`` = ``training.teacher_tolerance``, 0.005), the one nearest in command
  space to the commands of the nearest trained target; the first sample (no trained target yet): the grid
  optimum itself.
- ``haea-coherent``: the same choice among the distinct genomes of HAEA's final population within
  ``tolerance`` of its best (HAEA's best when there is no trained target yet).

Choices where MODEL.md is silent, each an **[assumption]**:

- "Nearest in command space": the summed absolute difference of the commands in degrees, ``sum_i |q_i -
  q_i'|`` (the measure of ``neighbour_jump_deg``); ties go to the higher fitness, then to the first genome
  (genome order for the grid, population order for HAEA's population).
- "The nearest trained target": the sample in the training set whose target (as perceived, the seeded loop's
  ``d_NT`` measure) is nearest in Euclidean distance; ties go to the earlier sample. Its commands are the
  ones that sample was trained on (this teacher's own earlier answers).
- When no genome reaches ``f_min`` (the bound ``max(f_min, best - tolerance)`` is above the best), the bound
  is ``best - tolerance``; with ``haea.f_min`` null it is ``best - tolerance`` too.
- The grid teachers read the exact fitness (no sensor noise: they are diagnostics, and computing them must
  not draw from the run's random streams). HAEA runs as usual under every teacher, so the seeded loop's
  threshold, generation counts and random streams are unchanged; only the sample's commands are replaced.
- The grid is searched up to ``TEACHER_GRID_LIMIT`` = 2^20 genomes (4 DOF at B = 5); a larger one is refused
  when the config is validated (``RunConfig``), naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from motionlearn.search.fitness import ReachProblem, codes_from_genomes, fitness_terms, genomes_from_codes
from motionlearn.arm.sim import ResponseTable, decode_codes
from motionlearn.core.spec import TEACHER_GRID_LIMIT

__all__ = [
    "TEACHERS",
    "TEACHER_GRID_LIMIT",
    "Teacher",
    "HaeaTeacher",
    "GridOptimalTeacher",
    "GridCoherentTeacher",
    "HaeaCoherentTeacher",
    "grid_fitness",
    "coherent_choice",
]

TEACHERS = ("haea", "grid-coherent", "grid-optimal", "haea-coherent")
_BLOCK = 2**15


class Teacher(Protocol):
    """Chooses the genome a training sample is made of, after HAEA has searched the target."""

    name: str
    wraps: bool
    """Whether the teacher sees HAEA's evaluations: ``wrap(problem)`` is then what HAEA searches."""
    evaluations: int
    """Genomes the teacher itself evaluated for the last answer (0: none beyond HAEA's)."""

    def wrap(self, problem):
        """The Problem HAEA searches when ``wraps`` (it passes every evaluation through)."""
        ...

    def answer(
        self, problem: ReachProblem, result, neighbour: np.ndarray | None, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """The sample's genome (uint8 [L]); ``result``: HAEA's ``HaeaResult`` for the target; ``neighbour``: the
        commands (degrees, [N]) of the nearest trained target's sample, None when the set is empty; ``rng``: the
        run's search stream (for teachers that search)."""
        ...


class _NoSearch:
    """What the teachers that only choose have in common: HAEA searches the problem itself, no evaluation more."""

    wraps = False
    evaluations = 0

    def wrap(self, problem):
        return problem


def grid_fitness(problem: ReachProblem) -> tuple[np.ndarray, np.ndarray]:
    """(codes [M, N] int64, exact fitness [M]) of every genome of ``problem``'s grid, in genome order (joint 0
    the most significant). The same arithmetic as ``ReachProblem.evaluate`` with the tabulated response; the
    problem's evaluation counter and its sensor noise are left alone."""
    joints, bits = problem.joints, problem.bits
    size = 2 ** (joints * bits)
    if size > TEACHER_GRID_LIMIT:
        raise ValueError(
            f"the genome grid has 2^({joints} x {bits}) = {size} genomes, more than the grid teachers' "
            f"limit {TEACHER_GRID_LIMIT}"
        )
    table = problem.table if problem.table is not None else ResponseTable.build(problem.simulator, bits)
    radix = 2**bits
    weights = radix ** np.arange(joints - 1, -1, -1, dtype=np.int64)
    index = np.arange(size, dtype=np.int64)
    codes = (index[:, None] // weights[None, :]) % radix
    fitness = np.empty(size)
    limit = problem.arm.joint_limit
    for lo in range(0, size, _BLOCK):
        block = codes[lo : lo + _BLOCK]
        terms = fitness_terms(
            decode_codes(block, bits, limit),
            table.final_angles(block),
            problem.target,
            problem.arm,
            problem.alpha,
            t_mmax=problem.t_mmax,
            start_deg=problem.start,
        )
        fitness[lo : lo + _BLOCK] = terms["fitness"]
    return codes, fitness


def coherent_choice(
    commands: np.ndarray, fitness: np.ndarray, neighbour: np.ndarray | None, f_min: float | None, tolerance: float
) -> int:
    """The index of the chosen candidate (module doc): the best when ``neighbour`` is None, else the qualifying
    candidate nearest to ``neighbour`` in summed |degrees| (ties: higher fitness, then the first)."""
    fitness = np.asarray(fitness, dtype=np.float64)
    best = float(np.max(fitness))
    if neighbour is None:
        return int(np.argmax(fitness))
    bound = best - tolerance
    if f_min is not None and best >= f_min:
        bound = max(float(f_min), bound)
    qualifying = np.flatnonzero(fitness >= bound)
    distance = np.abs(
        np.asarray(commands, dtype=np.float64)[qualifying] - np.asarray(neighbour, dtype=np.float64)[None, :]
    ).sum(axis=1)
    # lexsort: the last key is the primary one; qualifying is ascending, so equal keys keep the first index
    order = np.lexsort((qualifying, -fitness[qualifying], distance))
    return int(qualifying[order[0]])


@dataclass(frozen=True)
class HaeaTeacher(_NoSearch):
    """The source's teacher: HAEA's best genome."""

    name: str = "haea"

    def answer(self, problem: ReachProblem, result, neighbour: np.ndarray | None, rng=None) -> np.ndarray:
        return np.asarray(result.best_genome, dtype=np.uint8)


@dataclass(frozen=True)
class GridOptimalTeacher(_NoSearch):
    """The grid optimum (ties: the first genome)."""

    name: str = "grid-optimal"

    def answer(self, problem: ReachProblem, result, neighbour: np.ndarray | None, rng=None) -> np.ndarray:
        codes, fitness = grid_fitness(problem)
        return genomes_from_codes(codes[int(np.argmax(fitness))], problem.bits)


@dataclass(frozen=True)
class GridCoherentTeacher(_NoSearch):
    """The grid genome within ``tolerance`` of the optimum (and above f_min) nearest the neighbour's commands."""

    f_min: float | None
    tolerance: float = 0.005
    name: str = "grid-coherent"

    def answer(self, problem: ReachProblem, result, neighbour: np.ndarray | None, rng=None) -> np.ndarray:
        codes, fitness = grid_fitness(problem)
        commands = decode_codes(codes, problem.bits, problem.arm.joint_limit) if neighbour is not None else codes
        k = coherent_choice(commands, fitness, neighbour, self.f_min, self.tolerance)
        return genomes_from_codes(codes[k], problem.bits)


@dataclass(frozen=True)
class HaeaCoherentTeacher(_NoSearch):
    """The same choice among the distinct genomes of HAEA's final population."""

    f_min: float | None
    tolerance: float = 0.005
    name: str = "haea-coherent"

    def answer(self, problem: ReachProblem, result, neighbour: np.ndarray | None, rng=None) -> np.ndarray:
        if neighbour is None:
            return np.asarray(result.best_genome, dtype=np.uint8)
        population = np.asarray(result.population, dtype=np.uint8)
        _, first = np.unique(population, axis=0, return_index=True)
        first = np.sort(first)  # distinct genomes, in population order
        genomes, fitness = population[first], np.asarray(result.fitness, dtype=np.float64)[first]
        commands = decode_codes(
            codes_from_genomes(genomes, problem.joints, problem.bits), problem.bits, problem.arm.joint_limit
        )
        return genomes[coherent_choice(commands, fitness, neighbour, self.f_min, self.tolerance)]
